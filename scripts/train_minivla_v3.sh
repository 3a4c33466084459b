#!/usr/bin/env bash
# MiniVLA v3 candidate: v2 (which follows VL-Think's language from the gripper) taught to
# pick from the table with the robot state, on the pick and the VL-Think demonstrations
# together from the start. CPU, 2 cores; every step is skipped when its output exists, so
# an interrupted run resumes when run again.
#
# Why from v2: the pick stages of scripts/train_minivla_pick.sh reach the RL4VLA bar
# (53.3 % from the table) on RL4VLA alone and lose v2's VL-Think control (oracle 37 %);
# mixing VL-Think back in afterwards (its stage 15) brought VL-Think back only as the pick
# fell. Here VL-Think is never left: v2 gets a state projector whose effect is zero at
# init (--proprio), so it starts as v2.
#
#   1. the still-hold expert's pick demonstrations with the robot state of every frame
#      (data/pp_demos, 600 train episodes per task, seeds 0-599; ~16 min);
#   2. VL-Think demonstrations from the gripper with the robot state: v2's stage-1 episodes
#      and seeds (data/vt_demos, 300 per task) and its counterfactual scenes, each recorded
#      once per board (data/vt_cf, 100 per task; data/vt_cf_shape, 300 Shape scenes)
#      (~20 min);
#   3. v3a / v3b, side by side at one thread each: from v2 with a state projector, 2600
#      steps on all of them, the pre-grasp frames of the pick episodes drawn 3x, the
#      board-slot grounding loss on the colour, shape and multi_carrot reset frames (48 a
#      step). v3a draws the pick episodes 3x, v3b 2x: how much pick can VL-Think take?
#      (~85 min). As run in the twenty-second session, v3a stopped at its 85-minute budget
#      at step 1925; v3b was stopped by hand at step 1060 (at step 1000 it picked no better
#      than v3a) to free a core for the checks.
#   4. for the next stage (started at the end of the twenty-second session): 600 more pick
#      demonstrations per task (data/pp_demos2, seeds 600-1199, ~16 min) and a DAgger round
#      with v3a acting in 80 % of steps, the expert with --recover labelling the drift
#      away from the object that v3a's trace shows (data/qdv3a, 80 seeds per task, ~12 min).
#
#   bash scripts/train_minivla_v3.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python

source scripts/minivla_steps.sh

demos data/pp_demos --episodes 600 --workers 2

vl_think_demos data/vt_demos vl_think --episodes 300
vl_think_demos data/vt_cf vl_think --episodes 100 --first-seed 2000 --noise-seed 4 --all-targets
vl_think_demos data/vt_cf_shape shape --episodes 300 --first-seed 4000 --noise-seed 6 --all-targets

V3="--proprio true --state-dropout 0.25 --steps 2600 --lr 2e-4 --init-from grounder/vla/minivla/weights_v2
  --demos data/pp_demos,data/vt_demos,data/vt_cf,data/vt_cf_shape --pregrasp-repeat 3
  --grounding-tasks color,shape,multi_carrot --grounding-batch 48 --save-every 200 --max-minutes 85"
bc data/v3a $V3 --demo-repeat 3,1,1,1 --seed 90 &
bc data/v3b $V3 --demo-repeat 2,1,1,1 --seed 91 &
wait

demos data/pp_demos2 --episodes 600 --first-seed 600 --workers 2
dagger data/qdv3a benchmarks/results/minivla_v3_from_v2/v3a_final 0.8 80 15000 26 --recover true

# 5. (twenty-third session) DAgger from v3a_final: go on from the kept checkpoint on both
#    pick sets, the DAgger round and the VL-Think sets drawn 2x (about half the pool, up
#    from 30 %, so VL-Think keeps its place while the pick is learned), at a lower lr.
#    As run in the twenty-third session: VL-Think oracle 88.6 %, the pick 2.2 % (v3a: 5.6).
S5="--proprio true --state-dropout 0.25 --lr 1e-4 --pregrasp-repeat 3 --save-every 200
  --grounding-tasks color,shape,multi_carrot --grounding-batch 48"
bc data/v3c $S5 --steps 1400 --max-minutes 62 --init-from benchmarks/results/minivla_v3_from_v2/v3a_final \
  --demos data/pp_demos,data/pp_demos2,data/qdv3a,data/vt_demos,data/vt_cf,data/vt_cf_shape \
  --demo-repeat 1,1,3,2,2,2 --seed 92
# a second round with v3a acting, on new seeds (run on the other core beside v3c), for
# the stage after v3c
dagger data/qdv3a2 benchmarks/results/minivla_v3_from_v2/v3a_final 0.8 80 16000 27 --recover true

# 6. a DAgger round with v3c's step 600 acting (on the other core while v3c trained), then
#    v3d: from v3c, pick-heavy again (v3c's half-VL-Think pool kept VL-Think but stalled
#    the pick): the three DAgger rounds 3x, the VL-Think sets 1x (about 30 % of the pool).
#    As run in the twenty-third session: the pick 0 % (grasps 5 of 90), VL-Think 82.9 %.
dagger data/qdv3c data/v3c/step_600 0.8 80 17000 28 --recover true
bc data/v3d $S5 --steps 1000 --max-minutes 50 --init-from data/v3c/final \
  --demos data/pp_demos,data/pp_demos2,data/qdv3a,data/qdv3a2,data/qdv3c,data/vt_demos,data/vt_cf,data/vt_cf_shape \
  --demo-repeat 1,1,3,3,3,1,1,1 --seed 93

# 7. for the next stage (collected at the end of the twenty-third session, not yet trained
#    on): a DAgger round with v3c acting, which labels the hand running off once it misses
dagger data/qdv3c2 data/v3c/final 0.8 80 18000 29 --recover true --workers 2

# 8. v3e: more capacity instead of another mix. From v3a final with two decoder layers
#    added that are the identity at init (--grow-layers 2: 4 -> 6, it starts as v3a
#    final), on the demonstrations alone (DAgger rounds hurt the pick chain, and v3c/v3d
#    did not pick better for them): both pick sets and the VL-Think sets 1x each, at
#    lr 2e-4 (VL-Think 41 % of the frames; v3a: 32 %), two threads (~2 s a step; one
#    thread ran 3.7 s with six layers). In the twenty-fourth session it was stopped by
#    hand at step 1060 (step 800 picked 8.9 %, grasps 31 of 90, VL-Think oracle 62.9;
#    step 1000 15.6 %, grasps 45, VL-Think 71.4), and a continuation from step 1000 was
#    lost with the machine before it was measured; the twenty-fifth session regenerated
#    the demonstrations and ran the whole schedule as one run (the VL-Think shards hash
#    as before; the pick shards do not: shards_sha256_v3e.txt). As run then: step 1000
#    picks 14.4 % (grasps 37), step 1800 27.8 % (44), final 21.1 % (51) with VL-Think
#    oracle 75.7; the final checkpoint is kept as minivla_v3_from_v2/v3e_final.
S8="--proprio true --state-dropout 0.25 --pregrasp-repeat 3 --save-every 200
  --grounding-tasks color,shape,multi_carrot --grounding-batch 48"
V3E_DEMOS=data/pp_demos,data/pp_demos2,data/vt_demos,data/vt_cf,data/vt_cf_shape
bc data/v3e $S8 --lr 2e-4 --steps 2600 --max-minutes 82 --threads 2 --grow-layers 2 \
  --init-from benchmarks/results/minivla_v3_from_v2/v3a_final --demos $V3E_DEMOS --seed 94

# 9. (not yet run past step 180) the block-expansion test: v2 frozen, only the two grown
#    layers and the new state projector trained (--freeze-init), so VL-Think can only be
#    added to, at lr 3e-4 (~1.7 s a step alone). Independent of stages 10-11.
bc data/v3f $S8 --lr 3e-4 --steps 3000 --max-minutes 75 --threads 2 --grow-layers 2 \
  --freeze-init true --init-from grounder/vla/minivla/weights_v2 --demos $V3E_DEMOS --seed 95

# 10. v3g: v3e final on the same demonstrations for a fresh schedule (lr 1.5e-4), the
#     pick having risen from 14 to 21-28 % over v3e's last 1600 steps. As run in the
#     twenty-fifth session (stopped at its budget at step 2340): from pick 34.4 % (grasps
#     54 of 90), VL-Think oracle 72.9, truth:colour 50.9; kept as v3g_final, the head.
bc data/v3g $S8 --lr 1.5e-4 --steps 2800 --max-minutes 45 --threads 2 \
  --init-from benchmarks/results/minivla_v3_from_v2/v3e_final --demos $V3E_DEMOS --seed 97

# 11. v3h: does VL-Think come back in the 6-layer model while the pick holds? From v3g
#     final with the VL-Think sets 2x (as v3c did from v3a, which brought VL-Think back in
#     400 steps and lost the pick), lr 1e-4 over 1100 steps. As run in the twenty-fifth
#     session: from pick 37.8 %, VL-Think oracle 61.4 (v3g final: 72.9), truth:colour
#     60.2; not kept.
bc data/v3h $S8 --lr 1e-4 --steps 1100 --max-minutes 19 --threads 2 \
  --init-from benchmarks/results/minivla_v3_from_v2/v3g_final --demos $V3E_DEMOS \
  --demo-repeat 1,1,2,2,2 --seed 98

# 12. v3i: v3g final (the head) on the same demonstrations, 1x each, for a longer fresh
#     schedule (lr 1.5e-4 over 5000 steps, planned at ~90 min on 2 threads) to end inside
#     the budget: the pick rose 5-7 points per ~1400 steps through v3e and v3g while
#     VL-Think held at 73-87. As run in the twenty-sixth session (stopped at its budget
#     at step 4815, ~1.25 s a step): step 3800 picks 52.2 % from pick at seed 0 with
#     VL-Think oracle 74.3, kept as v3i_step3800, the head; the final checkpoint picks
#     44.4 % with VL-Think oracle 58.6, not kept.
bc data/v3i $S8 --lr 1.5e-4 --steps 5000 --max-minutes 100 --threads 2 \
  --init-from benchmarks/results/minivla_v3_from_v2/v3g_final --demos $V3E_DEMOS --seed 99

# 13. v3j: VL-Think back while the pick holds? v3i step 3800 with the VL-Think sets 2x at
#     a lower lr than v3h's (5e-5 over 900 steps, ~19 min). As run at the end of the
#     twenty-sixth session (stopped at its budget at step 705, ~1.6 s a step): from pick
#     48.9 %, VL-Think oracle 72.9, truth:colour 59.2, all within noise of v3i step 3800
#     (seed 0); not kept.
bc data/v3j $S8 --lr 5e-5 --steps 900 --max-minutes 19 --threads 2 \
  --init-from benchmarks/results/minivla_v3_from_v2/v3i_step3800 --demos $V3E_DEMOS \
  --demo-repeat 1,1,2,2,2 --seed 100

# 14. v3k: after it places, v3i step 3800 goes back for the object (it rises, comes down,
#     closes on nothing and opens again until the episode ends) and often pushes it off
#     the board: in VL-Think it was on the target at some step in 100 % of oracle episodes
#     and at the end in 74 %. The demonstrations stop 3 steps after the release, so the
#     rest of an episode was never shown. New VL-Think demonstrations that go on for 10
#     steps after the expert is done (it rises and hovers, gripper open), kept whole
#     (--keep-after-release 0 for that folder), in place of data/vt_demos (the same
#     scenes' distribution on new seeds), from v3i step 3800 at lr 1e-4.
vl_think_demos data/vt_hover vl_think --episodes 300 --first-seed 6000 --noise-seed 8 \
  --hover-steps 10 --workers 2
bc data/v3k $S8 --lr 1e-4 --steps 1800 --max-minutes 45 --threads 2 \
  --init-from benchmarks/results/minivla_v3_from_v2/v3i_step3800 \
  --demos data/pp_demos,data/pp_demos2,data/vt_hover,data/vt_cf,data/vt_cf_shape \
  --keep-after-release 4,4,0,4,4 --seed 101
