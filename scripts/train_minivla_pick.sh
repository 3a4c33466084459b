#!/usr/bin/env bash
# Picking from the table (RL4VLA `pick`) with proprioception: experimental stages as they
# ran in the nineteenth session (not shipped: they train on RL4VLA alone, so they do not
# keep VL-Think). CPU, 2 cores; every step is skipped when its output exists, so an
# interrupted run resumes when run again. Two variants train side by side, one thread each.
#
# Why: the pick policies close 2.5-10 cm above the object (median 4.2 cm; the expert
# within 6 mm), and a linear probe on their state tells the grasp height from a few cm
# above it in only ~92 % of frames. The robot state (hand position, finger opening;
# grounder.envs.proprio) says it exactly, and tells a shut hand from an open one.
#
#   1. the still-hold expert's pick demonstrations, now with the robot state of every
#      frame (data/pp_demos, 600 train episodes per task; the same episodes and labels as
#      v2's data/v2_demos, ~16 min);
#   2. q1a / q1b: from the seventeenth session's p4a (which grasps, then freezes:
#      data/p4a, made by `git show 5a82772:scripts/train_minivla_pick.sh`), a state
#      projector added (--proprio), 600 steps, the hold cut to its first frame;
#      q1a also on that session's DAgger rounds (recorded without states: they train the
#      missing-state token), q1b on the new demonstrations only (~20 min). These ran with
#      the state projector of commit cd0f60d (transformers' N(0, 0.02) init), whose token
#      the policies learned to ignore; they are kept for the record and skipped when done;
#   3. q2a / q2b: the same from p4a on the new demonstrations, with a projector of
#      Fourier features at N(0, 1/fan_in) but no text shift (never committed alone); q2b draws the
#      pre-grasp frames 3x. Stopped at step ~500: a sensitivity test at step 200 (and a
#      focused fine-tune) showed the state still unread;
#   4. q3a / q3b: the same with today's projector, whose state also shifts every text
#      token's embedding (zero at init) (~20 min);
#   5. DAgger round 1 with states (qd1a / qd1b): q3a / q3b acting in 60 % of steps, 80
#      seeds per task, multi_carrot once per object (~10 min);
#   6. q4a / q4b: from q3b on the demonstrations + round 1 (3x), 600 steps; q4b draws the
#      pre-grasp frames 3x (~20 min).
#
# The twentieth session's stages (the expert labelling the policy's detours, --recover):
#
#   7. DAgger round 2 (qd2b): q3b acting in 80 % of steps, 80 seeds per task, the expert
#      with --recover (a dropped object is grasped again; the approach, descent, transport
#      and lowering end at their goals, where the step limits of rounds before made it
#      close, lower and let go wherever the policy had left the hand) (~18 min);
#   8. q5a / q5b: from q3b; q5a on the demonstrations alone, 1200 steps (does more of
#      the same help?), q5b on the demonstrations + round 2 (2x), 1000 steps (~35 min);
#   9. q6a: from q5a, 1200 more steps on the demonstrations; DAgger round 3 (qd3a): q5a
#      acting in 80 % of steps, the expert with --recover, which now also approaches a
#      hand that came down early at its own height instead of sending it up (~35 min);
#  10. q7a / q7b: from q6a, 600 steps; q7a on the demonstrations + round 3 (2x), q7b on
#      the demonstrations alone (~22 min);
#  11. q8a: from q6a, 600 steps at lr 1e-4 on the demonstrations, the board-slot grounding
#      loss also on multi_plate's reset frames (~20 min).
#
# The twenty-first session's stages (more demonstrations; multi_plate's transport):
#
#  12. 600 more pick demonstrations per task on new seeds (data/pp_demos2, seeds 600-1199,
#      ~9 min);
#  13. q9a / q9b: from q6a, 1500 steps on both sets; q9b draws multi_plate's frames 3x
#      (offline, q6a's sideways move while carrying heads to the plate the command names
#      in 52 % of multi_plate frames, and to the other one's in 47 %) (~50 min);
#  14. VL-Think demonstrations with the robot state, for a stage that mixes them with the
#      pick demonstrations (v2's stage-1 VL-Think episodes and seeds, recorded again at
#      128 px with states; ~30 min);
#  15. m1a: from q9a, the pick and the VL-Think demonstrations together, the grounding loss
#      on the colour, shape and multi_carrot reset frames, 1600 steps: does VL-Think's
#      language following come back beside the pick (~55 min)?
#
# The eighteenth session's stages (an expert that rises while it grips) are
# `git show 3db6308:scripts/train_minivla_pick.sh`.
#
#   bash scripts/train_minivla_pick.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python

source scripts/minivla_steps.sh

demos data/pp_demos --episodes 600 --workers 2

PROPRIO="--proprio true --state-dropout 0.25 --steps 600 --lr 2e-4"
P4A="--init-from data/p4a/final"
bc data/q1a $PROPRIO $P4A --demos data/pp_demos,data/dg1a,data/dg1b,data/dg2a,data/dg2b,data/dg3a \
  --demo-repeat 2,1,1,1,1,2 --seed 71 &
bc data/q1b $PROPRIO $P4A --demos data/pp_demos --seed 72 &
wait

# (q2a / q2b: bc data/q2{a,b} $PROPRIO $P4A --demos data/pp_demos --seed 73 / 74, q2b with
#  --pregrasp-repeat 3, on that projector; stopped.)

bc data/q3a $PROPRIO $P4A --demos data/pp_demos --seed 75 &
bc data/q3b $PROPRIO $P4A --demos data/pp_demos --pregrasp-repeat 3 --seed 76 &
wait

dagger data/qd1a data/q3a/final 0.6 80 10000 21 &
dagger data/qd1b data/q3b/final 0.6 80 11000 22 &
wait

ROUND1="--demos data/pp_demos,data/qd1a,data/qd1b --demo-repeat 1,3,3"
bc data/q4a $PROPRIO $ROUND1 --init-from data/q3b/final --seed 77 &
bc data/q4b $PROPRIO $ROUND1 --init-from data/q3b/final --pregrasp-repeat 3 --seed 78 &
wait

dagger data/qd2b data/q3b/final 0.8 80 13000 24 --recover true

bc data/q5a --proprio true --state-dropout 0.25 --steps 1200 --lr 2e-4 --init-from data/q3b/final \
  --demos data/pp_demos --pregrasp-repeat 3 --seed 79 &
bc data/q5b --proprio true --state-dropout 0.25 --steps 1000 --lr 2e-4 --init-from data/q3b/final \
  --demos data/pp_demos,data/qd2b --demo-repeat 1,2 --pregrasp-repeat 3 --seed 80 &
wait

bc data/q6a --proprio true --state-dropout 0.25 --steps 1200 --lr 2e-4 --init-from data/q5a/final \
  --demos data/pp_demos --pregrasp-repeat 3 --seed 81 &
dagger data/qd3a data/q5a/final 0.8 80 14000 25 --recover true &
wait

bc data/q7a --proprio true --state-dropout 0.25 --steps 600 --lr 2e-4 --init-from data/q6a/final \
  --demos data/pp_demos,data/qd3a --demo-repeat 1,2 --pregrasp-repeat 3 --seed 83 &
bc data/q7b --proprio true --state-dropout 0.25 --steps 600 --lr 2e-4 --init-from data/q6a/final \
  --demos data/pp_demos --pregrasp-repeat 3 --seed 84 &
wait

bc data/q8a --proprio true --state-dropout 0.25 --steps 600 --lr 1e-4 --init-from data/q6a/final \
  --demos data/pp_demos --pregrasp-repeat 3 --grounding-tasks multi_carrot,multi_plate --seed 85 &
wait

demos data/pp_demos2 --episodes 600 --first-seed 600 --workers 2

BOTH="--demos data/pp_demos,data/pp_demos2 --init-from data/q6a/final"
bc data/q9a --proprio true --state-dropout 0.25 --steps 1500 --lr 2e-4 $BOTH --pregrasp-repeat 3 \
  --seed 86 &
bc data/q9b --proprio true --state-dropout 0.25 --steps 1500 --lr 2e-4 $BOTH --pregrasp-repeat 3 \
  --task-repeat multi_plate=3 --seed 87 &
wait

vl_think_demos data/vt_demos vl_think --episodes 300
vl_think_demos data/vt_demos_b vl_think --episodes 300 --first-seed 300 --noise-seed 1
vl_think_demos data/vt_cf vl_think --episodes 100 --first-seed 2000 --noise-seed 4 --all-targets
vl_think_demos data/vt_cf_shape shape --episodes 300 --first-seed 4000 --noise-seed 6 --all-targets

bc data/m1a --proprio true --state-dropout 0.25 --steps 1600 --lr 2e-4 --init-from data/q9a/final \
  --demos data/pp_demos,data/pp_demos2,data/vt_demos,data/vt_demos_b,data/vt_cf,data/vt_cf_shape \
  --pregrasp-repeat 3 --grounding-tasks color,shape,multi_carrot --grounding-batch 48 --seed 88
