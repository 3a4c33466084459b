"""Rewrite diagnostics: what the learned command policy writes, and what it fixes.

- :mod:`diagnostics.dimensions`: the grounding-dimension tagger (colour, shape, size,
  material, absolute / relative position, visual description; object / target name kept
  or replaced; length in words and VLA tokens), with lexicons from the suite's vocabulary.
- :mod:`diagnostics.logs`: the trainer's ``rollouts.jsonl`` (and the rollout engine's
  JSONL, the evaluator's ``episodes.csv``) as one DataFrame; malformed lines counted.
- :mod:`diagnostics.cluster`: :class:`~diagnostics.cluster.RewriteClusterer` (offline
  MiniLM sentence embeddings of delexicalised commands + dimension tags, TF-IDF fallback,
  seeded scikit-learn clustering) and per-cluster descriptions with success.
- :mod:`diagnostics.evolution`: :class:`~diagnostics.evolution.PromptEvolution`, length,
  dimension shares and success per task over optimizer steps, with trend tests.
- :mod:`diagnostics.taxonomy`: :class:`~diagnostics.taxonomy.FailureTaxonomy`, the
  paper's Table 3 (failure type -> raw instruction -> dimension that helped -> rewrite).
- :mod:`diagnostics.synthetic`: synthetic logs in the trainer's exact format.
- :mod:`diagnostics.report`: seaborn figures and markdown tables;
  ``python -m diagnostics.run`` is the CLI and ``notebooks/rewrites_report.ipynb`` the
  report.
"""
