"""benchmarks/grounder_prior.py: its summary per family and per task."""

from __future__ import annotations

import pandas as pd


def _rows(attributes, task: str, n: int, right: int) -> list[dict]:
    rows = []
    for i in range(n):
        ok = i < right
        row = {"policy": "embedded", "prompt_set": "guided", "thinking": True,
               "family": "vl_think", "task": task, "fallback": "answer", "truthful": ok,
               "layout_ok": ok, "layout_ok_other": False, "think_target_ok": ok,
               "answer_follows_think": True, "target_copies_listing": ok,
               "dimension": "position"}
        for attr in attributes:
            used = attr == "position"
            row |= {f"{attr}_used": used, f"{attr}_ok": ok if used else None,
                    f"{attr}_chance": 1 / 3}
        rows.append(row)
    return rows


def test_summary_per_task_splits_what_the_family_pools(benchmark_script):
    gp = benchmark_script("grounder_prior")
    df = pd.DataFrame(_rows(gp.ATTRIBUTES, "arrow", 4, 4) + _rows(gp.ATTRIBUTES, "shape", 4, 1))
    family = gp.summarize(df).set_index("metric")
    by_task = gp.summarize(df, "task")
    assert "task" in by_task and "family" not in by_task
    assert family.loc["think_target_ok", "value"] == 5 / 8
    shape = by_task[by_task.task == "shape"].set_index("metric")
    arrow = by_task[by_task.task == "arrow"].set_index("metric")
    assert shape.loc["think_target_ok", "value"] == 0.25
    assert arrow.loc["acc_position", "value"] == 1.0 and shape.loc["acc_position", "n"] == 4
