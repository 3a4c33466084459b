"""The GEPA adapter: real ``gepa`` package; fake rollouts (fast), then the real simulator
with the tiny random-init grounder as reflection LM (slow)."""

from __future__ import annotations

import pytest
from baseline_fakes import FakeRun, ScriptedLM

from grounder.baselines.common import EpisodeBudget, EpisodeScorer, build_keys
from grounder.baselines.gepa_adapter import RolloutAdapter, optimize_key

STARTS = {"vl_think": "grasped", "rl4vla": "pick"}
GOOD = "Here it is:\n```\nput the carrot on the red {target} board\n```"


def _key(granularity="template", episodes=4, val=2):
    return build_keys(["color"], granularity, STARTS, episodes=episodes, val_episodes=val)[0]


def test_garbage_is_skipped_and_a_good_proposal_wins(tmp_path):
    data = _key()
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
    data = _key(granularity="instruction", episodes=2, val=1)
    lm = ScriptedLM(["<answer>put the carrot on the red board</answer>"], "```")
    scorer = EpisodeScorer(FakeRun("red"), EpisodeBudget(20), key=data.key, val=data.val)
    res = optimize_key(data, scorer, lm, minibatch=1)
    assert res.text == "put the carrot on the red board" and res.success == 1.0


def test_reflective_dataset_has_instruction_command_feedback():
    data = _key(val=1)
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
    data = _key(episodes=5, val=2)
    run = FakeRun("never")
    lm = ScriptedLM([GOOD], "```")
    scorer = EpisodeScorer(run, EpisodeBudget(budget), key=data.key, val=data.val)
    res = optimize_key(data, scorer, lm, minibatch=3)
    assert res.episodes_used == run.requested <= budget
    assert res.text in (data.seed_text, "put the carrot on the red {target} board")


@pytest.mark.slow
def test_gepa_on_the_simulator_with_the_tiny_grounder(tmp_path):
    import torch

    torch.set_num_threads(1)
    from grounder.baselines.lm import make_reflection_lm
    from grounder.rollout import RolloutConfig, RolloutEngine
    from grounder.vla.base import make_vla

    data = _key(episodes=2, val=1)
    lm = make_reflection_lm("tiny", max_new_tokens=24)
    vla = make_vla("minivla", tiny=True)
    budget = EpisodeBudget(5)
    with RolloutEngine(vla, RolloutConfig(workers=1, backend="inline", max_steps=5)) as eng:
        scorer = EpisodeScorer(eng.run, budget, key=data.key, val=data.val,
                               counter=lambda: eng.stats.misses)
        res = optimize_key(data, scorer, lm, minibatch=1, log_dir=tmp_path)
        requested = eng.stats.requested
    assert isinstance(res.text, str) and res.text
    assert 0.0 <= res.success <= 1.0 and 0.0 <= res.seed_success <= 1.0
    assert res.episodes_used == requested == budget.used <= 5
    assert res.proposals >= 1 and res.iterations >= 1
    assert res.garbage_total + res.accepted + res.rejected == res.proposals
