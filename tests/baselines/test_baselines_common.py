"""Budget accounting, proposal checks, feedback text and keys (pure logic, fast)."""

from __future__ import annotations

import pytest
from baseline_fakes import FakeResult, FakeRun

from grounder.baselines.common import (
    BudgetExhausted,
    EpisodeBudget,
    EpisodeScorer,
    build_keys,
    check_proposal,
    feedback_text,
    key_of,
    render,
    val_minimum,
)
from grounder.envs import sample_spec

STARTS = {"vl_think": "grasped", "rl4vla": "pick"}


def test_budget_refuses_before_running_and_books_the_parent():
    total = EpisodeBudget(10)
    a = total.share(6)
    a.charge(4)
    assert (a.used, total.used, a.remaining) == (4, 4, 2)
    with pytest.raises(BudgetExhausted):
        a.charge(3)
    assert a.used == 4 and total.used == 4 and a.refused == 1  # nothing booked
    b = total.share(100)
    assert b.remaining == 6  # capped by the parent
    b.charge(6)
    assert total.remaining == 0 and not total.can(1)


def test_scorer_counts_every_requested_rollout_and_logs_history():
    run = FakeRun("red")
    budget = EpisodeBudget(7)
    specs = [sample_spec("color", s, "train", "grasped") for s in range(3)]
    history: list = []
    sc = EpisodeScorer(run, budget, history=history, key="color", val=specs[:2])
    out = sc(specs[:2], ["put it on red", "put it on blue"])
    assert [o.score for o in out] == [1.0, 0.0]
    assert "wrong board" in out[1].feedback and budget.used == 2
    assert history[-1]["phase"] == "val" and history[-1]["best_val_so_far"] == 0.5
    sc(specs, ["red"] * 3)  # identical requests count again (as GRPO's budget does)
    assert budget.used == 5 == run.requested
    with pytest.raises(BudgetExhausted):
        sc(specs, ["red"] * 3)
    assert run.requested == 5  # refused before anything ran


def test_feedback_names_the_failure_and_the_target():
    spec = sample_spec("public_info", 3, "train", "grasped")
    wrong = feedback_text(FakeResult(spec, "x", False, False, on_wrong_target_any=True))
    assert wrong.startswith("failure: the robot put the carrot on the wrong board")
    assert spec.target.description in wrong and "in the middle" in wrong
    ok = feedback_text(FakeResult(spec, "x", True, True))
    assert ok.startswith("success")
    left = feedback_text(FakeResult(spec, "x", False, True))
    assert "did not stay" in left
    assert feedback_text(FakeResult(spec, "x", False, True), "any_step").startswith("success")
    rl = sample_spec("multi_carrot", 3, "train", "pick")
    grab = feedback_text(FakeResult(rl, "x", False, False, grasped_wrong_object=True))
    assert "grasped the wrong object" in grab and rl.source.description in grab
    miss = feedback_text(FakeResult(rl, "x", False, False, grasped_any=False))
    assert "never grasped" in miss


@pytest.mark.parametrize(("raw", "extracted", "granularity", "reason"), [
    ("\x0f\x1f� corn<�", None, "template", "no_tags"),
    ("blah <IMPROVED_VARIABLE>??</IMPROVED_VARIABLE>", "??", "template", "empty"),
    ("x", "put", "instruction", "too_short"),
    ("x", "put " * 60, "instruction", "too_long"),
    ("x", "put on ##%% ### @@@ ### $$$", "instruction", "garbled"),
    ("x", "put carrot on {colour} board", "template", "bad_slots"),
    ("x", "put carrot on {target", "template", "bad_slots"),
    ("x", "put carrot on {target} sign", "template", "unchanged"),
])
def test_unusable_proposals_are_named(raw, extracted, granularity, reason):
    check = check_proposal(raw, extracted, "put carrot on {target} sign", granularity)
    assert not check.ok and check.reason == reason


def test_usable_proposals_via_tags_or_answer_contract():
    via_tags = check_proposal("...", "  put the carrot on the {target} board ", "seed",
                              "template")
    assert via_tags.ok and via_tags.text == "put the carrot on the {target} board"
    via_answer = check_proposal("noise <answer>put the carrot on the red board</answer>",
                                None, "seed", "instruction")
    assert via_answer.ok and via_answer.source == "answer"
    # Garbage inside the method's tags, a good <answer> after it: the contract rescues it.
    rescued = check_proposal("<answer>put carrot on the blue board</answer>", "%%", "seed",
                             "instruction")
    assert rescued.ok and rescued.text == "put carrot on the blue board"


def test_keys_and_rendering():
    tpl = build_keys(["color", "pepper"], "template", STARTS, episodes=3, val_episodes=2)
    assert [k.key for k in tpl] == ["color", "pepper"]
    assert len(tpl[0].train) == 3 and len(tpl[0].val) == 2
    assert not {s.seed for s in tpl[0].train} & {s.seed for s in tpl[0].val}
    spec = tpl[1].val[0]
    assert tpl[1].seed_text == "put {object} on {target}"
    assert render(tpl[1].seed_text, spec, "template") == spec.instruction
    ins = build_keys(["arrow"], "instruction", STARTS, episodes=2, val_episodes=1)
    assert sorted(k.instruction for k in ins) == sorted(
        f"put carrot on arrow {d} sign" for d in ("up", "down", "left", "right"))
    assert all(len(k.train) == 2 and len(k.val) == 1 and k.seed_text == k.instruction
               for k in ins)
    assert all(key_of(s, "instruction") == k.key for k in ins for s in k.train + k.val)
    eps = build_keys(["color"], "episode", STARTS, episodes=2, first_seed=5)
    assert [k.key for k in eps] == ["color/train/grasped/5", "color/train/grasped/6"]
    assert eps[0].train == eps[0].val
    assert val_minimum(tpl, 2) == 8
