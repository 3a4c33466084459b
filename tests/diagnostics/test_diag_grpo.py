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



def test_groups_with_one_reward_count_the_groups_without_a_gradient():
    import pandas as pd

    rows = [{"step": step, "group": 0, "role": "candidate", "task": "pepper",
             "episode_seed": step, "command": f"c{k}", "sampling_seed": None,
             "shared_with": None, "success": bool(reward), "reward": reward}
            for step, rewards in ((0, [1.0, 1.0, 1.0]), (1, [0.0, 1.0, 0.0]),
                                  (2, [0.0, 0.0, 0.0]), (3, [1.0, 0.0, 1.0]))
            for k, reward in enumerate(rewards)]
    assert rollout_accounting(pd.DataFrame(rows))["groups with one reward %"] == 50.0
