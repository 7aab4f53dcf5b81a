"""The receding-horizon runtime: EndoLIFT as a control source (`teleop` `Device`).

Each plan is a 32-step chunk from the newest frame; at most 8 of its actions run before
the next plan takes over. The next plan is asked for early, by the expected inference
latency in steps (measured as it runs), so that it lands when those 8 are done; if it is
late, the chunk keeps running (up to its end, then the scope holds still), so a slow
inference never stalls the 20 Hz loop. A plan's actions are aligned to time: a chunk
from the frame of step f supplies the action of step s from index s - f.

Instruction switches cannot wait for a fresh plan on this CPU (a chunk takes longer
than one control step), so every plan is computed for a batch of two: the active
instruction and the other canonical anchor, from the same frame. On a switch the
active chunk is dropped, the standby chunk for the new instruction takes over at
once, and a fresh plan is asked for immediately.

A safety clamp outside the network blocks any advance command under urgent retraction;
motor limits are enforced; every intervention is logged. A policy that raises or
returns non-finite actions makes the runtime hold the scope still, log the fault and
hand control back to the operator.

Input ablations (`RuntimeConfig.ablate`) replace an input on its way to the policy, so a
policy's use of it is measured, not assumed: `frames` uniform grey, `route` the route cue
held straight ahead, `proprio` proprioception held at its value at the episode's first plan."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from endolift.errors import PolicyError
from endolift.policy.proprio import proprio_vector
from endolift.runtime.inference import (LockstepInference, PlanRequest, PlanResult, ProcessInference, ThreadedInference,
                                chunk_planner)
from teleop.devices.base import ControlContext, Device, DeviceOutput
from teleop.sessions.events import ControlEvent, LogKind, Source
from teleop.instructions import FORWARD_NAVIGATION, URGENT_RETRACTION, mode_of
from twin.errors import TwinError
from twin.route import route_cue
from twin.mode import Mode

PROCESS, THREAD, LOCKSTEP = "process", "thread", "lockstep"
ABLATIONS = ("frames", "route", "proprio")
GREY = 128                              # the ablated frame's every pixel
STRAIGHT_AHEAD = np.array([0.0, 0.0, 1.0], np.float32)     # the ablated route cue, in the camera frame


@dataclass(frozen=True)
class RuntimeConfig:
    execute_steps: int = 8               # actions of a chunk executed before replanning
    standby: bool = True                 # also plan the other canonical instruction (batch of 2)
    standby_max_age_steps: int = 24      # an older standby chunk is not used on a switch
    inference: str = PROCESS             # PROCESS or THREAD (asynchronous), or LOCKSTEP (reproducible)
    lockstep_delay_steps: int = 2        # LOCKSTEP: control steps from a frame to its plan
    motor_limits: tuple[float, float, float] = (60.0, 150.0, 150.0)   # |a_fwd|, |a_ud|, |a_lr| per step
    clamp_advance_in_retract: bool = True
    max_bend_deg: float = 110.0          # no bend command beyond this total bend (the demonstrator stays under 100)
    torch_threads: int | None = 1        # intra-op threads for inference (the twin needs the other core)
    seed: int = 0                        # flow-noise seed of the plan from step s is seed + s
    control_hz: float = 20.0             # to turn measured inference time into control steps
    # the route cue's planned route misregistered by this much (mm): shifted by a fixed
    # offset in a direction drawn from `seed`, as a tracked tip registered to a scan is off
    route_error_mm: float = 0.0
    ablate: tuple[str, ...] = ()         # inputs replaced on their way to the policy (ABLATIONS)

    def __post_init__(self):
        if bad := [a for a in self.ablate if a not in ABLATIONS]:
            raise ValueError(f"unknown ablation {bad[0]!r}; choose from {', '.join(ABLATIONS)}")
        if self.inference not in (PROCESS, THREAD, LOCKSTEP):
            raise ValueError(f"inference must be {PROCESS!r}, {THREAD!r} or {LOCKSTEP!r}, got {self.inference!r}")
        if not 1 <= self.execute_steps:
            raise ValueError(f"execute_steps must be >= 1, got {self.execute_steps}")


def other_anchor(instruction: str) -> str:
    """The canonical instruction of the opposite axial mode."""
    return URGENT_RETRACTION if mode_of(instruction) == Mode.ADVANCE else FORWARD_NAVIGATION


@dataclass
class _Plan:
    chunk: np.ndarray       # [H, 3] motor units
    frame_step: int


class PolicyRuntime(Device):
    source = Source.POLICY

    def __init__(self, policy, config: RuntimeConfig | None = None):
        super().__init__(config or RuntimeConfig())
        self.policy = policy
        unread = [a for a in self.config.ablate if a != "frames" and not getattr(policy.inputs, a)]
        if unread:
            raise PolicyError(f"--ablate {unread[0]}: this policy does not read {unread[0]}, so the ablation "
                              f"would change nothing")
        self.stats = {"plans": 0, "inference_s": [], "interventions": 0, "faults": 0, "exhausted_steps": 0}
        self._proprio0: np.ndarray | None = None       # the `proprio` ablation's held value

    # -- Device ------------------------------------------------------------------------------------
    def connect(self) -> None:
        cfg = self.config
        self._threads = torch.get_num_threads()
        if cfg.inference == PROCESS:
            if getattr(self.policy, "spec", None) is None:
                raise PolicyError("process inference loads the policy from its spec (a folder or module:Class); "
                                  "this policy has none: load it with endolift.policies.load_policy")
            self.executor = ProcessInference(self.policy.spec, cfg.torch_threads)
        else:
            if cfg.torch_threads:
                torch.set_num_threads(cfg.torch_threads)
            plan = chunk_planner(self.policy)
            self.executor = (ThreadedInference(plan) if cfg.inference == THREAD
                             else LockstepInference(plan, cfg.lockstep_delay_steps))
        self._clear(None)
        super().connect()

    def disconnect(self) -> None:
        if self.connected:
            self.executor.close()
            torch.set_num_threads(self._threads)
        super().disconnect()

    def start_episode(self, twin) -> None:
        self._clear(None)
        self._proprio0 = None
        while self.executor.busy:           # a plan for the last episode is not for this one
            if self.executor.poll() is None:
                time.sleep(0.005)

    def get_action(self, ctx: ControlContext) -> DeviceOutput:
        self.after_action()                  # a caller that does not call it: the request goes now
        step, log = ctx.obs.step, []
        if ctx.instruction != self.instruction:
            self._switch(ctx.instruction, step, log)
        res = self.executor.poll(step)
        if res is not None and (fault := self._accept(res, step)):
            return self._fault(fault, log)
        if self._needs_plan(step) and not self.executor.busy:
            if self.config.inference != LOCKSTEP and self.active is not None and ctx.obs.rgb is not None:
                # asynchronous, and this step's action comes from the active chunk: the request
                # (route cue, proprioception, the frame to the planner: about 1 ms) waits until
                # the action has gone out, the same request a millisecond later
                self._deferred = (ctx, step)
            else:
                self._request(ctx, step)
                res = self.executor.poll(step)
                if res is not None and (fault := self._accept(res, step)):
                    return self._fault(fault, log)
        action = self._next_action(step, log)
        return DeviceOutput(self._safe(action, ctx.mode, np.asarray(ctx.obs.bend_deg, float), step, log), log=log)

    def after_action(self) -> None:
        if self._deferred is not None:
            ctx, step = self._deferred
            self._deferred = None
            self._request(ctx, step)

    # -- planning -----------------------------------------------------------------------------------
    def _clear(self, instruction: str | None) -> None:
        self._deferred: tuple[ControlContext, int] | None = None
        self.instruction = instruction
        self.plans: dict[str, _Plan] = {}
        self.active: _Plan | None = None
        self.active_since = 0
        self.replan_now = True
        self._holding = False

    def _switch(self, instruction: str, step: int, log: list) -> None:
        """The active chunk belongs to the old instruction: drop it, take the standby
        chunk for the new one if it is recent, and replan now."""
        had = self.instruction is not None
        self.instruction, self.replan_now = instruction, True
        standby = self.plans.get(instruction)
        fresh = standby is not None and step - standby.frame_step <= self.config.standby_max_age_steps
        self.active, self.active_since = (standby, step) if fresh else (None, step)
        if had:
            log.append((LogKind.NOTE, {"message": "instruction switch: active chunk dropped, " +
                                       (f"standby chunk from step {standby.frame_step} takes over" if fresh
                                        else "no recent standby chunk, holding for a plan"),
                                       "instruction": instruction, "step": step}))

    def _lead_steps(self) -> int:
        """Control steps a plan is expected to take: ask that much before it is due."""
        cfg = self.config
        if cfg.inference == LOCKSTEP:
            lead = cfg.lockstep_delay_steps
        else:
            recent = self.stats["inference_s"][-8:]
            lead = int(np.ceil(np.median(recent) * cfg.control_hz)) if recent else 2
        return min(max(lead, 0), cfg.execute_steps - 1)

    def _needs_plan(self, step: int) -> bool:
        """Ask `lead` steps before the active chunk has run its 8, so the next one lands then."""
        if self.replan_now or self.active is None:
            return True
        return step - self.active_since >= self.config.execute_steps - self._lead_steps()

    def _request(self, ctx: ControlContext, step: int) -> None:
        names = [self.instruction]
        if self.config.standby:
            names.append(other_anchor(self.instruction))
        obs, inputs, ablate = ctx.obs, self.policy.inputs, self.config.ablate
        proprio = proprio_vector(obs.depth_mm, obs.bend_deg, obs.motors) if inputs.proprio else None
        if "proprio" in ablate:
            if self._proprio0 is None:
                self._proprio0 = proprio
            proprio = self._proprio0
        route = (STRAIGHT_AHEAD if "route" in ablate else self._route(ctx)) if inputs.route else None
        try:
            rgb = ctx.frame()
        except TwinError as e:
            raise PolicyError(f"the policy needs the tip camera: {e}") from None
        if "frames" in ablate:
            rgb = np.full_like(rgb, GREY)
        # the chunk is aligned to the frame's step: a pipelined frame shows the pose of the step before
        frame_step = step - obs.frame_latency_steps
        self.executor.submit(PlanRequest(frame_step, rgb, tuple(names), np.asarray(obs.action, float),
                                         self.config.seed + step, proprio, route))
        self.replan_now = False

    def _route(self, ctx: ControlContext) -> np.ndarray:
        """The route cue of the frame's pose: the planned route is the twin's path to the
        active target (a platform with a tracked tip and a planned route has the same)."""
        if ctx.twin is None:
            raise PolicyError("this policy needs the route cue, and the control loop has no planned route (no twin)")
        obs = ctx.obs
        direction = np.random.default_rng([self.config.seed, 7]).normal(size=3)
        offset = direction / np.linalg.norm(direction) * self.config.route_error_mm * 1e-3
        # a route shifted by +offset is seen from the tip as the true route from tip - offset
        return route_cue(ctx.twin.paths[obs.target], obs.tip_rest_m - offset, obs.tip_quat_xyzw)

    def _accept(self, res: PlanResult, step: int) -> str | None:
        """Store a finished plan; returns a fault message instead if it failed."""
        self.stats["inference_s"].append(res.latency_s)
        if res.error is not None or res.request is None:
            return res.error
        self.stats["plans"] += 1
        for name, chunk in zip(res.request.instructions, res.chunks):
            self.plans[name] = _Plan(chunk, res.request.step)
        if self.instruction in res.request.instructions:
            self.active, self.active_since = self.plans[self.instruction], step
        return None

    def _next_action(self, step: int, log: list) -> np.ndarray:
        if self.active is not None:
            idx = step - self.active.frame_step
            if idx < len(self.active.chunk):
                self._holding = False
                return self.active.chunk[idx].copy()
        self.stats["exhausted_steps"] += int(self.active is not None)
        if not self._holding:      # log the start of a hold, not every held step
            self._holding = True
            log.append((LogKind.NOTE, {"message": "no chunk to execute: holding still until the plan lands",
                                       "step": step}))
        return np.zeros(3)

    # -- safety -------------------------------------------------------------------------------------
    def _safe(self, action: np.ndarray, mode: Mode, bend: np.ndarray, step: int, log: list) -> np.ndarray:
        """Motor limits; no advance under urgent retraction; no bending further out once
        the tip is bent `max_bend_deg` (bend [2] achieved, up/down and left/right)."""
        lim = np.asarray(self.config.motor_limits, dtype=np.float64)
        safe = np.clip(action, -lim, lim)
        what = "motor limit"
        if self.config.clamp_advance_in_retract and mode == Mode.RETRACT and safe[0] < 0:
            safe[0], what = 0.0, "advance blocked under urgent retraction"
        total = float(np.hypot(*bend))
        if total >= self.config.max_bend_deg:
            radial = bend / total                      # (ud, lr) direction of the bend
            outward = float(safe[1:] @ radial)
            if outward > 0:                            # keep the part that bends along or back
                safe[1:] -= outward * radial
                what = "bend held at its limit"
        if np.any(safe != action):
            self.stats["interventions"] += 1
            log.append((LogKind.INTERVENTION, {"message": what, "step": step, "requested": action.round(3).tolist(),
                                               "sent": safe.round(3).tolist()}))
        return safe

    def _fault(self, message: str, log: list) -> DeviceOutput:
        self.stats["faults"] += 1
        self._clear(self.instruction)
        log.append((LogKind.FAULT, {"message": message + "; holding still, control back to the operator"}))
        return DeviceOutput(np.zeros(3), events=[ControlEvent.RELEASE], log=log)
