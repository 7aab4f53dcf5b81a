"""The real-style regression session in recordings/: a twin-made robot session with a
150 ms command latency, a 10 % axial scale error, 5 ms timestamp jitter and 5 % dropped
frames, written as the MP4 + CSV layout labs have and imported from it like a real log.
Its floor for the replay plugin is the twin's similarity with the known drive, less 0.02."""

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py

from teleop.real.drive import Drive, replay, small_grey, ssim_scores
from teleop.real.mp4_csv import export_mp4_csv
from teleop.real.real_like import Distortion, make_real_like
from teleop.real.session import read_real
from twin.sim import Twin

out = Path(sys.argv[1] if len(sys.argv) > 1 else "recordings/colon_real_latency150_scale110.h5")
d = Distortion(latency_ms=150, axial_scale=1.1, jitter_ms=5, drop_rate=0.05, seed=3)
s = make_real_like("colon", 20, d)
with tempfile.TemporaryDirectory() as tmp:
    mp4, csv = export_mp4_csv(s, Path(tmp) / "tip.mp4", Path(tmp) / "host_loop.csv")
    out.unlink(missing_ok=True)
    subprocess.run(["endolift-twin", "import", "--mp4", str(mp4), "--csv", str(csv), "--out", str(out),
                    "--phantom", "colon", "--start-depth-mm", str(s.start_depth_mm), "--start-bend-deg",
                    *map(str, s.start_bend_deg), "--robot", f"twin-made: {d}"], check=True)
drive = Drive(latency_ms=d.latency_ms, axial_scale=d.axial_scale, bend_scale=d.bend_scale)
real = read_real(out)
with Twin("colon") as twin:
    ssim = float(ssim_scores(real, replay(twin, real, drive, keep=small_grey)["frames"]).mean())
with h5py.File(out, "a") as f:
    f.attrs["regression_drive"] = json.dumps(drive.__dict__)
    f.attrs["regression_ssim_min"] = round(ssim - 0.02, 4)
print(json.dumps({"session": str(out), "ssim": ssim, "size_mb": out.stat().st_size / 1e6}))
