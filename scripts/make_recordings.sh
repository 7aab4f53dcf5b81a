#!/usr/bin/env bash
# Regenerate the committed regression sessions in recordings/ (a few MB in all):
# per phantom, one forward and one triggered-retraction demonstrator episode without frames,
# a short scripted teleop session with frames, and a real-style session imported from
# MP4 + CSV (scripts/make_real_recording.py).
set -euo pipefail
cd "$(dirname "$0")/.."
rm -f recordings/*.h5 recordings/*.json
for phantom in colon lung stomach; do
    endolift-twin record --phantom "$phantom" --episodes 2 --retract-fraction 0.5 --workers 1 --no-frames \
        --seed 1 --out recordings --quiet
done
endolift-twin teleop --phantom colon --device script --script docs/examples/teleop_script.json --steps 4 \
    --record recordings/colon_teleop_frames.h5 --compression blosc-zstd-bitshuffle
python3 scripts/make_real_recording.py
ls -la recordings
