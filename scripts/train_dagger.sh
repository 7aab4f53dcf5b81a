#!/usr/bin/env bash
# How the DAgger policy (endolift/checkpoints/endolift-cpu-dagger) is made from a fresh clone on
# a 2-core CPU, colon data only (lung and stomach stay unseen):
#   1. demonstrations by the demonstrator in four colon phantoms (procedural seeds 0-3:
#      other bends, folds and mucosa textures), 12 episodes each, half of them triggered
#      retractions;
#   2. base imitation: 64 px frames in 8 px patches (an 8 x 8 token grid), the previous
#      action plus the robot's proprioception in the state;
#   3. DAgger in the colon phantoms, three rounds: the policy drives (beta-mixed with the
#      demonstrator), the demonstrator labels every state it visits, the policy is
#      fine-tuned on everything so far; each round's closed-loop result in the colon;
#   4. the instruction-conditioning stage (LoRA only) for held-out commands.
# Every step resumes where it stopped when the script is run again. DATA and RUNS may be moved.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-data/colon-v2}
RUNS=${RUNS:-runs/dagger-cpu}
STEPS=${STEPS:-3000}
POLICY_ARGS=(--preset cpu --variant endolift --image-size 64 --patch-size 8 --proprio)
t0=$(date +%s)

for ps in 0 1 2 3; do
  [ -f "$DATA/colon_seed${ps}_summary.json" ] || \
    endolift-twin record --phantom colon --phantom-seed "$ps" --seed "$ps" --episodes 12 --out "$DATA" --quiet \
      || true     # a failed demonstration is kept and reported in the summary; the run goes on
done
endolift-twin train --data "$DATA" --out "$RUNS/base" "${POLICY_ARGS[@]}" --steps "$STEPS" --skip-failed --quiet
endolift-twin dagger --phantom colon --phantom-seeds 0,1,2 --rounds 3 --episodes-per-round 16 \
    --init "$RUNS/base/policy" --data "$DATA" --out "$RUNS/dagger" --finetune-steps 600 --eval-trials 10 --skip-failed \
    --quiet
endolift-twin train --data "$DATA" --data "$RUNS/dagger/round_01/sessions" --data "$RUNS/dagger/round_02/sessions" \
    --data "$RUNS/dagger/round_03/sessions" \
    --out "$RUNS/condition" "${POLICY_ARGS[@]}" --stage condition --init "$RUNS/dagger/round_03/train/policy" \
    --steps 2000 --condition-frames 1200 --anchor-fraction 0.2 --skip-failed --quiet
mkdir -p endolift/checkpoints && rm -rf endolift/checkpoints/endolift-cpu-dagger
cp -r "$RUNS/condition/policy" endolift/checkpoints/endolift-cpu-dagger
python3 - "$DATA" "$(( $(date +%s) - t0 ))" <<'PY'      # the recipe joins the training commands in the metadata
import json, pathlib, sys
p = pathlib.Path("endolift/checkpoints/endolift-cpu-dagger/metadata.json")
meta = json.loads(p.read_text())
meta["data_command"] = f"endolift-twin record --phantom colon --phantom-seed K --seed K --episodes 12 --out {sys.argv[1]} (K = 0..3)"
meta["recipe"] = "scripts/train_shipped.sh"
meta["recipe_wall_s"] = int(sys.argv[2])
p.write_text(json.dumps(meta, indent=2, ensure_ascii=False))
PY
echo "DAgger policy written in $(( ($(date +%s) - t0) / 60 )) min"
