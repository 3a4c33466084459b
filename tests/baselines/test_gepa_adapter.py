"""The GEPA adapter on the real ``gepa`` package with fake rollouts (the simulator run is
in test_adapters_on_simulator.py)."""

from __future__ import annotations

import pytest
from baseline_fakes import FakeRun, ScriptedLM, color_key

from grounder.baselines.common import EpisodeBudget, EpisodeScorer
from grounder.baselines.gepa_adapter import RolloutAdapter, optimize_key

GOOD = "Here it is:\n```\nput the carrot on the red {target} board\n```"




def test_garbage_is_skipped_and_a_good_proposal_wins(tmp_path):
    data = color_key()
    run = FakeRun("red")
    lm = ScriptedLM(["no block at all", "```\nput on %% $$ ## @@ !!\n```", GOOD], "```")
    history: list = []
    scorer = EpisodeScorer(run, EpisodeBudget(60), history=history, key=data.key,
                           val=data.val, method="gepa")
    res = optimize_key(data, scorer, lm, minibatch=2, log_dir=tmp_path)
    assert res.seed_success == 0.0 and res.success == 1.0 and res.stop == "perfect"
    assert res.text == "put the carrot on the red {target} board"
    assert res.garbage == {"no_tags": 1, "garbled": 1} and res.accepted == 1
    assert res.proposals == 3
    assert res.episodes_used == run.requested == scorer.budget.used <= 60
    assert any("wrong board" in p for p in lm.prompts)  # the reflective dataset's feedback
    assert (tmp_path / "color.log").is_file()


def test_answer_contract_rescues_a_proposal_without_a_block():
    data = color_key(granularity="instruction", episodes=2, val=1)
    lm = ScriptedLM(["<answer>put the carrot on the red board</answer>"], "```")
    scorer = EpisodeScorer(FakeRun("red"), EpisodeBudget(20), key=data.key, val=data.val)
    res = optimize_key(data, scorer, lm, minibatch=1)
    assert res.text == "put the carrot on the red board" and res.success == 1.0


def test_reflective_dataset_has_instruction_command_feedback():
    data = color_key(val=1)
    scorer = EpisodeScorer(FakeRun("red"), EpisodeBudget(5), key=data.key, val=data.val)
    adapter = RolloutAdapter(data, scorer)
    batch = adapter.evaluate(data.train[:2], {"command": "put carrot on the {target} board"},
                             capture_traces=True)
    assert len(batch.scores) == 2 and batch.num_metric_calls == 2
    ds = adapter.make_reflective_dataset({}, batch, ["command"])["command"]
    assert ds[0]["Inputs"]["person's instruction"] == data.train[0].instruction
    assert ds[0]["Generated Outputs"]["command the robot received"] == (
        f"put carrot on the {data.train[0].target.name} board")
    assert ds[0]["Feedback"].startswith(("success", "failure"))


@pytest.mark.parametrize("budget", [2, 3, 5, 8, 13])
def test_the_budget_is_never_exceeded(budget):
    data = color_key(episodes=5, val=2)
    run = FakeRun("never")
    lm = ScriptedLM([GOOD], "```")
    scorer = EpisodeScorer(run, EpisodeBudget(budget), key=data.key, val=data.val)
    res = optimize_key(data, scorer, lm, minibatch=3)
    assert res.episodes_used == run.requested <= budget
    assert res.text in (data.seed_text, "put the carrot on the red {target} board")
