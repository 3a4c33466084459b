"""The failure taxonomy (Table 3) from a hand-made log with known answers."""

from __future__ import annotations

import pytest

from diagnostics.dimensions import DimensionTagger, tag_frame
from diagnostics.logs import candidates, finish_frame, normalise_record
from diagnostics.taxonomy import ALL_TASKS, FailureTaxonomy, baseline_outcomes


def _rollouts(spec, group, step, role, candidate, command, outcomes):
    """Rows of one candidate (or the baseline): outcomes is a list of 'ok' / mode names."""
    rows = []
    for r, out in enumerate(outcomes):
        ok = out == "ok"
        rows.append({
            "step": step, "group": group, "candidate": candidate, "role": role,
            "spec": spec.to_dict(), "instruction": spec.instruction, "command": command,
            "rollout": r, "success": ok, "success_any": ok,
            "grasped_any": out != "grasp_failed", "consecutive_grasp": ok,
            "on_wrong_target_any": out == "wrong_target",
            "grasped_wrong_object": out == "wrong_object", "steps": 50})
    return rows


def _log(with_baselines: bool = True):
    from grounder.envs import sample_spec

    recs, group = [], 0
    for seed in range(4):  # traffic: the raw instruction goes to the wrong board
        spec = sample_spec("traffic", seed, "train", "grasped")
        if with_baselines:
            recs += _rollouts(spec, group, seed, "baseline", -1, spec.instruction,
                              ["wrong_target", "wrong_target"])
        else:  # an engine-style log: the instruction is one of the candidates
            recs += _rollouts(spec, group, seed, "candidate", 9, spec.instruction,
                              ["wrong_target", "wrong_target"])
        pos = "middle" if spec.target.position == "center" else spec.target.position
        recs += _rollouts(spec, group, seed, "candidate", 0,
                          f"put carrot on the board on the {pos}", ["ok", "ok"])
        recs += _rollouts(spec, group, seed, "candidate", 1,
                          f"please place the carrot onto the {spec.target.name} sign",
                          ["wrong_target", "timed_out"])
        group += 1
    for seed in range(3):  # multi_carrot: the raw instruction grasps the distractor
        spec = sample_spec("multi_carrot", seed, "train", "pick")
        s = spec.source
        recs += _rollouts(spec, group, 10 + seed, "baseline", -1, spec.instruction,
                          ["wrong_object", "ok", "wrong_object"])
        cue = s.colour if seed % 2 else s.shape
        recs += _rollouts(spec, group, 10 + seed, "candidate", 0,
                          f"put the {cue} object on the {spec.target.name}", ["ok"])
        recs += _rollouts(spec, group, 10 + seed, "candidate", 1,
                          f"put the {s.name} onto the {spec.target.name}", ["wrong_object"])
        group += 1
    spec = sample_spec("color", 0, "train", "grasped")  # the baseline succeeds
    recs += _rollouts(spec, group, 20, "baseline", -1, spec.instruction, ["ok", "ok"])
    recs += _rollouts(spec, group, 20, "candidate", 0, "put carrot on the board", ["ok"])
    return finish_frame([normalise_record(r) for r in recs])


def _fit(frame):
    table = candidates(frame)
    table = table.join(tag_frame(table, tagger=DimensionTagger(count_tokens=None).fit()))
    return FailureTaxonomy().fit(frame, table)


def test_table3_from_a_known_log():
    tax = _fit(_log())
    out = tax.outcomes_.set_index("task")
    assert out.loc["color", "failed"] == False  # noqa: E712  (numpy bool)
    assert set(out.loc["traffic", "failure_type"]) == {"wrong_target"}
    assert set(out.loc["multi_carrot", "failure_type"]) == {"wrong_object"}
    t = tax.table_.set_index(["failure_type", "task"])
    wt = t.loc[("wrong_target", ALL_TASKS)]
    assert wt["episodes"] == 4 and wt["helped"] == "abs. position"
    assert wt["lift"] == 1.0 and wt["success_with"] == 1.0 and wt["success_without"] == 0.0
    assert wt["example_rewrite"].startswith("put carrot on the board on the")
    assert wt["raw_instruction"].startswith("put carrot on") and wt["example_step"] == 3
    wo = t.loc[("wrong_object", "multi_carrot")]
    assert wo["helped"] == "object renamed" and wo["episodes"] == 3
    assert wo["example_rewrite"].endswith(wo["raw_instruction"].split(" on ")[-1])
    assert ("wrong_target", "traffic") in t.index
    assert list(tax.table_["failure_type"].unique()) == ["wrong_target", "wrong_object"]
    counts = tax.counts().set_index(["task", "outcome"])["episodes"]
    assert counts[("traffic", "wrong_target")] == 4 and counts[("color", "success")] == 1
    lifts = tax.lifts_
    assert {"failure_type", "task", "dimension", "lift"} <= set(lifts.columns)


def test_instruction_candidates_stand_in_for_missing_baselines():
    outcomes = baseline_outcomes(_log(with_baselines=False))
    traffic = outcomes[outcomes["task"] == "traffic"]
    assert len(traffic) == 4 and set(traffic["source"]) == {"instruction"}
    assert set(traffic["failure_type"]) == {"wrong_target"}


def test_reuses_the_failure_classifier_of_the_rollout_results(monkeypatch):
    import grounder.rollout as ro

    monkeypatch.setattr(ro, "failure_mode", lambda r: None if r.success else "timed_out")
    tax = _fit(_log())
    assert set(tax.table_["failure_type"]) == {"timed_out"}


@pytest.mark.parametrize("rollouts", [["ok", "wrong_target"], ["wrong_target"]])
def test_an_instruction_that_fails_half_the_time_counts_as_failed(rollouts):
    from grounder.envs import sample_spec

    spec = sample_spec("traffic", 0, "train", "grasped")
    frame = finish_frame([normalise_record(r) for r in _rollouts(
        spec, 0, 0, "baseline", -1, spec.instruction, rollouts)])
    row = baseline_outcomes(frame).iloc[0]
    assert row["failed"] and row["failure_type"] == "wrong_target"
