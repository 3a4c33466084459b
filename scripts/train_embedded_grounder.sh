#!/usr/bin/env bash
# Retrain the shipped embedded grounder: the warm start (supervised, on the command-space
# prior) and then GRPO against the shipped MiniVLA on the VL-Think family, exactly as the
# files in grounder/policy/embedded and grounder/policy/adapters/embedded_vl_think were
# made. CPU only; about 35 + 35 minutes on a 2-core machine.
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
  $PY -m grounder.policy.warm_start --scenes 400 --steps 6000 --threads 2 \
    --out runs/warm_start --export grounder/policy/embedded
fi

if [ "$STAGE" = "all" ] || [ "$STAGE" = "grpo" ]; then
  OUT=runs/grpo_embedded
  args=("$@")
  for ((i = 0; i < ${#args[@]}; i++)); do
    if [ "${args[$i]}" = "--output_dir" ]; then OUT="${args[$((i + 1))]}"; fi
  done
  RESUME=false
  if compgen -G "$OUT/checkpoint-*" >/dev/null; then RESUME=true; fi
  # LoRA on a 1 M-parameter model learns at a far higher rate than the paper's 5e-6 on
  # 9 B parameters; one group of 8 per optimizer step (no accumulation) gives 150 steps
  # in about half an hour of rollouts.
  $PY -m grounder.train --tasks vl_think --policy_model embedded \
    --num_generations 8 --per_device_train_batch_size 8 --gradient_accumulation_steps 1 \
    --learning_rate 2e-4 --max_steps 150 --save_steps 25 --logging_steps 1 \
    --reward relative --rollout_value success --baseline_rollouts 1 \
    --workers 2 --seed 0 --output_dir runs/grpo_embedded --resume "$RESUME" "$@"
  if [ "$OUT" = runs/grpo_embedded ]; then
    mkdir -p grounder/policy/adapters/embedded_vl_think
    cp runs/grpo_embedded/adapter/{adapter_config.json,adapter_model.safetensors,grounder_policy.json} \
       grounder/policy/adapters/embedded_vl_think/
  fi
fi
