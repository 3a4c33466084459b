"""The TextGrad adapter: real ``textgrad`` package; fake rollouts (fast), then the real
simulator with the tiny random-init grounder as reflection LM (slow)."""

from __future__ import annotations

import pytest
from baseline_fakes import FakeRun, ScriptedLM

from grounder.baselines.common import EpisodeBudget, EpisodeScorer, build_keys
from grounder.baselines.textgrad_adapter import optimize_key

STARTS = {"vl_think": "grasped", "rl4vla": "pick"}
GOOD = "<IMPROVED_VARIABLE>put the carrot on the red {target} board</IMPROVED_VARIABLE>"


def _key(granularity="template", episodes=4, val=2):
    return build_keys(["color"], granularity, STARTS, episodes=episodes, val_episodes=val)[0]


def test_garbage_is_counted_and_a_good_proposal_is_kept(tmp_path):
    data = _key()
    run = FakeRun("red")
    lm = ScriptedLM(["zz no tags", "<IMPROVED_VARIABLE>%% $$</IMPROVED_VARIABLE>", GOOD],
                    "IMPROVED_VARIABLE")
    history: list = []
    scorer = EpisodeScorer(run, EpisodeBudget(40), history=history, key=data.key,
                           val=data.val, method="textgrad")
    res = optimize_key(data, scorer, lm, minibatch=2, log_dir=tmp_path)
    assert res.seed_success == 0.0 and res.success == 1.0 and res.stop == "perfect"
    assert res.text == "put the carrot on the red {target} board"
    assert res.garbage == {"no_tags": 1, "empty": 1} and res.accepted == 1
    assert res.proposals == 3 and res.iterations == 3
    assert res.episodes_used == run.requested == scorer.budget.used <= 40
    # the backward pass saw the rollout report, with the failure text
    assert any("wrong board" in p for p in lm.prompts)
    events = [h["event"] for h in history if h["phase"] == "proposal"]
    assert events == ["garbage:no_tags", "garbage:empty", "accepted"]


def test_a_worse_proposal_is_reverted():
    data = _key(val=2)
    lm = ScriptedLM(["<IMPROVED_VARIABLE>put the carrot on the blue board</IMPROVED_VARIABLE>"],
                    "IMPROVED_VARIABLE")
    # the seed wins on even episodes; anything with 'board' never does
    run = FakeRun(rule=lambda spec, cmd: "board" not in cmd and spec.seed % 2 == 0)
    scorer = EpisodeScorer(run, EpisodeBudget(12), key=data.key, val=data.val)
    res = optimize_key(data, scorer, lm, minibatch=2)
    assert res.seed_success == 0.5 and res.success == 0.5 and res.text == data.seed_text
    assert res.rejected >= 1 and res.accepted == 0
    assert res.episodes_used == run.requested <= 12


@pytest.mark.parametrize("budget", [2, 3, 5, 8, 13])
def test_the_budget_is_never_exceeded(budget):
    data = _key(episodes=5, val=2)
    run = FakeRun("never")
    lm = ScriptedLM([GOOD], "IMPROVED_VARIABLE")
    scorer = EpisodeScorer(run, EpisodeBudget(budget), key=data.key, val=data.val)
    res = optimize_key(data, scorer, lm, minibatch=3)
    assert res.episodes_used == run.requested <= budget
    assert res.text == data.seed_text or res.accepted


@pytest.mark.slow
def test_textgrad_on_the_simulator_with_the_tiny_grounder(tmp_path):
    import torch

    torch.set_num_threads(1)
    from grounder.baselines.lm import make_reflection_lm
    from grounder.rollout import RolloutConfig, RolloutEngine
    from grounder.vla.base import make_vla

    data = _key(episodes=2, val=1)
    lm = make_reflection_lm("tiny", max_new_tokens=24)
    vla = make_vla("minivla", tiny=True)
    budget = EpisodeBudget(6)
    with RolloutEngine(vla, RolloutConfig(workers=1, backend="inline", max_steps=5)) as eng:
        scorer = EpisodeScorer(eng.run, budget, key=data.key, val=data.val,
                               counter=lambda: eng.stats.misses)
        res = optimize_key(data, scorer, lm, minibatch=1, log_dir=tmp_path)
        requested = eng.stats.requested
    assert isinstance(res.text, str) and res.text
    assert 0.0 <= res.success <= 1.0 and 0.0 <= res.seed_success <= 1.0
    assert res.episodes_used == requested == budget.used <= 6
    assert res.proposals >= 1 and res.iterations >= 1
    assert res.garbage_total + res.accepted + res.rejected == res.proposals
    assert res.extra["lm_calls"] == 2 * res.proposals  # backward + step per iteration
