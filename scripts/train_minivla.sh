#!/usr/bin/env bash
# The MiniVLA v2 recipe (grounder/vla/minivla/weights_v2; v3, the default, goes on from it:
# scripts/remake_minivla_v3.sh). CPU only, 2 cores; every stage is skipped when its output
# exists, so an interrupted run is resumed by running the script again.
#
#   1. the scripted expert's demonstrations (~40 min): RL4VLA from the table (pick), 600
#      train episodes per task; VL-Think from the gripper (grasped), 2 x 300 per task; and
#      counterfactual VL-Think demonstrations (--all-targets: each of 100 scenes per task
#      recorded once per board, that board the target), where only the words tell apart
#      episodes that start from the same frame; 300 more counterfactual Shape scenes (~7 min);
#   2. a DAgger policy: behaviour cloning from MiniVLA v1 (grounder/vla/minivla/weights_v1)
#      at 128 px on the v2 training language, stopped at step 1500 of 2800 (~25 min); it
#      only serves to visit states for
#   3. one DAgger round (~35 min): stage 2's policy acts (60 % of steps), the expert labels
#      every visited state: the wrong boards and the hover above the object the policy
#      itself reaches, with the way back;
#   4. from scratch (fan-in init of every linear) at 128 px: behaviour cloning on stage 1's
#      plain demonstrations plus the counterfactual grounding loss (train_minivla
#      --grounding-weight: the state that predicts the first action token must also say
#      which board an instruction names, asked about every board of a scene) on the
#      colour task, 2011 steps of a 6000-step schedule (~75 min);
#   5. from stage 4 on all demonstrations (the counterfactual ones and the DAgger frames
#      3x), the grounding loss on the colour and shape tasks, 2254 steps of 2400 (~80 min);
#   6. from stage 5, the grounding loss on every VL-Think task, 1042 steps of 1200 (~38 min);
#   7. a second DAgger round (~20 min) on RL4VLA from the table, stage 6 acting;
#   8. from stage 6 with it and the Shape scenes, the grounding loss on the colour and shape tasks (48 reset
#      frames a step), 1486 steps of 1600 (~58 min). Its result is the shipped v2.
#
#   bash scripts/train_minivla.sh           # everything into data/ and runs/
#   bash scripts/train_minivla.sh --ship    # ... then copy the result into the package
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
COPY=false
if [ "${1:-}" = "--ship" ]; then COPY=true; fi
STOP=${STOP:-1486}  # stage 8 stopped there (its 58-minute budget); 0: the whole schedule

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
demos data/cf_demos "*_grasped.npz" --tasks vl_think --start grasped --episodes 100 \
  --first-seed 2000 --noise-seed 4 --all-targets --camera-size 128
demos data/cf_shape "*_grasped.npz" --tasks shape --start grasped --episodes 300 \
  --first-seed 4000 --noise-seed 6 --all-targets --camera-size 128

bc runs/minivla_v2_stage1 --demos data/v2_demos,data/v2_demos_b \
  --init-from grounder/vla/minivla/weights_v1 --steps 2800 --stop-at 1500 --warmup 100 \
  --lr 2e-4 --save-every 500 --seed 10

POLICY=runs/minivla_v2_stage1/final
demos data/dagger1 "*_pick.npz" --tasks rl4vla --start pick --episodes 200 \
  --first-seed 1000 --noise-seed 2 --policy "$POLICY" --policy-prob 0.6
demos data/dagger1 "*_grasped.npz" --tasks vl_think --start grasped --episodes 100 \
  --first-seed 1000 --noise-seed 3 --policy "$POLICY" --policy-prob 0.6

bc runs/minivla_v2_pilot --demos data/v2_demos,data/v2_demos_b --init-scale fan_in_all \
  --grounding-weight 1 --grounding-tasks color --steps 6000 --stop-at 2011 --warmup 200 \
  --lr 3e-4 --save-every 250 --seed 20 --threads 1
bc runs/minivla_v2_stage5 --demos data/v2_demos,data/v2_demos_b,data/cf_demos,data/dagger1 \
  --demo-repeat 1,1,3,3 --init-from runs/minivla_v2_pilot/final --init-scale fan_in_all \
  --grounding-weight 1 --grounding-tasks color,shape --steps 2400 --stop-at 2254 \
  --warmup 100 --lr 2.5e-4 --save-every 250 --seed 22 --threads 1
bc runs/minivla_v2_stage6 --demos data/v2_demos,data/v2_demos_b,data/cf_demos,data/dagger1 \
  --demo-repeat 1,1,3,3 --init-from runs/minivla_v2_stage5/final --grounding-weight 1 \
  --steps 1200 --stop-at 1042 --warmup 50 --lr 1.5e-4 --save-every 200 --seed 23 --threads 1

demos data/dagger_v2c "*_pick.npz" --tasks rl4vla --start pick --episodes 200 \
  --first-seed 3000 --noise-seed 5 --policy runs/minivla_v2_stage6/final --policy-prob 0.6
bc runs/minivla_v2 \
  --demos data/v2_demos,data/v2_demos_b,data/cf_demos,data/dagger1,data/cf_shape,data/dagger_v2c \
  --demo-repeat 1,1,3,3,3,3 --init-from runs/minivla_v2_stage6/final --grounding-weight 1 \
  --grounding-tasks color,shape --grounding-batch 48 --steps 1600 --stop-at "$STOP" \
  --warmup 50 --lr 1.5e-4 --save-every 200 --seed 25 --threads 1

if [ "$COPY" = true ]; then
  cp runs/minivla_v2/final/{config.json,model.safetensors,tokenizer.json,tokenizer_config.json,train_config.json} \
     grounder/vla/minivla/weights_v2/
fi
