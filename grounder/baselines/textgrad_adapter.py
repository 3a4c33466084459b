"""TextGrad baseline: textual gradient descent on the command, scored by rollouts.

One :func:`optimize_key` call optimises one key's text (see :mod:`.common` for keys):

1. the seed text is scored on the key's validation episodes;
2. each step runs the current command on a minibatch of training episodes inside a
   ``textgrad.autograd.StringBasedFunction`` (its output: the rollout report — success
   and, per episode, what went wrong), ``loss.backward(engine)`` asks the reflection LM
   for feedback on the command, and ``textgrad.TGD.step()`` asks it for an improved
   command between ``<IMPROVED_VARIABLE>`` tags;
3. the proposal is checked (:func:`.common.check_proposal`: TextGrad's tags, else the
   ``<answer>`` contract, then a short clean sentence); garbage reverts the variable to
   the best command and is counted;
4. a usable proposal is scored on the validation episodes and kept when it is not worse
   than the best so far, else reverted — the validation-revert loop of TextGrad's prompt
   optimisation example.

It stops when the key's budget cannot pay for one more minibatch plus its validation, or
when the best command succeeds on every validation episode (the rest of the key's share
then goes to the keys after it).
The engine is :class:`.textgrad_engine.CallableEngine`, an ``EngineLM`` over the local
reflection-LM callable.
"""

from __future__ import annotations

import os
import random
import sys
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

from grounder.baselines.common import (
    BudgetExhausted,
    EpisodeScorer,
    KeyData,
    KeyResult,
    check_proposal,
    mean_score,
    render,
    report,
)

METHOD = "textgrad"
ROBOT = ("a robot arm driven by a vision-language-action model that sees only its camera "
         "image and follows the words of its command literally")
PURPOSE = ("runs the robot with the command on episodes of the task and reports, per "
           "episode, the person's instruction, the command the robot received and whether it "
           "succeeded or how it failed")
RESPONSE_ROLE = "rollout report of the robot executing the command"


def role_description(data: KeyData) -> str:
    """TextGrad's role text of the optimised variable."""
    if data.granularity == "template":
        return (f"command template for {ROBOT}; {{target}} and {{object}} are replaced by the "
                "names used in the person's instruction and the result is the robot's only "
                "instruction for the whole episode")
    return (f"command for {ROBOT}, the robot's only instruction for the whole episode "
            f"(the person asked: '{data.instruction}')")


def constraints(data: KeyData) -> list[str]:
    """TGD constraints: what a usable command looks like."""
    out = ["The command is one short sentence in plain words, with nothing else around it."]
    if data.granularity == "template":
        out.append("Use only the placeholders {target} and {object}, written exactly like "
                   "that, where the names from the person's instruction must go.")
    return out


def import_textgrad(log_dir: str | Path | None = None) -> Any:
    """Import ``textgrad`` with its import-time log file under ``log_dir`` (a temporary
    folder when None) and litellm's model-price map read locally (no download)."""
    if "textgrad" not in sys.modules:
        os.environ["TEXTGRAD_LOG_DIR"] = str(log_dir or tempfile.mkdtemp(prefix="textgrad_"))
        os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
    import textgrad

    return textgrad


def optimize_key(data: KeyData, scorer: EpisodeScorer, lm: Any, *, minibatch: int = 3,
                 seed: int = 0, max_iterations: int | None = None,
                 log_dir: str | Path | None = None) -> KeyResult:
    """Optimise ``data``'s text with TextGrad (see the module docstring), a
    :class:`~grounder.baselines.common.KeyOptimizer`: ``minibatch`` is the training
    episodes per step, ``seed`` orders the minibatches, ``max_iterations`` caps the steps
    and ``log_dir`` is where textgrad writes its log (first import only)."""
    tg = import_textgrad(log_dir)
    from grounder.baselines.textgrad_engine import CallableEngine

    g = data.granularity
    engine = CallableEngine(lm, getattr(lm, "name", "reflection-lm"))
    res = KeyResult.unscored(data)
    garbage: Counter[str] = Counter()
    val = data.val
    try:
        best = mean_score(scorer(val, [render(data.seed_text, s, g) for s in val],
                                 phase="val", text=data.seed_text))
    except BudgetExhausted:
        res.episodes_used = scorer.budget.used
        return res
    res.seed_success = res.success = best
    best_text = data.seed_text
    var = tg.Variable(best_text, requires_grad=True, role_description=role_description(data))
    optimizer = tg.TGD(parameters=[var], engine=engine, constraints=constraints(data))
    rng = random.Random(seed)
    order: list[Any] = []
    n_batch = min(minibatch, len(data.train))
    res.stop = "budget"
    while True:
        if best >= 1.0:  # nothing left to gain: leave the budget to the other keys
            res.stop = "perfect"
            break
        if max_iterations is not None and res.iterations >= max_iterations:
            res.stop = "done"
            break
        # A step is worth starting only if its proposal can also be validated.
        if not scorer.budget.can((n_batch + len(val)) * scorer.rollouts):
            break
        if len(order) < n_batch:
            fresh = list(data.train)
            rng.shuffle(fresh)
            order += fresh
        batch, order = order[:n_batch], order[n_batch:]
        res.iterations += 1

        def run_batch(command: Any, batch: list = batch) -> str:
            # The forward pass of the string function: roll the command out.
            outcomes = scorer(batch, [render(command.value, s, g) for s in batch],
                              phase="train", text=command.value)
            return report(outcomes)

        fn = tg.autograd.StringBasedFunction(run_batch, function_purpose=PURPOSE)
        try:
            loss = fn(inputs={"command": var}, response_role_description=RESPONSE_ROLE)
        except BudgetExhausted:
            break
        optimizer.zero_grad()
        loss.backward(engine)
        res.proposals += 1
        try:
            optimizer.step()
            extracted: str | None = var.value
        except IndexError:  # TGD found no <IMPROVED_VARIABLE> tags in the reply
            extracted = None
        check = check_proposal(engine.last_response, extracted, best_text, g)
        if not check.ok:
            garbage[check.reason] += 1
            var.set_value(best_text)
            scorer.note(f"garbage:{check.reason}", (extracted or engine.last_response)[:200])
            continue
        var.set_value(check.text)
        try:
            score = mean_score(scorer(val, [render(check.text, s, g) for s in val],
                                      phase="val", text=check.text))
        except BudgetExhausted:
            var.set_value(best_text)
            break
        if score >= best:
            best, best_text = score, check.text
            res.accepted += 1
            scorer.note("accepted", check.text)
        else:
            var.set_value(best_text)
            res.rejected += 1
            scorer.note("rejected", check.text)
    res.text, res.success = best_text, best
    res.garbage = dict(garbage)
    res.episodes_used = scorer.budget.used
    res.extra = {"lm_calls": engine.calls}
    return res


def eval_policy(cfg: Any) -> Any:
    """The evaluator's ``textgrad`` policy: the commands in ``--baselines-dir``."""
    from grounder.baselines.policy import BaselinePolicy

    return BaselinePolicy(cfg, METHOD)
