"""Written by LeRobot 0.4.4 itself (its own LeRobotDataset.create / add_frame / save_episode),
in a virtual environment of its own (lerobot pins torch < 2.11): a small dataset another
platform might record, for tests/test_lerobot_export.py. Not run by the tests.

    python make.py OUT_DIR
"""
import shutil
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

root = Path(sys.argv[1])
if root.exists():
    shutil.rmtree(root)
features = {
    "action": {"dtype": "float32", "shape": (3,), "names": ["a_fwd", "a_ud", "a_lr"]},
    "observation.images.endoscope": {"dtype": "video", "shape": (48, 64, 3), "names": ["height", "width", "channels"]},
}
ds = LeRobotDataset.create("lab/scope", fps=20, features=features, root=root, robot_type="other_endoscope",
                           use_videos=True)
yy, xx = np.mgrid[0:48, 0:64]
for ep, (n, switch) in enumerate([(24, None), (30, 12), (20, None)]):
    for i in range(n):
        retract = switch is not None and i >= switch
        r = np.hypot(yy - 24 - 4 * np.sin(i / 5), xx - 32 - 4 * np.cos(i / 5))      # a dark lumen that moves
        img = np.stack([180 - 2.5 * np.minimum(r, 40)] * 3, -1).clip(0, 255).astype(np.uint8)
        img[..., 0] = np.clip(img[..., 0].astype(int) + 40, 0, 255)
        ds.add_frame({"action": np.array([30.0 if retract else -30.0, 10.0 * np.sin(i / 4), 5.0 * ep], np.float32),
                      "observation.images.endoscope": img,
                      "task": "urgent retraction" if retract else "forward navigation"})
    ds.save_episode()
ds.finalize()
print("ok", root)
