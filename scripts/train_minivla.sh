#!/usr/bin/env bash
# Retrain the shipped MiniVLA exactly as grounder/vla/minivla/weights was made: the
# demonstrations, then five behaviour-cloning phases, each continuing from the last.
# CPU only; about 35 min of demonstrations and 2 h of training on a 2-core machine.
# A phase whose final/ exists is skipped, so rerunning after an interruption goes on
# with the next unfinished phase.
#
#   bash scripts/train_minivla.sh            # everything, then copy into the package
#   bash scripts/train_minivla.sh --no-copy  # leave the shipped weights alone
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
COPY=true
if [ "${1:-}" = "--no-copy" ]; then COPY=false; fi

if ! compgen -G "data/demos/*_grasped.npz" >/dev/null; then
  $PY -m grounder.vla.demos --tasks vl_think --start grasped --episodes 300 --out data/demos
fi
if ! compgen -G "data/demos/*_pick.npz" >/dev/null; then
  $PY -m grounder.vla.demos --tasks rl4vla --start pick --episodes 300 --out data/demos
fi
# 300 more VL-Think episodes per task (train seeds 300-599, other DART noise) for phase 5.
if ! compgen -G "data/demos_b/*_grasped.npz" >/dev/null; then
  $PY -m grounder.vla.demos --tasks vl_think --start grasped --episodes 300 --first-seed 300 \
    --noise-seed 1 --out data/demos_b
fi

TRAIN=($PY -m grounder.vla.train_minivla --demos data/demos --bf16 false)
phase() {  # phase OUT ARGS...: train into runs/OUT unless runs/OUT/final exists
  local out=$1
  shift
  if [ ! -f "runs/$out/final/config.json" ]; then
    rm -rf "runs/$out"
    "${TRAIN[@]}" --out "runs/$out" "$@"
  fi
}
# 1-2. From scratch at 96 px on every frame, then annealed (the first shipped weights;
# phase 1 was stopped by hand at step 2000 of its 3500-step schedule).
phase minivla --steps 3500 --stop-at 2000 --warmup 150 --save-every 500 --threads 1
phase minivla_anneal --init-from runs/minivla/final --steps 900 --warmup 20 --lr 1e-4 \
  --save-every 300 --threads 1 --seed 1
# 3-4. Without the hover frames after the release (--keep-after-release 4): they look like
# the hover before it and taught the policy to let go a few steps in.
phase minivla_kar4 --init-from runs/minivla_anneal/final --steps 900 --warmup 20 --lr 1e-4 \
  --save-every 300 --threads 2 --seed 2 --keep-after-release 4
phase minivla_kar4b --init-from runs/minivla_kar4/final --steps 1200 --warmup 20 --lr 1e-4 \
  --save-every 400 --threads 2 --seed 3 --keep-after-release 4
# 5. Twice the VL-Think demonstrations, and the first two frames of every episode (where
# the expert's sideways move, set by where the carrot is, happens) drawn 4x as often.
phase minivla_early4 --init-from runs/minivla_kar4b/final --demos data/demos,data/demos_b \
  --steps 1500 --warmup 20 --lr 1e-4 --save-every 500 --threads 2 --seed 6 \
  --keep-after-release 4 --early-steps 2 --early-repeat 4
if [ "$COPY" = true ]; then
  cp runs/minivla_early4/final/{config.json,model.safetensors,tokenizer.json,tokenizer_config.json,train_config.json} \
     grounder/vla/minivla/weights/
fi
