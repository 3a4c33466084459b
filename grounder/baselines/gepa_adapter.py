"""GEPA baseline: ``gepa.optimize`` over the command, with rollouts as the metric.

One :func:`optimize_key` call runs ``gepa.optimize`` on one key (see :mod:`.common`):

- the candidate is ``{"command": text}``; the train set (reflection minibatches) and the
  validation set (GEPA's Pareto set) are the key's episodes;
- :class:`RolloutAdapter` is the ``GEPAAdapter``: ``evaluate`` rolls the command out
  (score = success per episode), ``make_reflective_dataset`` gives the reflection LM one
  record per episode — instruction, the command the robot received, feedback text from the
  rollout flags and the ground truth;
- the reflection LM is the local callable; GEPA's stateless reflector runs it with a
  command-specific prompt (:data:`REFLECTION_TEMPLATE`, same placeholders as GEPA's
  default), wrapped by :class:`CheckedReflection`, which drops unusable proposals (no
  ``` block and no ``<answer>``, or not a short clean command) — GEPA then skips the
  proposal and keeps its candidates, so garbage costs no rollouts beyond the parent's
  minibatch — and counts them;
- the budget: every ``evaluate`` books its rollouts first and refuses (raising
  :class:`.common.BudgetExhausted`) when they do not fit; GEPA runs with
  ``raise_on_exception=False`` so the refused iteration ends cleanly, and
  :class:`BudgetStopper` ends the run once a parent minibatch no longer fits (or a
  candidate succeeds on every validation episode). Any other error is re-raised after
  GEPA returns.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from grounder.baselines.common import (
    BudgetExhausted,
    EpisodeScorer,
    KeyData,
    KeyResult,
    check_proposal,
    render,
)
from grounder.baselines.lm import call_lm

METHOD = "gepa"
COMPONENT = "command"

REFLECTION_TEMPLATE = """I give a robot arm, driven by a vision-language-action model, the following command text{template_note}:
```
<curr_param>
```

The robot sees only its camera image and follows the words literally. Here are episodes in which it executed that command, with the person's instruction, the exact command the robot received and what happened:
```
<side_info>
```

Your task is to write a better command text. Read the feedback carefully: it says which object or destination the robot should have used and where it was. Keep what worked and change what made the robot fail. The command must be one short sentence in plain words{template_rule}.

Provide the new command text within ``` blocks."""


def reflection_template(granularity: str) -> str:
    """GEPA's reflection prompt for a key of ``granularity`` (``<curr_param>`` /
    ``<side_info>`` are filled by GEPA)."""
    if granularity == "template":
        return REFLECTION_TEMPLATE.format(
            template_note=" (a template: {target} and {object} are replaced by the names "
                          "used in the person's instruction)",
            template_rule=" and may use only the placeholders {target} and {object}")
    return REFLECTION_TEMPLATE.format(template_note="", template_rule="")


class RolloutAdapter:
    """The ``GEPAAdapter`` of a key: rollouts in, scores and feedback records out."""

    propose_new_texts = None  # GEPA's own reflective proposer is used

    def __init__(self, data: KeyData, scorer: EpisodeScorer) -> None:
        self.data, self.scorer = data, scorer

    def evaluate(self, batch: list[Any], candidate: dict[str, str],
                 capture_traces: bool = False) -> Any:
        """Roll the candidate's command out on ``batch`` (episode specs).

        Raises:
            BudgetExhausted: the rollouts do not fit the key's budget (none are run).
        """
        from gepa import EvaluationBatch

        text = candidate[COMPONENT]
        g = self.data.granularity
        outcomes = self.scorer(batch, [render(text, s, g) for s in batch], text=text)
        return EvaluationBatch(
            outputs=[{"command": o.command, "success": o.score} for o in outcomes],
            scores=[o.score for o in outcomes],
            trajectories=outcomes if capture_traces else None,
            num_metric_calls=len(batch) * self.scorer.rollouts)

    def make_reflective_dataset(self, candidate: dict[str, str], eval_batch: Any,
                                components_to_update: list[str]
                                ) -> Mapping[str, Sequence[Mapping[str, Any]]]:
        """One record per episode: instruction, command received, feedback."""
        records = [{"Inputs": {"person's instruction": o.spec.instruction},
                    "Generated Outputs": {"command the robot received": o.command},
                    "Feedback": o.feedback}
                   for o in (eval_batch.trajectories or [])]
        return {name: records for name in components_to_update}


class CheckedReflection:
    """A GEPA ``ReflectionLM`` that checks the proposals of GEPA's stateless reflector.

    Unusable proposals are removed from the proposal (GEPA skips a proposal without
    texts) and counted by reason in :attr:`garbage`.
    """

    def __init__(self, inner: Any, granularity: str, scorer: EpisodeScorer | None = None
                 ) -> None:
        self.inner, self.granularity, self.scorer = inner, granularity, scorer
        self.proposals = 0
        self.garbage: Counter[str] = Counter()

    def reflect(self, candidate: dict[str, str], reflective_dataset: Any,
                components_to_update: list[str]) -> tuple[Any, CheckedReflection]:
        """One reflection job."""
        return self.reflect_many([(candidate, reflective_dataset, components_to_update)])[0]

    def reflect_many(self, jobs: list[Any]) -> list[tuple[Any, CheckedReflection]]:
        """Reflect with the inner reflector, then drop unusable texts."""
        results = self.inner.reflect_many(jobs)
        out = []
        for (candidate, _, _), (proposal, _next) in zip(jobs, results):
            for name in list(proposal.new_texts):
                raw = proposal.raw_lm_outputs.get(name, "")
                # GEPA's extractor returns the whole reply when there is no ``` block;
                # only a real block counts as the method's own tags.
                extracted = proposal.new_texts[name] if raw.count("```") >= 2 else None
                check = check_proposal(raw, extracted, candidate[name], self.granularity)
                self.proposals += 1
                if check.ok:
                    proposal.new_texts[name] = check.text
                else:
                    del proposal.new_texts[name]
                    self.garbage[check.reason] += 1
                    if self.scorer is not None:
                        self.scorer.note(f"garbage:{check.reason}", raw[:200])
            out.append((proposal, self))
        return out


class BudgetStopper:
    """GEPA stop condition: the budget cannot pay for a parent minibatch, a candidate
    already succeeds on every validation episode (its budget is left to later keys), or
    a non-budget error was seen."""

    def __init__(self, scorer: EpisodeScorer, need: int, watcher: ErrorWatcher) -> None:
        self.scorer, self.need, self.watcher = scorer, need, watcher

    def reason(self) -> str | None:
        """Why the run should stop now (None: it should go on)."""
        if self.watcher.fatal is not None:
            return "error"
        if self.scorer.best_val is not None and self.scorer.best_val >= 1.0:
            return "perfect"
        if not self.scorer.budget.can(self.need):
            return "budget"
        return None

    def __call__(self, gepa_state: Any) -> bool:
        return self.reason() is not None


class ErrorWatcher:
    """GEPA callback: keeps the first error that is not a refused budget, counts
    iterations and accepted candidates."""

    def __init__(self) -> None:
        self.fatal: BaseException | None = None
        self.iterations = 0
        self.accepted = 0

    def on_error(self, event: Any) -> None:
        exc = event["exception"]
        if not isinstance(exc, BudgetExhausted) and self.fatal is None:
            self.fatal = exc

    def on_iteration_start(self, event: Any) -> None:
        self.iterations += 1

    def on_candidate_accepted(self, event: Any) -> None:
        self.accepted += 1


class _Log:
    """GEPA logger: keeps the lines (and appends them to a file when given)."""

    def __init__(self, path: Path | None) -> None:
        self.lines: list[str] = []
        self.path = path

    def log(self, *args: Any, **kwargs: Any) -> None:
        line = " ".join(str(a) for a in args)
        self.lines.append(line)
        if self.path is not None:
            with self.path.open("a", encoding="utf-8") as fh:
                fh.write(line + "\n")


def optimize_key(data: KeyData, scorer: EpisodeScorer, lm: Any, *, minibatch: int = 3,
                 seed: int = 0, max_iterations: int | None = None,
                 log_dir: str | Path | None = None) -> KeyResult:
    """Optimise ``data``'s text with ``gepa.optimize`` (see the module docstring), a
    :class:`~grounder.baselines.common.KeyOptimizer`: ``minibatch`` is GEPA's reflection
    minibatch size, ``seed`` GEPA's seed, ``max_iterations`` caps GEPA iterations and
    ``log_dir`` gets GEPA's log of this key (None: kept in memory only)."""
    import gepa
    from gepa.proposer.reflective_mutation.reflection_lm import StatelessReflectionLM

    g = data.granularity
    calls_before = getattr(getattr(lm, "stats", None), "calls", None)
    log_path = None
    if log_dir is not None:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
        log_path = Path(log_dir) / f"{data.key.replace('/', '_').replace('|', '__')}.log"
    logger = _Log(log_path)
    inner = StatelessReflectionLM(lambda prompt: call_lm(lm, prompt), reflection_template(g),
                                  logger)
    reflector = CheckedReflection(inner, g, scorer)
    watcher = ErrorWatcher()
    n_batch = min(minibatch, len(data.train))
    stopper = BudgetStopper(scorer, n_batch * scorer.rollouts, watcher)
    stoppers: list[Any] = [stopper]
    if max_iterations is not None:
        stoppers.append(lambda state: watcher.iterations >= max_iterations)
    res = KeyResult.unscored(data)
    try:
        result = gepa.optimize(
            seed_candidate={COMPONENT: data.seed_text}, trainset=list(data.train),
            valset=list(data.val), adapter=RolloutAdapter(data, scorer),
            reflection_strategy=reflector, reflection_minibatch_size=n_batch,
            candidate_selection_strategy="pareto", stop_callbacks=stoppers, logger=logger,
            run_dir=None, callbacks=[watcher], raise_on_exception=False,
            display_progress_bar=False, track_best_outputs=False, seed=seed)
    except BudgetExhausted:  # not even the seed's validation fitted
        res.episodes_used = scorer.budget.used
        return res
    if watcher.fatal is not None:
        raise watcher.fatal
    best = result.best_idx
    res.text = result.candidates[best][COMPONENT]
    res.success = float(result.val_aggregate_scores[best])
    res.seed_success = float(result.val_aggregate_scores[0])
    res.proposals = reflector.proposals
    res.garbage = dict(reflector.garbage)
    res.accepted = len(result.candidates) - 1
    res.rejected = max(0, res.proposals - res.garbage_total - res.accepted)
    res.iterations = watcher.iterations
    res.stop = stopper.reason() or "done"
    res.episodes_used = scorer.budget.used
    calls = getattr(getattr(lm, "stats", None), "calls", None)
    res.extra = {"lm_calls": None if calls is None else calls - (calls_before or 0),
                 "gepa_metric_calls": result.total_metric_calls,
                 "candidates": [c[COMPONENT] for c in result.candidates],
                 "candidate_val_scores": [float(s) for s in result.val_aggregate_scores]}
    return res


def eval_policy(cfg: Any) -> Any:
    """The evaluator's ``gepa`` policy: the commands in ``--baselines-dir``."""
    from grounder.baselines.policy import BaselinePolicy

    return BaselinePolicy(cfg, METHOD)
