"""The TextGrad adapter on the real ``textgrad`` package with fake rollouts (the simulator
run is in test_adapters_on_simulator.py)."""

from __future__ import annotations

import pytest
from baseline_fakes import FakeRun, ScriptedLM, color_key

from grounder.baselines.common import EpisodeBudget, EpisodeScorer
from grounder.baselines.textgrad_adapter import optimize_key

GOOD = "<IMPROVED_VARIABLE>put the carrot on the red {target} board</IMPROVED_VARIABLE>"




def test_garbage_is_counted_and_a_good_proposal_is_kept(tmp_path):
    data = color_key()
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
    data = color_key(val=2)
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
    data = color_key(episodes=5, val=2)
    run = FakeRun("never")
    lm = ScriptedLM([GOOD], "IMPROVED_VARIABLE")
    scorer = EpisodeScorer(run, EpisodeBudget(budget), key=data.key, val=data.val)
    res = optimize_key(data, scorer, lm, minibatch=3)
    assert res.episodes_used == run.requested <= budget
    assert res.text == data.seed_text or res.accepted
