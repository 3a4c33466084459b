"""diagnostics.grpo: the GRPO-run tables benchmarks/grpo_report.py writes."""

from __future__ import annotations

from diagnostics.grpo import candidate_tables, read_log, rollout_accounting, training_curve
from diagnostics.synthetic import make_log


def test_tables_of_a_synthetic_run(tmp_path):
    log = read_log(make_log(tmp_path / "rollouts.jsonl", steps=6))
    tables = candidate_tables({"a": log, "b": log[log.step <= 2]})
    assert set(tables) == {"position", "grounding"}  # no run thinks
    position = tables["position"]
    assert set(position.position) <= {"right", "wrong", "none"}
    for _, part in position.groupby("run"):
        assert abs(part.groupby("steps", observed=True).share.sum() - 1).max() < 1e-9
    cands = log[log.role == "candidate"]
    assert tables["grounding"].query("run == 'a'").commands.sum() == len(cands)
    accounting = rollout_accounting(log)
    assert accounting["steps"] == 6 and accounting["simulated"] <= accounting[
        "requested by groups"]
    curve = training_curve(log, window=3)
    assert len(curve) == 6 and "commands (rolling 3)" in curve
