#!/usr/bin/env bash
# The shipped policy's recipe in one pass, with today's demonstrator from the first step
# (the staged history it was first made by, scripts/train_dagger.sh, is in docs/experiments.md: seven stages, each
# undoing a shortcut the one before had learnt, 2 h 46 min of compute). Colon data only:
#   1. demonstrations by the demonstrator in four colon phantoms (procedural seeds 0-3),
#      12 episodes each, half of them triggered retractions;
#   2. counterfactual labels (relabel): every recorded state also labelled under the other
#      instruction, so from the first step only the instruction tells advance from retract;
#   3. base imitation: 64 px frames in 8 px patches, proprioception and the route cue
#      (twin/route.py: where the planned route goes on, seen from the tip; leave --route out
#      for the paper's inputs), each frame under both instructions, half the latents from
#      the prior as at inference, mirrored samples, the random-init language model learning
#      in full;
#   4. DAgger in colon phantoms 0-2, two rounds (beta 0.5, 0.25), same fine-tuning settings;
#   5. the instruction-conditioning stage (LoRA only);
#   6. a last fine-tune on the demonstrations and both rounds;
#   7. a finishing DAgger round from it (beta 0.25), its fine-tune co-trained on paraphrases:
#      half the samples under a perturbed paraphrase of their mode (distractors, word dropout),
#      the language model learning in full. The random-init stand-in knows no words the
#      paper's pretrained PaliGemma knows, and LoRA-only conditioning (stage 5) left the
#      unseen commands near 0.8 (docs/experiments.md: *Which weights learn the words*).
# Every stage resumes where it stopped when the script is run again. DATA, RUNS and OUT may be moved.
# The policy goes to OUT (default runs/recipe/policy); only `--ship` replaces the shipped checkpoint,
# endolift/checkpoints/endolift-cpu-dagger, with it, and says so.
# VARIANT=no-vtl|modeflag trains an ablation by the same recipe (matched training; give it its
# own RUNS and OUT, DATA may be shared). INPUTS=paper trains on the paper's inputs only (frame,
# instruction, previous action: no --proprio, no --route). modeflag has no language interface: its language
# model is not trained, it has no conditioning stage and its finishing round no paraphrases.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/ship_flag.sh train_recipe "$@"
DATA=${DATA:-data/colon-recipe}
RUNS=${RUNS:-runs/recipe}
OUT=${OUT:-$RUNS/policy}
SHIPPED=endolift/checkpoints/endolift-cpu-dagger
VARIANT=${VARIANT:-endolift}
INPUTS=${INPUTS:-route}
case "$INPUTS" in
  route) STATE=(--proprio --route) ;;
  paper) STATE=() ;;
  *) echo "train_recipe: INPUTS must be route or paper, got $INPUTS" >&2; exit 2 ;;
esac
POLICY_ARGS=(--preset cpu --variant "$VARIANT" --image-size 64 --patch-size 8 "${STATE[@]}")
LANGUAGE=(--train-language); [ "$VARIANT" = modeflag ] && LANGUAGE=()
PARAPHRASES=(--paraphrase-fraction 0.5 --distractors --word-dropout 0.2); [ "$VARIANT" = modeflag ] && PARAPHRASES=()
FT=(--counterfactual --prior-fraction 0.5 --mirror --skip-failed --quiet)
t0=$(date +%s)
stage() { echo "recipe: $1 done at $(( ($(date +%s) - t0) / 60 )) min"; }

for ps in 0 1 2 3; do
  [ -f "$DATA/colon_seed${ps}_summary.json" ] && continue
  if compgen -G "$DATA/colon_seed${ps}_part*.h5" >/dev/null; then     # parts without a summary: cut off mid-way
    echo "recipe: $DATA holds an interrupted recording of colon phantom $ps (part files, no summary);" \
         "move its colon_seed${ps}_part*.h5 elsewhere and run again" >&2
    exit 1
  fi
  endolift-twin record --phantom colon --phantom-seed "$ps" --seed "$ps" --episodes 12 --out "$DATA" --quiet \
    || true     # a failed demonstration is kept and reported in the summary; the run goes on
done
stage demonstrations
# `;`, not `&&`: under set -e a failing command left of `&&` would not stop the script
[ -f "$DATA/.relabelled" ] || { endolift-twin relabel "$DATA" --quiet; touch "$DATA/.relabelled"; }
stage "counterfactual labels"
[ -d "$RUNS/base/policy" ] || endolift-twin train --data "$DATA" --out "$RUNS/base" "${POLICY_ARGS[@]}" \
    --steps 3000 "${LANGUAGE[@]}" --val-every 1000 --ckpt-every 500 "${FT[@]}"
stage "base imitation"
endolift-twin dagger --phantom colon --phantom-seeds 0,1,2 --rounds 2 --episodes-per-round 16 \
    --init "$RUNS/base/policy" --data "$DATA" --out "$RUNS/dagger" --finetune-steps 800 --lr 2e-4 \
    --eval-trials 0 "${FT[@]}"
stage DAgger
ALL=(--data "$DATA" --data "$RUNS/dagger/round_01/sessions" --data "$RUNS/dagger/round_02/sessions")
LAST="$RUNS/dagger/round_02/train/policy"
if [ "$VARIANT" != modeflag ]; then
  [ -d "$RUNS/condition/policy" ] || endolift-twin train "${ALL[@]}" --out "$RUNS/condition" "${POLICY_ARGS[@]}" \
      --stage condition --init "$LAST" --steps 2000 --condition-frames 2400 --anchor-fraction 0.2 "${FT[@]}"
  LAST="$RUNS/condition/policy"
  stage conditioning
fi
[ -d "$RUNS/final/policy" ] || endolift-twin train "${ALL[@]}" --out "$RUNS/final" "${POLICY_ARGS[@]}" \
    --init "$LAST" --steps 1500 --lr 2e-4 --val-every 500 --ckpt-every 500 "${FT[@]}"
stage "last fine-tune"
endolift-twin dagger --phantom colon --phantom-seeds 0,1,2 --rounds 1 --episodes-per-round 16 --beta0 0.25 \
    --init "$RUNS/final/policy" --data "$DATA" --out "$RUNS/finish" --finetune-steps 1500 --lr 2e-4 \
    --eval-trials 0 "${LANGUAGE[@]}" "${PARAPHRASES[@]}" "${FT[@]}"
stage "finishing round"
mkdir -p "$(dirname "$OUT")" && rm -rf "$OUT" && cp -r "$RUNS/finish/round_01/train/policy" "$OUT"
python3 - "$OUT" "$DATA" "$(( $(date +%s) - t0 ))" <<'PY'      # the recipe joins the training commands in the metadata
import json, pathlib, sys
p = pathlib.Path(sys.argv[1]) / "metadata.json"
meta = json.loads(p.read_text())
meta["data_command"] = f"endolift-twin record --phantom colon --phantom-seed K --seed K --episodes 12 --out {sys.argv[2]} (K = 0..3)"
meta["recipe"] = "scripts/train_recipe.sh"
meta["recipe_wall_s"] = int(sys.argv[3])
p.write_text(json.dumps(meta, indent=2, ensure_ascii=False))
PY
echo "policy written to $OUT in $(( ($(date +%s) - t0) / 60 )) min"
if ((SHIP)); then
  echo "--ship: replacing the shipped checkpoint $SHIPPED with $OUT"
  rm -rf "$SHIPPED" && cp -r "$OUT" "$SHIPPED"
fi
