#!/usr/bin/env bash
# How the first release's policy (endolift/checkpoints/endolift-cpu) and the ablations were made,
# on a 2-core CPU: record colon demonstrations, train the base policy, run the
# instruction-conditioning stage, then the ablations (2000 steps each). DATA and RUNS may be moved.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-data/colon48}
RUNS=${RUNS:-runs}
[ -d "$DATA" ] || endolift-twin record --phantom colon --episodes 48 --seed 0 --out "$DATA"
endolift-twin train --data "$DATA" --out "$RUNS/endolift-base" --preset cpu --variant endolift --steps 4000 --quiet
endolift-twin train --data "$DATA" --out "$RUNS/endolift-cond" --preset cpu --variant endolift --stage condition \
    --init "$RUNS/endolift-base/policy" --steps 2000 --condition-frames 1200 --anchor-fraction 0.2 --quiet
mkdir -p endolift/checkpoints && rm -rf endolift/checkpoints/endolift-cpu
cp -r "$RUNS/endolift-cond/policy" endolift/checkpoints/endolift-cpu
python3 - <<PY      # the data command joins the training commands in the shipped metadata
import json, pathlib
p = pathlib.Path("endolift/checkpoints/endolift-cpu/metadata.json")
meta = json.loads(p.read_text())
meta["data_command"] = "endolift-twin record --phantom colon --episodes 48 --seed 0 --out $DATA"
meta["recipe"] = "scripts/train_shipped.sh"
p.write_text(json.dumps(meta, indent=2, ensure_ascii=False))
PY
endolift-twin train --data "$DATA" --out "$RUNS/no-vtl" --preset cpu --variant no-vtl --steps 2000 --quiet
endolift-twin train --data "$DATA" --out "$RUNS/modeflag" --preset cpu --variant modeflag --steps 2000 --quiet
