#!/usr/bin/env bash
# Picking from the table (RL4VLA `pick`): the experimental stages on top of the shipped
# MiniVLA v2, exactly as they ran in the seventeenth session (not shipped: they train on
# RL4VLA alone, so they do not keep VL-Think). CPU, 2 cores, about 125 minutes; every step
# is skipped when its output exists, so an interrupted run resumes when run again. Two
# lineages (a, b) train side by side, one thread each; both feed the DAgger rounds.
#
#   1. the expert's RL4VLA pick demonstrations (data/v2_demos, as stage 1 of
#      train_minivla.sh; ~16 min);
#   2. p1a / p1b: from v2 on them, 700 steps; a: the first three steps 10x, b: the first
#      two 6x and every pre-grasp frame 3x (--pregrasp-repeat) (~20 min);
#   3. DAgger round 1 (dg1a / dg1b): each p1 acting in 60 % of steps, 80 seeds per task,
#      multi_carrot once per object (~10 min);
#   4. p2a / p2b: each lineage continued on v2_demos + round 1 (3x), 600 steps (~17 min);
#   5. DAgger round 2 (dg2a / dg2b): each p2 acting in 70 % of steps (~12 min);
#   6. p3a / p3b: both from p2a on everything, the expert's still hold after its close
#      command cut to its first frame (--close-hold 1), 600 steps (~20 min).
#   7. DAgger round 3 (dg3a, p3a acting, the expert now lifting an object the policy
#      already holds) and p4a from p3a on everything (~30 min).
#
#   bash scripts/train_minivla_pick.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python

demos() {  # demos OUT_DIR ARGS...: collect the RL4VLA pick shards unless they exist
  local out=$1
  shift
  if ! compgen -G "$out/pepper_pick.npz" >/dev/null; then
    $PY -m grounder.recipes.demos --out "$out" --tasks rl4vla --start pick "$@"
  fi
}
bc() {  # bc OUT_DIR ARGS...: train unless OUT_DIR/final exists
  local out=$1
  shift
  if [ ! -f "$out/final/config.json" ]; then
    $PY -m grounder.recipes.train_minivla --out "$out" --image-size 128 --threads 1 \
      --bf16 false --keep-after-release 4 --grounding-weight 1 --grounding-sources true \
      --grounding-tasks multi_carrot --grounding-batch 32 --batch-size 32 --warmup 30 \
      --save-every 100 "$@" > "$out.log" 2>&1
  fi
}
dagger() {  # dagger OUT_DIR POLICY PROB EPISODES FIRST_SEED NOISE_SEED: one DAgger shard set
  demos "$1" --policy "$2" --policy-prob "$3" --episodes "$4" --first-seed "$5" \
    --noise-seed "$6" --all-sources --workers 1
}
FIRST_A="--early-steps 3 --early-repeat 10 --pregrasp-repeat 1"
FIRST_B="--early-steps 2 --early-repeat 6 --pregrasp-repeat 3"

demos data/v2_demos --episodes 600 --workers 2

bc data/p1a --demos data/v2_demos --init-from grounder/vla/minivla/weights --steps 700 \
  --lr 3e-4 $FIRST_A --seed 41 &
bc data/p1b --demos data/v2_demos --init-from grounder/vla/minivla/weights --steps 700 \
  --lr 3e-4 $FIRST_B --seed 42 &
wait

dagger data/dg1a data/p1a/final 0.6 80 6000 9 &
dagger data/dg1b data/p1b/final 0.6 80 7000 10 &
wait

ROUND1="--demos data/v2_demos,data/dg1a,data/dg1b --demo-repeat 1,3,3 --steps 600 --lr 2e-4"
bc data/p2a $ROUND1 --init-from data/p1a/final $FIRST_A --seed 43 &
bc data/p2b $ROUND1 --init-from data/p1b/final $FIRST_B --seed 44 &
wait

dagger data/dg2a data/p2a/final 0.7 80 8000 11 &
dagger data/dg2b data/p2b/final 0.7 80 9000 12 &
wait

ROUND2="--demos data/v2_demos,data/dg1a,data/dg1b,data/dg2a,data/dg2b --demo-repeat 1,2,2,3,3 \
  --steps 600 --lr 2e-4 --close-hold 1 --init-from data/p2a/final --early-steps 3 --early-repeat 10"
bc data/p3a $ROUND2 --pregrasp-repeat 1 --seed 45 &
bc data/p3b $ROUND2 --pregrasp-repeat 2 --seed 46 &
wait

# 7. DAgger round 3 with the expert that lifts an object the policy already holds
#    (dg3a: p3a acting 70 %, 60 seeds per task; ~10 min on one worker), then p4a.
dagger data/dg3a data/p3a/final 0.7 60 10000 13
bc data/p4a --demos data/v2_demos,data/dg1a,data/dg1b,data/dg2a,data/dg2b,data/dg3a \
  --demo-repeat 1,2,2,2,2,4 --steps 600 --lr 2e-4 --close-hold 1 --init-from data/p3a/final \
  --early-steps 3 --early-repeat 10 --seed 47
