"""Language-space baselines: TextGrad and GEPA optimise the command under the same rollout
harness and episode budget as GRPO.

- :mod:`.common` — keys (granularity), the episode budget, the rollout metric and its
  feedback text, proposal checks, per-key results;
- :mod:`.lm` — reflection LMs (the grounder used text-only, a local causal LM, an
  OpenAI-compatible endpoint) as ``str -> str`` callables;
- :mod:`.textgrad_adapter` — ``textgrad`` with an ``EngineLM`` over that callable
  (:mod:`.textgrad_engine`);
- :mod:`.gepa_adapter` — ``gepa.optimize`` with a rollout ``GEPAAdapter``;
- :mod:`.optimize` — the CLI (``python -m grounder.baselines.optimize``);
- :mod:`.policy` — the commands file and the evaluator's ``textgrad`` / ``gepa`` policies.

Importing this package is cheap: ``textgrad`` / ``gepa`` load when a method runs.
"""
