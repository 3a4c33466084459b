"""benchmarks/aliasing_filter_views.py: its log reader and its bad input."""

from __future__ import annotations

import gzip
import json

import pytest


def _log(path, shared_with=None):
    rows = [{"role": "candidate", "step": 0, "group": 0, "candidate": k, "task": "pepper",
             "spec": {"task": "pepper"}, "command": f"c{k % 2}", "success": k == 0,
             "shared_with": shared_with if k else None} for k in (2, 0, 1)]
    rows.append({"role": "baseline", "step": 0, "group": 0})
    with gzip.open(path, "wt") as fh:
        fh.write("\n".join(json.dumps(r) for r in rows) + "\n")
    return path


def test_groups_come_back_in_candidate_order(benchmark_script, tmp_path):
    views = benchmark_script("aliasing_filter_views")
    (group,) = views.read_groups(_log(tmp_path / "plain.jsonl.gz"))
    assert group["commands"] == ["c0", "c1", "c0"] and group["success"] == [True, False, False]


@pytest.mark.parametrize("args, needle", [
    (["--views", "first,third"], "unknown view"),
    (["--log", "missing.jsonl.gz"], "no rollout log"),
    (["--alpha", "1.5"], "--alpha must lie in (0, 1)"),
])
def test_bad_input_exits_2_with_one_line(benchmark_script, capsys, args, needle):
    views = benchmark_script("aliasing_filter_views")
    with pytest.raises(SystemExit) as err:
        views.main(args)
    assert err.value.code == 2 and needle in capsys.readouterr().err


def test_a_filtered_runs_log_is_refused(benchmark_script, capsys, tmp_path):
    views = benchmark_script("aliasing_filter_views")
    log = _log(tmp_path / "filtered.jsonl.gz", shared_with=0)
    assert views.main(["--log", str(log), "--out", str(tmp_path / "out")]) == 2
    assert "filtered run" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
