#!/usr/bin/env bash
# Aliasing-aware GRPO vs plain GRPO at the same number of steps (issue 7, part 5).
#
#   bash benchmarks/aliasing_grpo.sh
#
# Runs the shipped grounder's GRPO recipe (scripts/train_embedded_grounder.sh, same seeds,
# same episodes, same steps) once more with the aliasing candidate filter: one MiniVLA
# forward per sampled command on the first frame; a candidate aliased with an earlier one
# shares its rollouts. Then writes the side-by-side report (rollouts requested / shared /
# simulated, training curves, wall time per step) under benchmarks/results/grpo_aliasing_*.
# The plain run (runs/grpo_embedded) is trained first if it is not there.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -f runs/grpo_embedded/rollout_accounting.json ]; then
  bash scripts/train_embedded_grounder.sh grpo
fi
bash scripts/train_embedded_grounder.sh grpo --output_dir runs/grpo_aliasing \
  --candidate_filter aliasing.filter:AliasingCandidateFilter
.venv/bin/python benchmarks/grpo_report.py --run plain=runs/grpo_embedded \
  --run aliasing=runs/grpo_aliasing --prefix grpo_aliasing
