"""How hard the phantom wall is: a probe sphere of the tube's radius pressed onto it
with a known force, and the indentation it settles at (the wall model's check)."""

from __future__ import annotations

import numpy as np
from twin.quiet import pybullet as pb


def probe_wall(twin, force_n: float, seconds: float = 1.0) -> float:
    """Wall indentation in mm under a steady push of `force_n` newtons: a probe sphere
    of the tube's radius is pressed outwards on the wall beside the start region and
    left to settle. The twin's own state is untouched."""
    c, r = twin.client, twin.cfg.scope.radius_m
    saved = twin.snapshot()
    root = twin.phantom.branches[0].centerline
    s = twin.start_s + 0.01
    centre, t = root.point_at(s), root.tangent_at(s)
    side = np.cross(t, [0.0, 0.0, 1.0] if abs(t[2]) < 0.9 else [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    hit = pb.rayTest(centre.tolist(), (centre + side * 0.2).tolist(), physicsClientId=c)[0]
    # start just touching the wall (a probe thrown at it would tunnel through)
    start = np.array(hit[3]) - side * (r + 2e-4) if hit[0] in twin.wall_bodies else centre
    if twin.camera is not None:      # the EGL renderer draws bodies without visuals too: the probe's
        twin.camera.make_current()   # buffers go into this twin's context, and come out of it
    shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=r, physicsClientId=c)
    # heavy enough that one substep of the push moves it far less than its radius
    probe = pb.createMultiBody(0.2, shape, -1, start.tolist(), physicsClientId=c)
    pb.changeDynamics(probe, -1, linearDamping=0.9, angularDamping=0.9, physicsClientId=c)
    pb.setCollisionFilterPair(probe, twin.body, -1, -1, 0, physicsClientId=c)
    for link in range(pb.getNumJoints(twin.body, physicsClientId=c)):
        pb.setCollisionFilterPair(probe, twin.body, -1, link, 0, physicsClientId=c)
    indent = []
    for k in range(int(seconds / twin.cfg.physics.dt)):
        at = pb.getBasePositionAndOrientation(probe, physicsClientId=c)[0]   # through the centre: no torque
        pb.applyExternalForce(probe, -1, (side * force_n).tolist(), at, pb.WORLD_FRAME, physicsClientId=c)
        pb.stepSimulation(physicsClientId=c)
        cps = [cp for cp in pb.getContactPoints(probe, physicsClientId=c) if cp[2] in twin.wall_bodies]
        indent.append(max((-cp[8] for cp in cps), default=0.0))
    pb.removeBody(probe, physicsClientId=c)
    twin.restore(saved)
    tail = indent[len(indent) // 2:]       # settled half
    return float(np.mean(tail) * 1e3)


def press_tip(twin, seed: int, force_n: float = 8.0, max_steps: int = 400):
    """Bend the tip hard towards the wall while advancing, until the bending section and tip
    press with `force_n` (or `max_steps`); returns the last observation (frames off)."""
    obs = twin.reset(seed=seed)
    for k in range(max_steps):
        obs = twin.step([-50.0, 120.0, 0.0] if k < 60 else [-50.0, 0.0, 0.0], render=False)
        if k >= 60 and obs.tip_contact_force_n >= force_n:
            break
    return obs
