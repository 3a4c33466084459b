"""Linear probes, activation patching and concept erasure on a frozen VLA's hidden states.

- :mod:`probing.hooks`: forward hooks on the backends' stable layer names (``vision``,
  ``projector``, ``llm.layer.{i}``) or any ``named_modules()`` path, reduced to the last
  prompt position, the instruction mean and the patch mean; one forward per batch;
  features streamed to disk; removable edit hooks (:class:`probing.hooks.EditedVLA` keeps
  one active on every call of a VLA, for closed-loop rollouts).
- :mod:`probing.data`: episodes -> frames, default instruction vs rewritten command
  (``truth:<dims>`` sources drop the episodes they cannot name), labels (the target's
  ground truth, or the VLA's own upcoming action), groups = episodes.
- :mod:`probing.probes`: cross-validated logistic probes with control tasks, selectivity,
  baselines, MDL online code length, bootstrap intervals, and the controls that tell the
  scene from the words (prompt-swap, permutation null).
- :mod:`probing.run`: ``python -m probing.run``, the probing table with its controls.
- :mod:`probing.patch`: ``python -m probing.patch``, activation patching (heat-map of
  recovered KL, closed loop with the best patch).
- :mod:`probing.erase`: ``python -m probing.erase``, concept erasure (LEACE or
  mean-projection) with its held-out, action and closed-loop effects.
"""
