"""benchmarks/grounder_prior.py (its summary per family and per task) and
grounder_prior_compare.py (runs side by side)."""

from __future__ import annotations

import pandas as pd
import pytest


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


def _prior_csv(folder, task_right: dict[str, list[bool]], name: str = "grounder_prior.csv"):
    rows = [{"policy": "embedded", "task": task, "episode": i, "sample": 0, "layout_ok": ok,
             "think_target_ok": ok, "target_copies_listing": True, "truthful": ok,
             "position_used": True, "position_ok": ok, "position_chance": 1 / 3}
            for task, oks in task_right.items() for i, ok in enumerate(oks)]
    rows.append({**rows[0], "policy": "sampler", "truthful": True})  # not the model's
    folder.mkdir()
    pd.DataFrame(rows).to_csv(folder / name, index=False)
    return folder


def test_compare_puts_runs_side_by_side_per_task(benchmark_script, tmp_path):
    gpc = benchmark_script("grounder_prior_compare")
    old = _prior_csv(tmp_path / "old", {"arrow": [True, True], "shape": [False, False]})
    # compressed, as the repository's result folders keep it
    new = _prior_csv(tmp_path / "new", {"arrow": [True, True], "shape": [True, False]},
                     "grounder_prior.csv.gz")
    gpc.main(["--run", f"old={old}", "--run", f"new={new}", "--out", str(tmp_path / "out")])
    table = pd.read_csv(tmp_path / "out" / "compare.csv").set_index(["label", "task",
                                                                      "metric"]).value
    assert table["old", "shape", "think_target_ok"] == 0.0
    assert table["new", "shape", "position_ok"] == 0.5
    assert table["new", "all", "truthful"] == 0.75  # the sampler's row left out
    assert (tmp_path / "out" / "compare.md").is_file()
    assert (tmp_path / "out" / "compare.png").is_file()


def test_compare_refuses_bad_runs_with_one_line(benchmark_script, tmp_path, capsys):
    gpc = benchmark_script("grounder_prior_compare")
    a = _prior_csv(tmp_path / "a", {"arrow": [True, True]})
    b = _prior_csv(tmp_path / "b", {"arrow": [True]})
    for runs, message in [([f"a{a}"], "--run wants LABEL=DIR"),
                          ([f"x={tmp_path}"], "no grounder_prior.csv in"),
                          ([f"a={a}", f"b={b}"], "the runs hold other scenes")]:
        with pytest.raises(SystemExit) as err:
            gpc.main([arg for r in runs for arg in ("--run", r)] + ["--out", str(tmp_path)])
        assert err.value.code == 2
        assert message in capsys.readouterr().err.strip().splitlines()[-1]
