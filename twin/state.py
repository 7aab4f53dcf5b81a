"""What a twin returns each control step (`Observation`) and what it saves
(`TwinState`), with the temporary file PyBullet's (de)serialisation goes through."""

from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from twin.quiet import pybullet as pb


@dataclass
class Observation:
    """What one control step returns. Positions in metres, angles in degrees."""

    step: int
    time_s: float
    rgb: np.ndarray | None           # [480, 480, 3] uint8, None when rendering is off
    tip_pos_m: np.ndarray            # [3] camera position (centre of the distal cap)
    tip_quat_xyzw: np.ndarray        # [4] camera frame (x right, y down, z forward)
    depth_mm: float                  # achieved insertion (0: tip at the start region centre)
    bend_deg: np.ndarray             # [2] achieved (ud, lr), summed over the bending joints
    motors: np.ndarray               # [4] M1..M4 targets, motor units
    action: np.ndarray               # [3] executed action after clipping, motor units
    clipped: bool                    # the requested action was beyond a motor limit
    contact_force_n: float           # total normal force scope <-> wall, mean over substeps
    tip_contact_force_n: float       # the part of it on the bending section and tip
    wall_indent_mm: float            # deepest wall indentation this step
    target: int                      # index of the active target region
    frame_latency_steps: int = 0     # the frame's age: 1 when it shows the previous step's pose (pipelined)
    tip_rest_m: np.ndarray | None = None  # [3] the tip in the still lumen, where a moving wall would be at rest
                                          # (the task checks read it; equal to tip_pos_m without motion)

    @property
    def tip_rot(self) -> np.ndarray:
        """Camera axes in world [3, 3] (columns right, down, forward)."""
        return np.array(pb.getMatrixFromQuaternion(self.tip_quat_xyzw.tolist())).reshape(3, 3)


@dataclass
class TwinState:
    """The physics world and the controller's own state.

    `bullet` is Bullet's serialisation of the world (bodies, joint positions and
    velocities): portable, it restores in another process, though without the contact
    solver's warm-start cache. Within the process that took the snapshot, restoring
    also brings back that cache (`memory`), so the run continues bit-identically."""

    bullet: bytes
    motors: np.ndarray
    step: int
    target: int
    clip_count: int
    motion_t0_s: float = 0.0        # the wall motion's phase at step 0 (`twin.motion`)
    memory: tuple[str, int] | None = field(default=None, repr=False, compare=False)  # (twin token, state id)


@contextlib.contextmanager
def bullet_file():
    """A temporary path for PyBullet's file-based (de)serialisation, removed afterwards."""
    fd, name = tempfile.mkstemp(suffix=".bullet")
    os.close(fd)
    try:
        yield Path(name)
    finally:
        os.unlink(name)


def drop_state(client: int, state_id: int) -> None:
    if pb.isConnected(physicsClientId=client):
        pb.removeState(state_id, physicsClientId=client)
