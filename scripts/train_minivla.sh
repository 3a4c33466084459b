#!/usr/bin/env bash
# The MiniVLA v2 recipe. CPU only, 2 cores; every stage is skipped when its output exists,
# so an interrupted run is resumed by running the script again.
#
#   1. the scripted expert's demonstrations (~25 min): RL4VLA from the table (pick), 600
#      train episodes per task; VL-Think from the gripper (grasped), 2 x 300 per task;
#   2. behaviour cloning from MiniVLA v1 (grounder/vla/minivla/weights_v1) at 128 px on
#      the v2 training language (grounder.envs.language.training_instruction: colour,
#      shape, description, name and, in a minority of instructions, place), stopped at
#      step 1500 of a 2800-step schedule (~25 min);
#   3. one DAgger round (~35 min): stage 2's policy acts (60 % of steps), the expert
#      labels every visited state: the wrong boards and the hover above the object the
#      policy itself reaches, with the way back;
#   4. behaviour cloning from stage 2 on all of it, the DAgger frames 3x, stopped at step
#      1500 of a 3000-step schedule (~30 min);
#   5. the same data from stage 4 with an auxiliary grounding loss (train_minivla
#      --aux-weight: the state that predicts the first action token must also say where
#      the named target is on the table) for 2000 steps (~45 min).
#
#   bash scripts/train_minivla.sh           # everything into data/ and runs/
#   bash scripts/train_minivla.sh --ship    # ... then copy the result into the package
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
COPY=false
if [ "${1:-}" = "--ship" ]; then COPY=true; fi
STEPS=${STEPS:-2000}

demos() {  # demos OUT_DIR SHARD_GLOB ARGS...: collect unless the shards exist
  local out=$1 glob=$2
  shift 2
  if ! compgen -G "$out/$glob" >/dev/null; then
    $PY -m grounder.recipes.demos --out "$out" "$@"
  fi
}
bc() {  # bc OUT_DIR ARGS...: train unless OUT_DIR/final exists
  local out=$1
  shift
  if [ ! -f "$out/final/config.json" ]; then
    $PY -m grounder.recipes.train_minivla --out "$out" --image-size 128 --threads 2 \
      --bf16 false --keep-after-release 4 --early-steps 2 --early-repeat 4 "$@"
  fi
}

demos data/v2_demos "*_pick.npz" --tasks rl4vla --start pick --episodes 600
demos data/v2_demos "*_grasped.npz" --tasks vl_think --start grasped --episodes 300
demos data/v2_demos_b "*_grasped.npz" --tasks vl_think --start grasped --episodes 300 \
  --first-seed 300 --noise-seed 1

bc runs/minivla_v2_stage1 --demos data/v2_demos,data/v2_demos_b \
  --init-from grounder/vla/minivla/weights_v1 --steps 2800 --stop-at 1500 --warmup 100 \
  --lr 2e-4 --save-every 500 --seed 10

POLICY=runs/minivla_v2_stage1/final
demos data/dagger1 "*_pick.npz" --tasks rl4vla --start pick --episodes 200 \
  --first-seed 1000 --noise-seed 2 --policy "$POLICY" --policy-prob 0.6
demos data/dagger1 "*_grasped.npz" --tasks vl_think --start grasped --episodes 100 \
  --first-seed 1000 --noise-seed 3 --policy "$POLICY" --policy-prob 0.6

bc runs/minivla_v2_dagger --demos data/v2_demos,data/v2_demos_b,data/dagger1 \
  --demo-repeat 1,1,3 --init-from "$POLICY" --steps 3000 --stop-at 1500 --warmup 100 \
  --lr 2e-4 --save-every 500 --seed 11
bc runs/minivla_v2 --demos data/v2_demos,data/v2_demos_b,data/dagger1 --demo-repeat 1,1,3 \
  --init-from runs/minivla_v2_dagger/final --steps "$STEPS" --warmup 50 --lr 2e-4 \
  --save-every 500 --seed 12 --aux-weight 1.0

if [ "$COPY" = true ]; then
  cp runs/minivla_v2/final/{config.json,model.safetensors,tokenizer.json,tokenizer_config.json,train_config.json} \
     grounder/vla/minivla/weights/
fi
