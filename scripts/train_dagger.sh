#!/usr/bin/env bash
# How the shipped policy (endolift/checkpoints/endolift-cpu-dagger) is made from a fresh clone on
# a 2-core CPU, colon data only (lung and stomach stay unseen):
#   1. demonstrations by the demonstrator in four colon phantoms (procedural seeds 0-3:
#      other bends, folds and mucosa textures), 12 episodes each, half of them triggered
#      retractions;
#   2. base imitation: 64 px frames in 8 px patches (an 8 x 8 token grid), the previous
#      action plus the robot's proprioception in the state;
#   3. DAgger in the colon phantoms, three rounds: the policy drives (beta-mixed with the
#      demonstrator), the demonstrator labels every state it visits, the policy is
#      fine-tuned on everything so far; each round's closed-loop result in the colon;
#   4. counterfactual labels: every recorded state also labelled with the demonstrator's
#      action under the other instruction (relabel), and fine-tuning that trains each frame
#      under both, so only the instruction tells advance from retract: first with the
#      random-init language model learning in full (frozen, it blurs the text into the 64
#      image tokens), then with half the samples' latent drawn from the prior as at
#      inference (the posterior reads the mode off the target chunk: a shortcut past the text);
#   5. the instruction-conditioning stage (LoRA only) for held-out commands, on both too,
#      and a second one on 2,400 other frames (held-out commands 0.83 -> 0.88);
#   6. mirrored samples (--mirror: frames flipped, left/right and up/down quantities
#      negated): two more DAgger rounds and a longer fine-tune, so that the colon
#      phantoms' shared layout stops telling which way a turn goes (the stomach's
#      navigation 0/10 -> 4/10 on --seed 0);
#   7. urgent retraction at full speed: stages 1-6 ran with the earlier demonstrator, which
#      slowed its pull to 0.3 while the tip was bent over 30 degrees (--retract-min-speed 0.3),
#      so straightening outweighed the pull on 19-30 % of its retraction steps; every
#      recorded state's retraction is re-labelled with today's demonstrator (relabel
#      --retraction) and the policy fine-tuned on it.
# Every step resumes where it stopped when the script is run again. DATA and RUNS may be moved.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-data/colon-v2}
RUNS=${RUNS:-runs/dagger-cpu}
STEPS=${STEPS:-3000}
EVAL_TRIALS=${EVAL_TRIALS:-10}     # closed-loop colon trials per mode after each DAgger round (0: none, 21 min less)
POLICY_ARGS=(--preset cpu --variant endolift --image-size 64 --patch-size 8 --proprio)
EARLIER=(--retract-min-speed 0.3)   # the demonstrator of stages 1-6 (see 7)
t0=$(date +%s)

for ps in 0 1 2 3; do
  [ -f "$DATA/colon_seed${ps}_summary.json" ] || \
    endolift-twin record --phantom colon --phantom-seed "$ps" --seed "$ps" --episodes 12 --out "$DATA" --quiet \
      "${EARLIER[@]}" \
      || true     # a failed demonstration is kept and reported in the summary; the run goes on
done
endolift-twin train --data "$DATA" --out "$RUNS/base" "${POLICY_ARGS[@]}" --steps "$STEPS" --skip-failed --quiet
endolift-twin dagger --phantom colon --phantom-seeds 0,1,2 --rounds 3 --episodes-per-round 16 \
    --init "$RUNS/base/policy" --data "$DATA" --out "$RUNS/dagger" --finetune-steps 600 --eval-trials "$EVAL_TRIALS" --skip-failed \
    --quiet "${EARLIER[@]}"
ALL=(--data "$DATA" --data "$RUNS/dagger/round_01/sessions" --data "$RUNS/dagger/round_02/sessions"
     --data "$RUNS/dagger/round_03/sessions")
endolift-twin relabel "$DATA" "$RUNS"/dagger/round_0{1,2,3}/sessions --quiet "${EARLIER[@]}"
CF=(--counterfactual --skip-failed --quiet)
endolift-twin train "${ALL[@]}" --out "$RUNS/cf-lang" "${POLICY_ARGS[@]}" --init "$RUNS/dagger/round_03/train/policy" \
    --steps 1500 --lr 2e-4 --train-language --val-every 500 --ckpt-every 500 "${CF[@]}"
endolift-twin train "${ALL[@]}" --out "$RUNS/cf-prior" "${POLICY_ARGS[@]}" --init "$RUNS/cf-lang/policy" \
    --steps 1000 --lr 2e-4 --train-language --prior-fraction 0.5 --val-every 500 --ckpt-every 500 "${CF[@]}"
endolift-twin train "${ALL[@]}" --out "$RUNS/condition" "${POLICY_ARGS[@]}" --stage condition \
    --init "$RUNS/cf-prior/policy" --steps 2000 --condition-frames 1200 --anchor-fraction 0.2 \
    --prior-fraction 0.5 "${CF[@]}"
endolift-twin train "${ALL[@]}" --out "$RUNS/condition2" "${POLICY_ARGS[@]}" --stage condition \
    --init "$RUNS/condition/policy" --steps 2000 --condition-frames 2400 --anchor-fraction 0.2 \
    --prior-fraction 0.5 --seed 1 "${CF[@]}"
MIRROR=(--counterfactual --prior-fraction 0.5 --mirror --skip-failed --quiet)
endolift-twin dagger --phantom colon --phantom-seeds 0,1,2 --rounds 2 --episodes-per-round 16 \
    --init "$RUNS/condition2/policy" --data "$DATA" --out "$RUNS/dagger-mirror" --finetune-steps 800 --lr 2e-4 \
    --beta0 0.25 --eval-trials 0 "${MIRROR[@]}" "${EARLIER[@]}"
endolift-twin train --data "$DATA" --data "$RUNS/dagger-mirror/round_01/sessions" \
    --data "$RUNS/dagger-mirror/round_02/sessions" --out "$RUNS/mirror" "${POLICY_ARGS[@]}" \
    --init "$RUNS/dagger-mirror/round_02/train/policy" --steps 2000 --lr 3e-4 --val-every 500 --ckpt-every 500 \
    "${MIRROR[@]}"
endolift-twin relabel --retraction "$DATA" "$RUNS"/dagger-mirror/round_0{1,2}/sessions --quiet
endolift-twin train --data "$DATA" --data "$RUNS/dagger-mirror/round_01/sessions" \
    --data "$RUNS/dagger-mirror/round_02/sessions" --out "$RUNS/retract" "${POLICY_ARGS[@]}" \
    --init "$RUNS/mirror/policy" --steps 1500 --lr 2e-4 --val-every 500 --ckpt-every 500 "${MIRROR[@]}"
mkdir -p endolift/checkpoints && rm -rf endolift/checkpoints/endolift-cpu-dagger
cp -r "$RUNS/retract/policy" endolift/checkpoints/endolift-cpu-dagger
python3 - "$DATA" "$(( $(date +%s) - t0 ))" <<'PY'      # the recipe joins the training commands in the metadata
import json, pathlib, sys
p = pathlib.Path("endolift/checkpoints/endolift-cpu-dagger/metadata.json")
meta = json.loads(p.read_text())
meta["data_command"] = f"endolift-twin record --phantom colon --phantom-seed K --seed K --episodes 12 --out {sys.argv[1]} (K = 0..3)"
meta["recipe"] = "scripts/train_dagger.sh"
meta["recipe_wall_s"] = int(sys.argv[2])
p.write_text(json.dumps(meta, indent=2, ensure_ascii=False))
PY
echo "DAgger policy written in $(( ($(date +%s) - t0) / 60 )) min"
