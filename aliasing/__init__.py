"""Language aliasing: when distinct commands make a frozen VLA act the same.

- :mod:`aliasing.divergence`: exact token divergences (KL both ways, JS, TV, ordinal W1,
  chain-rule joint KL) with the N-sample self-divergence floor and a parametric permutation
  p-value; sample-based MMD² / energy distance / sliced W2 with permutation tests.
- :mod:`aliasing.commands`: command families (oracle, shallow paraphrases, one-attribute
  grounding rewrites, the grounder's samples).
- :mod:`aliasing.measure`: reference observations, pairwise tables, aliasing classes and
  rates, the divergence-vs-outcome relation (DataFrames).
- :mod:`aliasing.filter`: :class:`~aliasing.filter.AliasingCandidateFilter`, the GRPO
  candidate filter.
- :mod:`aliasing.report`: seaborn figures; ``python -m aliasing.run`` is the CLI and
  ``notebooks/aliasing_report.ipynb`` the report.
"""
