#!/usr/bin/env bash
# Retrain the shipped embedded grounder: the warm start (supervised, on the command-space
# prior) and then GRPO against MiniVLA v2 (--checkpoint minivla-v2; the default VLA is now
# v3) on the VL-Think family, as the files in grounder/policy/embedded and
# grounder/policy/adapters/embedded_vl_think were made. CPU only; about 95 + 90 minutes on
# a 2-core machine.
#
#   bash scripts/train_embedded_grounder.sh            # both stages
#   bash scripts/train_embedded_grounder.sh grpo       # GRPO only (the warm start exists)
#   bash scripts/train_embedded_grounder.sh grpo --output_dir runs/x --candidate_filter M:F
#                                                      # the same GRPO run, changed flags
#
# Both stages checkpoint and resume: rerunning the script after an interruption goes on
# from the last checkpoint. Only the default GRPO run (runs/grpo_embedded) is copied into
# the package.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
STAGE="${1:-all}"
shift || true
export OMP_NUM_THREADS=1

if [ "$STAGE" = "all" ] || [ "$STAGE" = "warm_start" ]; then
  # 0. Pretrain the vision tower to name each board's colour and shape at each place; it
  # stays frozen afterwards (--vision-lr-ratio 0): trained with the language model on this
  # little data it collapses to near-constant features.
  $PY benchmarks/grounder_vision_features.py --save runs/grounder_ws0_vision \
    --out runs/grounder_ws0_vision
  WS=($PY -m grounder.recipes.warm_start --image-side 84 --vision-lr-ratio 0 --threads 2
      --log-every 50)
  # 1. Alignment: image + "describe the scene" in, the scene's layout out (VL-Think only).
  "${WS[@]}" --out runs/grounder_ws1_align --init runs/grounder_ws0_vision --tasks vl_think \
    --scenes 300 --describe-steps 6000 --steps 6000 --lr 1e-3 --save-every 1000
  # 2. The command-space prior, thinking (layout first) on 70 % of rows, alignment rows kept.
  "${WS[@]}" --out runs/grounder_ws2_prior --init runs/grounder_ws1_align/final \
    --scenes 400 --steps 4000 --lr 5e-4 --think-fraction 0.7 --describe-fraction 0.3 \
    --save-every 500
  # 3-4. Thinking on every row.
  "${WS[@]}" --out runs/grounder_ws3_think --init runs/grounder_ws2_prior/final \
    --scenes 400 --steps 3000 --lr 1e-3 --think-fraction 1.0 --describe-fraction 0.2 \
    --save-every 500
  "${WS[@]}" --out runs/grounder_ws4_think --init runs/grounder_ws3_think/final \
    --scenes 400 --steps 2000 --lr 1e-3 --think-fraction 1.0 --describe-fraction 0.2 \
    --save-every 500
  # 6. Half the thinking rows list the boards at other places than the image shows (no loss
  # on the listing): the target's place must be copied from the listing, the step that
  # stages 3-4 leave near chance. (Stage 5 of DATA.md only moved the shipped model from
  # three-word to one-word places; this code writes one-word places from stage 1.)
  "${WS[@]}" --out runs/grounder_ws6_copy --init runs/grounder_ws4_think/final \
    --scenes 400 --steps 2000 --lr 1e-3 --think-fraction 1.0 --describe-fraction 0.2 \
    --swapped-layout-fraction 0.5 --save-every 500
  # 7. More swapped-layout rows at a lower rate, another seed: the copy from the listing
  # goes from 0.63 to 0.71 of the 20-scene check (benchmarks/results/grounder_recipe/
  # grounder_prior_stage7_summary.csv); a further round (7c) did not help.
  "${WS[@]}" --out runs/grounder_ws7_copy --init runs/grounder_ws6_copy/final \
    --scenes 400 --steps 2000 --lr 3e-4 --think-fraction 1.0 --describe-fraction 0.2 \
    --swapped-layout-fraction 0.5 --seed 1 --save-every 500 --export grounder/policy/embedded
fi

if [ "$STAGE" = "all" ] || [ "$STAGE" = "grpo" ]; then
  OUT=runs/grpo_embedded
  args=("$@")
  for ((i = 0; i < ${#args[@]}; i++)); do
    if [ "${args[$i]}" = "--output_dir" ]; then OUT="${args[$((i + 1))]}"; fi
  done
  # LoRA on a 1 M-parameter model takes a far higher rate than the paper's 5e-6 on 9 B
  # parameters: at 2e-4 the policy hardly moved in 150 steps (per-token KL 0.002), at 1e-3
  # its think block's place got worse. One group of 8 per optimizer step (no accumulation).
  # The shipped adapter (against MiniVLA v2, pinned below; a later --checkpoint overrides
  # it) ran 150 steps with --workers inline, then was resumed to 300 with --workers 2 (its
  # cosine schedule stretched from step 150 on); the two calls below repeat that schedule
  # with --workers 2 throughout (rollouts are seeded per episode; the VLA's batch composition differs, which
  # the batch-invariance check bounds but does not make bit-identical), and an interrupted
  # run goes on from its last checkpoint. Log, timings and diagnostics: benchmarks/results/grpo_v2/. The adapter
  # trained against v1 is grounder/policy/adapters/embedded_vl_think_v1
  # (benchmarks/results/grpo_embedded/).
  GRPO=($PY -m grounder.train --tasks vl_think --policy_model embedded
    --num_generations 8 --per_device_train_batch_size 8 --gradient_accumulation_steps 1
    --learning_rate 5e-4 --save_steps 25 --logging_steps 1
    --reward relative --rollout_value success --baseline_rollouts 1
    --thinking true --max_completion_length 64
    --vla minivla --checkpoint minivla-v2 --workers 2 --seed 0 --output_dir runs/grpo_embedded)
  last_checkpoint() {
    # (none yet: an empty answer, not an error under pipefail)
    { ls -d "$OUT"/checkpoint-* 2>/dev/null || true; } | sed 's/.*checkpoint-//' | sort -n | tail -1
  }
  LAST=$(last_checkpoint)
  if [ -z "$LAST" ] || [ "$LAST" -lt 150 ]; then
    RESUME=false
    if [ -n "$LAST" ]; then RESUME=true; fi
    "${GRPO[@]}" --max_steps 150 --resume "$RESUME" "$@"
  fi
  "${GRPO[@]}" --max_steps 300 --resume true "$@"
  if [ "$OUT" = runs/grpo_embedded ]; then
    mkdir -p grounder/policy/adapters/embedded_vl_think
    cp runs/grpo_embedded/adapter/{adapter_config.json,adapter_model.safetensors,grounder_policy.json} \
       grounder/policy/adapters/embedded_vl_think/
  fi
fi
