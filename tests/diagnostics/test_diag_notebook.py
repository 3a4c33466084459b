"""``notebooks/rewrites_report.ipynb`` runs top to bottom; with no trained run it says it
uses a synthetic log in its first output."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOK = ROOT / "notebooks" / "rewrites_report.ipynb"


def _execute(env: dict[str, str]):
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(NOTEBOOK, as_version=4)
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # the kernel inherits the environment
    try:
        NotebookClient(nb, timeout=600, kernel_name="python3",
                       resources={"metadata": {"path": str(NOTEBOOK.parent)}}).execute()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    return outputs


@pytest.mark.slow
def test_rewrites_report_runs_on_the_synthetic_fallback(tmp_path):
    missing = tmp_path / "no_run" / "rollouts.jsonl"
    outputs = _execute({"REWRITES_LOG": str(missing), "REWRITES_EMBEDDER": "minilm"})
    first = next(o for o in outputs if o.get("text"))
    assert first["text"].startswith("SYNTHETIC LOG:") and str(missing) in first["text"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 7, "every report's figure renders inline"
    text = "".join(o.get("text", "") for o in outputs)
    assert "embedder: minilm" in text and "clusters, silhouette" in text


@pytest.mark.slow
def test_rewrites_report_reads_a_given_log(tmp_path):
    from diagnostics.synthetic import make_log

    log = make_log(tmp_path / "rollouts.jsonl", steps=4, groups_per_step=4, seed=2,
                   truncate_last=True)
    outputs = _execute({"REWRITES_LOG": str(log), "REWRITES_EMBEDDER": "tfidf"})
    text = "".join(o.get("text", "") for o in outputs)
    assert text.startswith(f"log: {log}") and "skipped 1 malformed" in text
    assert "SYNTHETIC" not in text and "embedder: tfidf" in text


@pytest.mark.slow
def test_rewrites_report_defaults_to_the_shipped_training_run(monkeypatch):
    monkeypatch.delenv("REWRITES_LOG", raising=False)
    outputs = _execute({"REWRITES_EMBEDDER": "tfidf"})
    text = "".join(o.get("text", "") for o in outputs)
    assert text.startswith(
        "log: benchmarks/results/grounder_tower_140_more_data/grpo_ws15/rollouts.jsonl.gz")
    # the shipped 300-step run: 8 candidates a step
    assert "SYNTHETIC" not in text and "2400 candidate commands" in text
