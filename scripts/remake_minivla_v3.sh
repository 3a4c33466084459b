#!/usr/bin/env bash
# Remake the shipped MiniVLA v3 (grounder/vla/minivla/weights) from MiniVLA v2
# (grounder/vla/minivla/weights_v2). CPU, 2 cores, about 8 hours; every step is skipped when
# its output exists, so an interrupted run resumes when run again.
#
# v3 is v2 (which follows VL-Think's language from the gripper) taught to pick from the
# table with the robot state, on the pick and the VL-Think demonstrations together. Each
# training stage goes on from the one before; the stages that were stopped at a time budget
# when they were first run stop at the same step here (--stop-at). What each stage is for,
# and the stages that were tried and not kept: scripts/train_minivla_v3.sh and
# benchmarks/results/minivla_v3_from_v2/README.md.
#
#   1. the expert's demonstrations with the robot state of every frame (~55 min):
#      RL4VLA from the table, 2 x 600 train episodes per task (data/pp_demos, data/pp_demos2);
#      VL-Think from the gripper, 300 per task, and the counterfactual scenes, each recorded
#      once per board (data/vt_cf: 100 per task; data/vt_cf_shape: 300 Shape scenes); and
#      VL-Think episodes that go on for 10 steps after the expert is done, the hand
#      hovering over the placed carrot with the gripper open (data/vt_hover, 300 per task);
#   2. v3a: v2 with a state projector whose effect is zero at init, the pick episodes 3x
#      and their pre-grasp frames 3x, the board-slot grounding loss on the colour, shape
#      and multi_carrot reset frames; step 1925 of a 2600-step schedule (~80 min);
#   3. v3e: v3a with two more decoder layers, the identity at init (4 -> 6), on both pick
#      sets and the VL-Think sets 1x each, 2600 steps (~50 min);
#   4. v3g: v3e on the same data for a fresh schedule, step 2340 of 2800 (~45 min);
#   5. v3i: v3g again, lr 1.5e-4, step 3800 of 5000 (~80 min);
#   6. v3k: v3i with data/vt_hover in place of data/vt_demos, kept whole after the release
#      (--keep-after-release 0 for that folder), lr 1e-4, 1800 steps (~40 min); its final
#      checkpoint is v3.
#
#   bash scripts/remake_minivla_v3.sh           # everything into data/
#   bash scripts/remake_minivla_v3.sh --ship    # ... then copy the result into the package
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
source scripts/minivla_steps.sh

demos data/pp_demos --episodes 600 --workers 2
demos data/pp_demos2 --episodes 600 --first-seed 600 --workers 2
vl_think_demos data/vt_demos vl_think --episodes 300
vl_think_demos data/vt_cf vl_think --episodes 100 --first-seed 2000 --noise-seed 4 --all-targets
vl_think_demos data/vt_cf_shape shape --episodes 300 --first-seed 4000 --noise-seed 6 --all-targets
vl_think_demos data/vt_hover vl_think --episodes 300 --first-seed 6000 --noise-seed 8 \
  --hover-steps 10 --workers 2

S8="--proprio true --state-dropout 0.25 --pregrasp-repeat 3 --save-every 200
  --grounding-tasks color,shape,multi_carrot --grounding-batch 48"
PICK_AND_VL_THINK=data/pp_demos,data/pp_demos2,data/vt_demos,data/vt_cf,data/vt_cf_shape

bc data/v3a $S8 --steps 2600 --stop-at 1925 --lr 2e-4 --threads 1 \
  --init-from grounder/vla/minivla/weights_v2 \
  --demos data/pp_demos,data/vt_demos,data/vt_cf,data/vt_cf_shape --demo-repeat 3,1,1,1 --seed 90
bc data/v3e $S8 --lr 2e-4 --steps 2600 --threads 2 --grow-layers 2 --init-from data/v3a/final \
  --demos $PICK_AND_VL_THINK --seed 94
bc data/v3g $S8 --lr 1.5e-4 --steps 2800 --stop-at 2340 --threads 2 --init-from data/v3e/final \
  --demos $PICK_AND_VL_THINK --seed 97
bc data/v3i $S8 --lr 1.5e-4 --steps 5000 --stop-at 3800 --threads 2 --init-from data/v3g/final \
  --demos $PICK_AND_VL_THINK --seed 99
bc data/v3k $S8 --lr 1e-4 --steps 1800 --threads 2 --init-from data/v3i/final \
  --demos data/pp_demos,data/pp_demos2,data/vt_hover,data/vt_cf,data/vt_cf_shape \
  --keep-after-release 4,4,0,4,4 --seed 101

if [ "${1:-}" = "--ship" ]; then
  cp data/v3k/final/{config.json,model.safetensors,tokenizer.json,tokenizer_config.json,train_config.json} \
    grounder/vla/minivla/weights/
fi
