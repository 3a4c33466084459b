#!/usr/bin/env bash
# Aliasing-aware GRPO vs plain GRPO over the same first 100 steps (issue 25, item 3).
#
#   bash benchmarks/aliasing_grpo.sh
#
# Runs the shipped grounder's GRPO recipe (scripts/train_embedded_grounder.sh grpo: same
# seeds, same episodes, same schedule) once more with the aliasing candidate filter, to
# step 100: one MiniVLA forward per group on the first frame; a candidate aliased with an
# earlier one shares its rollouts. Then writes the side-by-side report (rollouts
# requested / shared / simulated, training curves, wall time per step) over steps 0-99
# under benchmarks/results/grpo_aliasing/. The plain run (runs/grpo_embedded) is trained
# first if it is not there. Evaluate the filtered run's adapter with grounder.evaluate
# --policy_adapter runs/grpo_aliasing/adapter, against the plain run's step-100 adapter
# (benchmarks/results/grounder_tower_140_more_data/grpo_ws15/eval_step100/).
# benchmarks/results/grpo_aliasing_v3/ is the same comparison on the earlier grounder
# (embedded-v2: the grpo_embedded_v2 stage of that script, outputs under
# runs/grpo_embedded_v2g).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -f runs/grpo_embedded/rollout_accounting.json ]; then
  bash scripts/train_embedded_grounder.sh grpo
fi
bash scripts/train_embedded_grounder.sh grpo --output_dir runs/grpo_aliasing \
  --candidate_filter aliasing.filter:AliasingCandidateFilter --stop_at_step 100
.venv/bin/python benchmarks/grpo_report.py --run plain=runs/grpo_embedded \
  --run aliasing=runs/grpo_aliasing --prefix grpo_aliasing --max-step 99 \
  --out benchmarks/results/grpo_aliasing
