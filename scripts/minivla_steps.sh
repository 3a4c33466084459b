# Shared steps of the MiniVLA pick scripts (scripts/train_minivla_pick.sh,
# scripts/train_minivla_v3.sh): each step is skipped when its output exists, so an
# interrupted script resumes when run again; quick_eval runs the checks every stage is
# judged by. Source it after setting PY.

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
      --save-every 100 --early-steps 3 --early-repeat 10 --close-hold 1 "$@" > "$out.log" 2>&1
  fi
}
vl_think_demos() {  # vl_think_demos OUT_DIR TASKS ARGS...: the VL-Think shards from grasped not yet in OUT_DIR
  local out=$1 tasks=$2
  shift 2
  local missing
  missing=$($PY -c "import sys, pathlib; from grounder.envs.tasks import resolve_tasks
print(','.join(t for t in resolve_tasks(sys.argv[2]) if not pathlib.Path(sys.argv[1], t + '_grasped.npz').exists()))" "$out" "$tasks")
  if [ -n "$missing" ]; then
    $PY -m grounder.recipes.demos --out "$out" --start grasped --tasks "$missing" "$@"
  fi
}
dagger() {  # dagger OUT_DIR POLICY PROB EPISODES FIRST_SEED NOISE_SEED [ARGS...]: one DAgger round
  local out=$1 policy=$2 prob=$3 episodes=$4 first=$5 noise=$6
  shift 6
  demos "$out" --policy "$policy" --policy-prob "$prob" --episodes "$episodes" \
    --first-seed "$first" --noise-seed "$noise" --all-sources --workers 1 "$@"
}
quick_eval() {  # quick_eval CHECKPOINT NAME: the stage checks, side by side at one thread each
  # 30 held-out oracle episodes per RL4VLA task from pick (data/eval30_NAME) and 10 per
  # VL-Think task under truth:colour and oracle (data/evalvt10_NAME), seed 0, greedy;
  # ~5-8 min on 2 cores. Grasps: the grasped_any column of episodes.csv.
  # waits for its own two evaluations only, not for a training the caller runs beside them
  local ck=$1 name=$2 pick vl_think
  OMP_NUM_THREADS=1 $PY -m grounder.evaluate --tasks rl4vla --policies oracle --seeds 0 \
    --episodes 30 --workers inline --vla minivla --checkpoint "$ck" \
    --out "data/eval30_$name" > "data/eval30_$name.log" 2>&1 &
  pick=$!
  OMP_NUM_THREADS=1 $PY -m grounder.evaluate --tasks vl_think --policies truth:colour,oracle \
    --seeds 0 --episodes 10 --workers inline --vla minivla --checkpoint "$ck" \
    --out "data/evalvt10_$name" > "data/evalvt10_$name.log" 2>&1 &
  vl_think=$!
  wait "$pick" "$vl_think"
}
