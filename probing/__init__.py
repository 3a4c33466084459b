"""Linear probes on a frozen VLA's hidden states (``python -m probing.run --task public_info``).

- :mod:`probing.hooks`: forward hooks on the backends' stable layer names (``vision``,
  ``projector``, ``llm.layer.{i}``) that keep only the last prompt position, the
  instruction mean and the patch mean; one forward per batch; features streamed to disk.
- :mod:`probing.data`: episodes -> frames, default instruction vs rewritten command,
  ground-truth labels (target, position, colour), groups = episodes.
- :mod:`probing.probes`: cross-validated logistic probes with control tasks, selectivity,
  baselines, MDL online code length and bootstrap intervals.
- :mod:`probing.run`: the CLI and its tables and figures.
"""
