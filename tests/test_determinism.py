"""Same seed + same actions -> bit-identical tip poses, across fresh processes and
across a snapshot/restore (the Gymnasium env_checker idea, for the twin)."""

import copy
import json
import os
import subprocess
import sys

import numpy as np

from twin.demonstrator import Demonstrator
from twin.mode import Mode

SCRIPT = r"""
import json, sys
from twin.sim import Twin
from twin.demonstrator import Demonstrator
from twin.mode import Mode
tw = Twin(sys.argv[1], render=False)
obs = tw.reset(seed=7)
ex = Demonstrator.for_twin(tw)
poses = []
for k in range(80):
    obs = tw.step(ex.act(obs, Mode.ADVANCE))
    poses.append([float(v).hex() for v in list(obs.tip_pos_m) + list(obs.tip_quat_xyzw)])
print(json.dumps(poses))
"""


def _run(phantom):
    out = subprocess.run([sys.executable, "-c", SCRIPT, phantom], capture_output=True, text=True, check=True,
                         env=dict(os.environ))
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_two_fresh_processes_give_bit_identical_tip_poses():
    a, b = _run("colon"), _run("colon")
    assert len(a) == 80
    assert a == b
    # and the episode really moved: the tip advanced more than 5 cm
    p0 = np.array([float.fromhex(v) for v in a[0][:3]])
    p1 = np.array([float.fromhex(v) for v in a[-1][:3]])
    assert np.linalg.norm(p1 - p0) > 0.05


def test_snapshot_restore_continues_bit_identically(colon_twin):
    tw = colon_twin
    obs = tw.reset(seed=3)
    ex = Demonstrator.for_twin(tw)

    def drive(n):
        nonlocal obs
        poses = []
        for _ in range(n):
            obs = tw.step(ex.act(obs, Mode.ADVANCE), render=False)
            poses.append(np.concatenate([obs.tip_pos_m, obs.tip_quat_xyzw, obs.motors]))
        return np.array(poses)

    drive(60)                         # into the first flexure, with wall contact
    state, saved_demonstrator, saved_obs = tw.snapshot(), copy.deepcopy(ex), obs
    first = drive(40)
    tw.restore(state)
    ex, obs = saved_demonstrator, saved_obs
    second = drive(40)
    assert np.array_equal(first, second)
    assert tw.step_count == state.step + 40


def test_portable_snapshot_restores_the_world_in_another_twin():
    """The serialised part of a snapshot (no in-process cache) restores joint state,
    motors and tip pose exactly in a fresh twin of the same phantom."""
    import dataclasses

    from twin.sim import Twin

    with Twin("lung", render=False) as a, Twin("lung", render=False) as b:
        obs = a.reset(seed=2)
        for _ in range(30):
            obs = a.step([-40.0, 60.0, -30.0])
        state = dataclasses.replace(a.snapshot(), memory=None)
        b.reset(seed=5)
        restored = b.restore(state)
        assert np.array_equal(restored.tip_pos_m, obs.tip_pos_m)
        assert np.array_equal(restored.motors, obs.motors)
        assert restored.depth_mm == obs.depth_mm and b.step_count == 30
