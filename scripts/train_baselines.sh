#!/usr/bin/env bash
# The paper's baselines ("Baselines and Ablations") on the paper-input EndoLIFT's data, with its
# split, its counterfactual labels and mirrored samples, on the paper's inputs (frame,
# instruction, previous action), by `endolift-twin baseline train`:
#   DINOv2 + MLP, Qwen3-VL + MLP, Qwen3-VL + GR00T-style flow head,
# each STEPS optimizer steps at batch 32 (default 3000: the recipe's base imitation stage, the
# stage that learns from the demonstrations alone). CPU sizes from random init: stand-ins
# with the papers' designs, not their pretrained representations. With ENDOLIFT=FOLDER (the
# paper-input EndoLIFT) also ModeFlag-LCRF by the paper's protocol: from that checkpoint, two
# epochs on its frozen chunks of the demonstrations' frames, LoRA fixed, the mode encoder and
# the action expert learning (METHODS may name modeflag alone). Every run resumes where it
# stopped. DATA is the recipe's (INPUTS=paper scripts/train_recipe.sh, stage 1-2); the
# folders go to RUNS/<method>/policy, and only `--ship` copies them to
# endolift/checkpoints/baseline-<method> (what `endolift-twin paper` evaluates by default).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/ship_flag.sh train_baselines "$@"
DATA=${DATA:-data/colon-recipe}
RUNS=${RUNS:-runs/baselines}
STEPS=${STEPS:-3000}
METHODS=${METHODS:-dino-mlp qwen-mlp qwen-groot${ENDOLIFT:+ modeflag}}
if [ ! -f "$DATA/.relabelled" ]; then
  echo "train_baselines: $DATA has no counterfactual labels yet; run INPUTS=paper scripts/train_recipe.sh" \
       "(its stages 1-2 record and label the demonstrations) or set DATA" >&2
  exit 1
fi
for m in $METHODS; do
  t0=$(date +%s)
  if [ "$m" = modeflag ]; then
    [ -n "${ENDOLIFT:-}" ] || { echo "train_baselines: modeflag needs ENDOLIFT=FOLDER (its teacher)" >&2; exit 2; }
    [ -d "$RUNS/$m/policy" ] || endolift-twin train --stage modeflag --variant modeflag --init "$ENDOLIFT" \
        --data "$DATA" --out "$RUNS/$m" --epochs 2 --lr 2e-4 --counterfactual --mirror --skip-failed --quiet
  else
    [ -d "$RUNS/$m/policy" ] || endolift-twin baseline train --method "$m" --data "$DATA" --out "$RUNS/$m" \
        --steps "$STEPS" --counterfactual --mirror --skip-failed --val-every 1000 --ckpt-every 500 --quiet
  fi
  echo "train_baselines: $m done in $(( ($(date +%s) - t0) / 60 )) min"
  SHIPPED=endolift/checkpoints/baseline-$m; [ "$m" = modeflag ] && SHIPPED=endolift/checkpoints/endolift-cpu-paper-inputs-modeflag
  if ((SHIP)); then
    echo "--ship: replacing $SHIPPED with $RUNS/$m/policy"
    rm -rf "$SHIPPED" && cp -r "$RUNS/$m/policy" "$SHIPPED"
  fi
done
