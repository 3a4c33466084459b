#!/usr/bin/env bash
# Picking from the table (RL4VLA `pick`) with an expert that rises while its fingers close
# and open (grounder.recipes.demos --grip-rise; the default holds still): experimental
# stages on top of the shipped MiniVLA v2, as they ran in the eighteenth session (not
# shipped: they train on RL4VLA alone, so they do not keep VL-Think). CPU, 2 cores; every
# step is skipped when its output exists, so an interrupted run resumes when run again.
# Two lineages (a, b: the same recipe, different seeds) train side by side, one thread
# each; both feed the DAgger rounds.
#
#   1. the expert's RL4VLA pick demonstrations, rising 2 cm a step while it grips
#      (data/pick_demos, 600 train episodes per task, --grip-rise 0.2; ~16 min);
#   2. r1a / r1b: from v2 on them, 700 steps, the first three steps of an episode 10x
#      (~20 min);
#   3. DAgger round 1 (rd1a / rd1b): each r1 acting in 60 % of steps, 80 seeds per task,
#      multi_carrot once per object, every visited state labelled by the expert (~10 min);
#   4. r2a / r2b: each lineage continued on the demonstrations + round 1 (3x), 600 steps;
#   5. DAgger round 2 (rd2a / rd2b), each r2 acting in 70 % of steps;
#   6. r3a / r3b: continued on everything (stopped, below);
#   7. the seventeenth session's lineage on demonstrations with a slower rise (below).
#
# The seventeenth session's stages (the still-hold expert, today's default) are
# `git show 5a82772:scripts/train_minivla_pick.sh`.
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
      --save-every 100 --early-steps 3 --early-repeat 10 "$@" > "$out.log" 2>&1
  fi
}
dagger() {  # dagger OUT_DIR POLICY PROB EPISODES FIRST_SEED NOISE_SEED: one DAgger shard set
  demos "$1" --policy "$2" --policy-prob "$3" --episodes "$4" --first-seed "$5" \
    --noise-seed "$6" --all-sources --workers 1 --grip-rise 0.2
}

demos data/pick_demos --episodes 600 --workers 2 --grip-rise 0.2

bc data/r1a --demos data/pick_demos --init-from grounder/vla/minivla/weights --steps 700 \
  --lr 3e-4 --seed 51 &
bc data/r1b --demos data/pick_demos --init-from grounder/vla/minivla/weights --steps 700 \
  --lr 3e-4 --seed 52 &
wait

dagger data/rd1a data/r1a/final 0.6 80 6000 9 &
dagger data/rd1b data/r1b/final 0.6 80 7000 10 &
wait

ROUND1="--demos data/pick_demos,data/rd1a,data/rd1b --demo-repeat 1,3,3 --steps 600 --lr 2e-4"
bc data/r2a $ROUND1 --init-from data/r1a/final --seed 53 &
bc data/r2b $ROUND1 --init-from data/r1b/final --seed 54 &
wait

dagger data/rd2a data/r2a/final 0.7 80 8000 11 &
dagger data/rd2b data/r2b/final 0.7 80 9000 12 &
wait

# (r3a / r3b, on everything from r2, were stopped: round 2 had succeeded in 1 of 640
# mixed-control episodes, and r2a grasped in 3 of 24 closed-loop episodes against the
# seventeenth session's p3a's 12.)

# 7. A slower rise, 1 cm a step (--grip-rise 0.1), on the seventeenth session's lineage,
#    which grasps: its pick demonstrations regenerated with it (~16 min), then s1a / s1b
#    from that session's p3a / p4a (data/p3a, data/p4a: the script at 5a82772) on them
#    plus its DAgger rounds (the still hold cut to its first frame, --close-hold 1).
demos data/pick_demos_r10 --episodes 600 --workers 2 --grip-rise 0.1
OLD_DAGGER="--demos data/pick_demos_r10,data/dg1a,data/dg1b,data/dg2a,data/dg2b,data/dg3a \
  --demo-repeat 1,2,2,2,2,4 --steps 600 --lr 2e-4 --close-hold 1"
bc data/s1a $OLD_DAGGER --init-from data/p3a/final --seed 61 &
bc data/s1b $OLD_DAGGER --init-from data/p4a/final --seed 62 &
wait
