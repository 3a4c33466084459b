"""``python -m diagnostics.run``: bad input exits 2 and writes nothing; a synthetic log
end to end writes every table and figure."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from diagnostics.run import FIGURES, TABLES

ROOT = Path(__file__).resolve().parents[2]


def _run(*args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "diagnostics.run", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _baselines_only(path: Path, small_log: Path) -> Path:
    lines = [ln for ln in small_log.read_text().splitlines()[:-1]
             if json.loads(ln)["role"] == "baseline"]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize(("make", "extra", "needle"), [
    (lambda d, s: d / "missing.jsonl", [], "no such log"),
    (lambda d, s: _write(d / "empty.jsonl", ""), [], "log is empty"),
    (lambda d, s: _write(d / "cut.jsonl", s.read_text().splitlines()[0][:80]), [],
     "no usable rollout record"),
    (lambda d, s: d, [], "is a folder"),
    (lambda d, s: _baselines_only(d / "base.jsonl", s), [], "no candidate commands"),
    (lambda d, s: s, ["--strict"], "malformed record at line"),
    (lambda d, s: s, ["--policy", "grounder"], "no commands of policy 'grounder'"),
    (lambda d, s: s, ["--clusters", "0"], "--clusters must be >= 1"),
    (lambda d, s: s, ["--clusters", "many"], "--clusters must be a positive integer"),
    (lambda d, s: s, ["--embedder", "bert"], "invalid choice"),
    (lambda d, s: s, ["--seed", "-1"], "--seed must be >= 0"),
])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, small_log, make, extra,
                                                            needle):
    src = tmp_path / "in"
    src.mkdir()
    log = make(src, small_log)
    out = tmp_path / "out"
    proc = _run("--log", str(log), "--out", str(out), *extra)
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr and "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert needle in last, "the reason is one line (the last)"
    assert not out.exists(), "nothing may be written on bad input"


def test_end_to_end_on_a_small_synthetic_log(tmp_path, small_log):
    out = tmp_path / "out"
    proc = _run("--log", str(small_log), "--out", str(out), "--embedder", "tfidf",
                "--clusters", "4", "--seed", "1")
    assert proc.returncode == 0, proc.stderr
    # The truncated last line is skipped, counted and reported (one line on stderr).
    assert "skipped 1 malformed record(s)" in proc.stderr
    assert "4 clusters (tfidf" in proc.stdout and "words decreasing" in proc.stdout
    expected = ({f"{t}.csv" for t in TABLES} | {f"{t}.md" for t in TABLES}
                | {f"{f}.png" for f in FIGURES} | {"commands.csv", "report.md", "summary.json"})
    assert expected <= {p.name for p in out.iterdir()}
    assert all((out / f).stat().st_size > 0 for f in expected)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["log"]["skipped"] == 1 and summary["embedder"] == "tfidf"
    assert summary["clusters"] == 4 and summary["trends"]["words"] == "decreasing"
    import pandas as pd

    clusters = pd.read_csv(out / "clusters.csv")
    assert len(clusters) == 4 and clusters["success"].between(0, 1).all()
    taxonomy = pd.read_csv(out / "taxonomy.csv")
    assert {"failure_type", "raw_instruction", "helped", "example_rewrite"} <= set(
        taxonomy.columns)
    assert taxonomy["failure_type"].isin(
        ["wrong_target", "wrong_object", "grasp_failed", "timed_out"]).all()
    commands = pd.read_csv(out / "commands.csv")
    assert len(commands) == summary["candidates"] + summary["episodes"]
    assert (out / "clusters.md").read_text().startswith("| cluster |")
    assert "## taxonomy" in (out / "report.md").read_text()
