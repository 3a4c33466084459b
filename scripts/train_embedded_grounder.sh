#!/usr/bin/env bash
# Retrain the shipped embedded grounders: the warm start (supervised, on the command-space
# prior) and then GRPO on each family, as the files in grounder/policy/embedded
# (and embedded_v2, embedded_v1) and grounder/policy/adapters/embedded_vl_think,
# embedded_rl4vla (and embedded_v2_vl_think, embedded_vl_think_v2) were made. CPU only,
# on a 2-core machine: about 135 minutes of warm start to embedded_v2, 20 of vision towers and 150 of warm
# start to embedded, 90 of GRPO on VL-Think (300 steps, with other jobs beside it) and 56
# on RL4VLA (100 steps).
#
#   bash scripts/train_embedded_grounder.sh            # warm starts and GRPO against v3
#   bash scripts/train_embedded_grounder.sh grpo       # GRPO only (the warm start exists)
#   bash scripts/train_embedded_grounder.sh grpo --output_dir runs/x --candidate_filter M:F
#                                                      # the same GRPO run, changed flags
#   bash scripts/train_embedded_grounder.sh grpo_rl4vla        # embedded_rl4vla
#   bash scripts/train_embedded_grounder.sh grpo_embedded_v2   # embedded_v2_vl_think
#   bash scripts/train_embedded_grounder.sh grpo_v2    # embedded_vl_think_v2: embedded-v1
#                                                      # against MiniVLA v2
#
# Every stage checkpoints and resumes: rerunning the script after an interruption goes on
# from the last checkpoint. Only the default GRPO runs (runs/grpo_embedded,
# runs/grpo_rl4vla, runs/grpo_embedded_v2g, runs/grpo_embedded_v2) are copied into the
# package.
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
    --swapped-layout-fraction 0.5 --seed 1 --save-every 500 --export grounder/policy/embedded_v1
  # 8. The layout's entries put the word that singles the target out (its colour, else
  # its shape) right before each place, so that copying the target's place from the
  # listing is a one-word match; the prompt carries the prior re-derived from MiniVLA v3.
  # 9. Half the command rows read the instruction in the train phrasing split. Both: see
  # grounder/policy/embedded/DATA.md (they ran at 1 thread, --init grounder/policy/embedded_v1).
  KEY=(--scenes 400 --think-fraction 1.0 --describe-fraction 0.2 --swapped-layout-fraction 0.5
       --layout-order key_last --prior-rules derived_v3 --save-every 500)
  "${WS[@]}" --out runs/grounder_ws8_keylast --init runs/grounder_ws7_copy/final "${KEY[@]}" \
    --steps 3000 --lr 1e-3 --seed 2
  "${WS[@]}" --out runs/grounder_ws9_keylast --init runs/grounder_ws8_keylast/final "${KEY[@]}" \
    --steps 2000 --lr 5e-4 --phrasing-fraction 0.5 --seed 3 --export grounder/policy/embedded_v2
fi

if [ "$STAGE" = "all" ] || [ "$STAGE" = "warm_start_v3" ]; then
  # 10-15 (grounder/policy/embedded/DATA.md): embedded_v2's language model moved onto 140 px
  # towers pretrained alone on more and more scenes (400, 800, 1600 per VL-Think task); the
  # 84 px tower told the shape task's geometric shapes apart in 31 % of held-out boards,
  # the 1600-scene one in 70 %.
  VF=($PY benchmarks/grounder_vision_features.py --image-sides 140)
  "${VF[@]}" --steps 4000 --train-scenes 400 --save runs/vision_140 --out runs/vision_140
  "${VF[@]}" --steps 4000 --train-first-seed 400 --train-scenes 800 \
    --train-frames data/warm_start/first_frames_train_vision.npz \
    --save runs/vision_140_s800 --out runs/vision_140_s800
  "${VF[@]}" --steps 6000 --train-first-seed 400 --train-scenes 1600 \
    --train-frames data/warm_start/first_frames_train_vision_s1600.npz \
    --save runs/vision_140_s1600 --out runs/vision_140_s1600
  # The language model re-learns to read each new tower: describe rows first (image in,
  # layout out), then the stage-9 mix.
  W=($PY -m grounder.recipes.warm_start --vision-lr-ratio 0 --threads 1 --log-every 50
     --think-fraction 1.0 --swapped-layout-fraction 0.5 --layout-order key_last
     --prior-rules derived_v3 --phrasing-fraction 0.5 --lr 1e-3 --save-every 500
     --image-side 140 --describe-fraction 0.3)
  "${W[@]}" --scenes 400 --steps 2500 --seed 5 --init grounder/policy/embedded_v2 \
    --vision-init runs/vision_140 --out runs/grounder_ws10_v140
  "${W[@]}" --scenes 400 --steps 3000 --seed 6 --describe-fraction 0.4 \
    --init runs/grounder_ws10_v140/final --out runs/grounder_ws11_v140
  "${W[@]}" --scenes 400 --describe-steps 2000 --steps 4000 --seed 7 \
    --init runs/grounder_ws11_v140/final --out runs/grounder_ws12_v140
  "${W[@]}" --scenes 400 --describe-steps 1500 --steps 3000 --seed 7 \
    --init runs/grounder_ws12_v140/final --vision-init runs/vision_140_s800 \
    --out runs/grounder_ws13_s800
  "${W[@]}" --scenes 400 --describe-steps 1500 --steps 3000 --seed 8 \
    --init runs/grounder_ws13_s800/final --vision-init runs/vision_140_s1600 \
    --out runs/grounder_ws14_s1600
  # The language model on the tower's own 1600 scenes per task (VL-Think and RL4VLA; the
  # warm start adds the RL4VLA frames to a copy of the tower's cache).
  cp -n data/warm_start/first_frames_train_vision_s1600.npz \
    data/warm_start/first_frames_train_ws15.npz
  "${W[@]}" --scenes 1600 --first-seed 400 --frames data/warm_start/first_frames_train_ws15.npz \
    --describe-steps 1000 --steps 3000 --seed 9 --init runs/grounder_ws14_s1600/final \
    --out runs/grounder_ws15_s1600 --export grounder/policy/embedded
fi

last_checkpoint() {
  # (none yet: an empty answer, not an error under pipefail)
  { ls -d "$1"/checkpoint-* 2>/dev/null || true; } | sed 's/.*checkpoint-//' | sort -n | tail -1
}
output_dir() {  # the --output_dir among the extra flags, else $1
  local out="$1"
  shift
  local args=("$@")
  for ((i = 0; i < ${#args[@]}; i++)); do
    if [ "${args[$i]}" = "--output_dir" ]; then out="${args[$((i + 1))]}"; fi
  done
  echo "$out"
}
# LoRA on a 1 M-parameter model takes a far higher rate than the paper's 5e-6 on 9 B
# parameters: at 2e-4 the policy hardly moved in 150 steps (per-token KL 0.002), at 1e-3
# its think block's place got worse. One group of 8 per optimizer step (no accumulation).
GRPO_COMMON=(--tasks vl_think --num_generations 8 --per_device_train_batch_size 8
  --gradient_accumulation_steps 1 --learning_rate 5e-4 --save_steps 25 --logging_steps 1
  --reward relative --rollout_value success --baseline_rollouts 1
  --thinking true --max_completion_length 64 --vla minivla --workers 2 --seed 0)
ship_adapter() {  # ship_adapter RUN_DIR ADAPTER_NAME
  mkdir -p "grounder/policy/adapters/$2"
  cp "$1"/adapter/{adapter_config.json,adapter_model.safetensors,grounder_policy.json} \
     "grounder/policy/adapters/$2/"
}

if [ "$STAGE" = "all" ] || [ "$STAGE" = "grpo" ]; then
  # The shipped adapter: the grounder above against MiniVLA v3, with half the training
  # episodes in the train phrasing split, 300 steps on one cosine schedule (it ran as 100
  # steps with --stop_at_step 100, then twice resumed with --resume true on the same
  # schedule, which goes on exactly). Log, timings, evaluation and diagnostics:
  # benchmarks/results/grounder_tower_140_more_data/grpo_ws15/.
  OUT=$(output_dir runs/grpo_embedded "$@")
  LAST=$(last_checkpoint "$OUT")
  RESUME=false
  if [ -n "$LAST" ]; then RESUME=true; fi
  $PY -m grounder.train "${GRPO_COMMON[@]}" --policy_model embedded --checkpoint minivla-v3 \
    --phrasing_fraction 0.5 --max_steps 300 --output_dir runs/grpo_embedded \
    --resume "$RESUME" "$@"
  if [ "$OUT" = runs/grpo_embedded ]; then ship_adapter runs/grpo_embedded embedded_vl_think; fi
fi

if [ "$STAGE" = "all" ] || [ "$STAGE" = "grpo_rl4vla" ]; then
  # embedded_rl4vla: the same grounder and recipe on the RL4VLA family from `pick` (train
  # objects; a later --tasks overrides GRPO_COMMON's), 100 steps on one cosine schedule,
  # checkpoints every 10. 33 s a step here, 56 min. Log, timings, evaluation and
  # diagnostics: benchmarks/results/grpo_rl4vla/.
  OUT=$(output_dir runs/grpo_rl4vla "$@")
  LAST=$(last_checkpoint "$OUT")
  RESUME=false
  if [ -n "$LAST" ]; then RESUME=true; fi
  $PY -m grounder.train "${GRPO_COMMON[@]}" --tasks rl4vla --save_steps 10 \
    --policy_model embedded --checkpoint minivla-v3 --phrasing_fraction 0.5 --max_steps 100 \
    --output_dir runs/grpo_rl4vla --resume "$RESUME" "$@"
  if [ "$OUT" = runs/grpo_rl4vla ]; then ship_adapter runs/grpo_rl4vla embedded_rl4vla; fi
fi

if [ "$STAGE" = "grpo_embedded_v2" ]; then
  # embedded_v2_vl_think: embedded-v2 (the 84 px grounder) against MiniVLA v3, with half the
  # training episodes in the train phrasing split, 800 steps. It ran on a 300-step schedule
  # (as 100 steps, then resumed to 300; --stop_at_step N ends a run early on the same
  # schedule), then was resumed with --max_steps 500 and from step 500 with --max_steps
  # 800; each resume stretches the cosine schedule from where it stood (the rate rises
  # again). The three calls below repeat that. Log, timings, evaluation and diagnostics:
  # benchmarks/results/grpo_v3/.
  OUT=$(output_dir runs/grpo_embedded_v2g "$@")
  GRPO=($PY -m grounder.train "${GRPO_COMMON[@]}" --policy_model embedded-v2
        --checkpoint minivla-v3 --phrasing_fraction 0.5 --output_dir runs/grpo_embedded_v2g)
  LAST=$(last_checkpoint "$OUT")
  if [ -z "$LAST" ] || [ "$LAST" -lt 300 ]; then
    RESUME=false
    if [ -n "$LAST" ]; then RESUME=true; fi
    "${GRPO[@]}" --max_steps 300 --resume "$RESUME" "$@"
  fi
  # (a run stopped early with --stop_at_step ends with the first call)
  if [ "$(last_checkpoint "$OUT")" -ge 300 ] && [ "$(last_checkpoint "$OUT")" -lt 500 ]; then
    "${GRPO[@]}" --max_steps 500 --resume true "$@"
  fi
  if [ "$(last_checkpoint "$OUT")" -ge 500 ]; then
    "${GRPO[@]}" --max_steps 800 --resume true "$@"
  fi
  if [ "$OUT" = runs/grpo_embedded_v2g ]; then
    ship_adapter runs/grpo_embedded_v2g embedded_v2_vl_think
  fi
fi

if [ "$STAGE" = "grpo_v2" ]; then
  # embedded_vl_think_v2: embedded-v1 against MiniVLA v2 (a later --checkpoint overrides
  # it). It ran 150 steps with --workers inline, then was resumed to 300 with --workers 2
  # (its cosine schedule stretched from step 150 on); the two calls below repeat that
  # schedule with --workers 2 throughout (rollouts are seeded per episode; the VLA's batch
  # composition differs, which the batch-invariance check bounds but does not make
  # bit-identical). Log, timings and diagnostics: benchmarks/results/grpo_v2/. The adapter
  # trained against v1 is grounder/policy/adapters/embedded_vl_think_v1
  # (benchmarks/results/grpo_embedded/).
  OUT=$(output_dir runs/grpo_embedded_v2 "$@")
  GRPO=($PY -m grounder.train "${GRPO_COMMON[@]}" --policy_model embedded-v1
        --checkpoint minivla-v2 --output_dir runs/grpo_embedded_v2)
  LAST=$(last_checkpoint "$OUT")
  if [ -z "$LAST" ] || [ "$LAST" -lt 150 ]; then
    RESUME=false
    if [ -n "$LAST" ]; then RESUME=true; fi
    "${GRPO[@]}" --max_steps 150 --resume "$RESUME" "$@"
  fi
  "${GRPO[@]}" --max_steps 300 --resume true "$@"
  if [ "$OUT" = runs/grpo_embedded_v2 ]; then
    ship_adapter runs/grpo_embedded_v2 embedded_vl_think_v2
  fi
fi
