#!/usr/bin/env bash
# How the real-time policy (endolift/checkpoints/endolift-cpu-distilled) is made from the
# shipped one on a 2-core machine, about 30 min:
#   1. demonstrations in four colon phantoms (procedural seeds 0-3), 6 episodes each: only
#      their frames are used (the teacher labels them), so the demonstrator's success does
#      not matter;
#   2. the shipped policy labels 8000 frames of the train episodes under both instructions,
#      and the 64-wide, 2-block action expert learns its chunks (endolift-twin distill).
# Recordings resume per phantom when the script is run again. DATA, RUN and OUT may be moved.
# The policy goes to OUT (default runs/distill/student); only `--ship` replaces the shipped student,
# endolift/checkpoints/endolift-cpu-distilled, with it, and says so.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/ship_flag.sh distill_realtime "$@"
DATA=${DATA:-data/distill}
RUN=${RUN:-runs/distill}
OUT=${OUT:-$RUN/student}
SHIPPED=endolift/checkpoints/endolift-cpu-distilled
TEACHER=${TEACHER:-endolift/checkpoints/endolift-cpu-dagger}
t0=$(date +%s)

for ps in 0 1 2 3; do
  [ -f "$DATA/colon_seed${ps}_summary.json" ] && continue
  endolift-twin record --phantom colon --phantom-seed "$ps" --seed "$ps" --episodes 6 --out "$DATA" --workers 2 \
    --headless --quiet
done
endolift-twin distill --teacher "$TEACHER" --data "$DATA" --out "$RUN" --frames 8000 --steps 6000 --quiet
mkdir -p "$(dirname "$OUT")" && rm -rf "$OUT" && cp -r "$RUN/policy" "$OUT"
python3 - "$OUT" "$DATA" <<'PY'      # how the frames were made, beside the distil command
import json, pathlib, sys
p = pathlib.Path(sys.argv[1]) / "metadata.json"
meta = json.loads(p.read_text())
meta["data_command"] = ("endolift-twin record --phantom colon --phantom-seed K --seed K --episodes 6 --workers 2 "
                        f"--out {sys.argv[2]} (K = 0..3)")
meta["recipe"] = "scripts/distill_realtime.sh"
p.write_text(json.dumps(meta, indent=2, sort_keys=True))
PY
echo "policy written to $OUT in $(( ($(date +%s) - t0) / 60 )) min"
if ((SHIP)); then
  echo "--ship: replacing the shipped student $SHIPPED with $OUT"
  rm -rf "$SHIPPED" && cp -r "$OUT" "$SHIPPED"
fi
