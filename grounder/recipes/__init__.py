"""Recipes: the scripts that remade what this package ships, kept apart from what a user runs.

- :mod:`.demos` and :mod:`.train_minivla` — the scripted expert's demonstrations and the
  behaviour cloning that made the shipped MiniVLA weights (``scripts/train_minivla.sh``);
- :mod:`.warm_start` — the warm start of the embedded tiny grounder
  (``scripts/train_embedded_grounder.sh``);
- :mod:`.derive_prior` — the prior rules derived from the frozen VLA's own failures.

Each runs as ``python -m grounder.recipes.<name>``; the recorded commands are in the
``DATA.md`` beside each shipped artefact. A user evaluates, trains and analyses with
``grounder.evaluate``, ``grounder.train``, ``probing``, ``aliasing`` and ``diagnostics``
instead; nothing outside this package imports it.
"""
