#!/usr/bin/env bash
# The MiniVLA v2 recipe: the scripted expert's demonstrations, then behaviour cloning from
# MiniVLA v1 (grounder/vla/minivla/weights_v1) at 128 px on the v2 training language
# (grounder.envs.language.training_instruction: colour, shape, description, name and, in a
# minority of instructions, place). CPU only, 2 cores: ~25 min of demonstrations and
# ~45 min of training when nothing else runs. Interrupted? Rerun: finished shards are
# kept; training goes on from a checkpoint with INIT=runs/minivla_v2/step_N (a fresh
# schedule). v2 does not yet ground colour and shape (benchmarks/results/README.md), so the
# shipped default stays v1 unless asked:
#
#   bash scripts/train_minivla.sh           # data + training into runs/minivla_v2
#   bash scripts/train_minivla.sh --ship    # ... then copy final/ into the package
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
COPY=false
if [ "${1:-}" = "--ship" ]; then COPY=true; fi
STEPS=${STEPS:-2800}
INIT=${INIT:-grounder/vla/minivla/weights_v1}

demos() {  # demos OUT_DIR SHARD_GLOB ARGS...: collect unless the shards exist
  local out=$1 glob=$2
  shift 2
  if ! compgen -G "$out/$glob" >/dev/null; then
    $PY -m grounder.vla.demos --out "$out" "$@"
  fi
}
# RL4VLA from the table (pick): 600 train episodes per task; VL-Think from the gripper
# (grasped): 2 x 300 train episodes per task with independent DART noise.
demos data/v2_demos "*_pick.npz" --tasks rl4vla --start pick --episodes 600
demos data/v2_demos "*_grasped.npz" --tasks vl_think --start grasped --episodes 300
demos data/v2_demos_b "*_grasped.npz" --tasks vl_think --start grasped --episodes 300 \
  --first-seed 300 --noise-seed 1

if [ ! -f runs/minivla_v2/final/config.json ]; then
  $PY -m grounder.vla.train_minivla --demos data/v2_demos,data/v2_demos_b \
    --out runs/minivla_v2 --init-from "$INIT" --image-size 128 --steps "$STEPS" \
    --warmup 100 --lr 2e-4 --save-every 500 --threads 2 --bf16 false --seed 10 \
    --keep-after-release 4 --early-steps 2 --early-repeat 4
fi
if [ "$COPY" = true ]; then
  cp runs/minivla_v2/final/{config.json,model.safetensors,tokenizer.json,tokenizer_config.json,train_config.json} \
     grounder/vla/minivla/weights/
fi
