"""What a machine needs for what it does: the policy loads and plans on a machine without
the simulator's stack, `endolift-twin --help` builds no simulator, and the one
`policy_frame()` gives the policy the same pixels in training, inference, the Gymnasium
environment and from the camera."""

import json
import subprocess
import sys

import numpy as np
import pytest

from twin.policy_frame import policy_frame

SIMULATOR = ("pybullet", "open3d", "skimage", "twin.sim", "twin.phantoms", "pygame")


def _fresh(code: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd="/")
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_the_policy_plans_without_loading_the_simulator():
    got = _fresh(f"""
import json, sys
import numpy as np
import endolift.policy
from endolift.policy import Policy
p = Policy.load(str(endolift.policy.SHIPPED))
chunk = p.predict(np.zeros((480, 480, 3), np.uint8), "urgent retraction", [0, 0, 0], proprio=np.zeros(6),
                  route=[0.0, 0.0, 1.0])
print(json.dumps({{"shape": list(chunk.motor.shape), "loaded": [m for m in {SIMULATOR!r} if m in sys.modules]}}))
""")
    assert got == {"shape": [32, 3], "loaded": []}


def test_the_help_builds_no_simulator():
    got = _fresh(f"""
import contextlib, io, json, sys
from endolift.cli import build_parser
with contextlib.redirect_stdout(io.StringIO()) as text:
    try:
        build_parser(["--help"]).parse_args(["--help"])
    except SystemExit:
        pass
print(json.dumps({{"commands": "demonstrator (expert)" in text.getvalue(),
                  "loaded": [m for m in {SIMULATOR + ("torch",)!r} if m in sys.modules]}}))
""")
    assert got == {"commands": True, "loaded": []}


def test_training_inference_gym_and_camera_see_the_same_policy_frame(tmp_path):
    import gymnasium as gym

    from endolift.policy import Policy
    from endolift.policy.interface import frame_batch
    from endolift.training.data import LoaderConfig, SessionDataset
    from sessions import TRIGGERED, plan, record_short
    from teleop.sessions.reader import SessionReader

    size = 64
    env = gym.make("EndoLIFT/Colon-v0", frame_px=size)
    try:
        obs, _ = env.reset(seed=4)
        frame = env.unwrapped.twin_obs.rgb                       # the camera's 480 px frame
        assert np.array_equal(obs["rgb"], policy_frame(frame, size))                      # Gymnasium
        policy = Policy.shipped()
        served = frame_batch(frame, policy.cfg.backbone.image_size)[0]
        assert policy.cfg.backbone.image_size == size and np.array_equal(served, policy_frame(frame, size))
        record_short(env.unwrapped.twin, tmp_path / "s.h5", [plan(0, 4), plan(1, 5, TRIGGERED, 0.02)], max_steps=12)
    finally:
        env.close()
    with SessionReader(tmp_path / "s.h5") as r:
        stored = [r.frame(i) for i in range(r.num_steps)]
    for cache in (True, False):                                  # training, from the frame cache and without
        data = SessionDataset(tmp_path, "all", LoaderConfig(image_size=size, frame_cache=cache))
        for i in (0, len(data) - 1):
            sample = data[i]
            ref = next(e for e in data.episodes if e.key == sample["episode"])
            image = sample["image"].permute(1, 2, 0).numpy()
            assert np.array_equal(image, policy_frame(stored[ref.start + sample["frame_index"]], size))
    assert policy_frame(frame, 480) is frame                     # the camera's own size: the frame itself


@pytest.mark.parametrize("size", [16, 64, 224])
def test_policy_frame_is_an_area_average(size):
    rgb = np.random.default_rng(0).integers(0, 256, (480, 480, 3), dtype=np.uint8)
    small = policy_frame(rgb, size)
    assert small.shape == (size, size, 3) and small.dtype == np.uint8
    if 480 % size == 0:                                          # whole blocks: the block means, rounded
        k = 480 // size
        means = rgb.reshape(size, k, size, k, 3).astype(float).mean(axis=(1, 3))
        assert np.abs(small.astype(float) - means).max() <= 0.5 + 1e-9
