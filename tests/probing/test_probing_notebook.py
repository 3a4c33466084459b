"""``notebooks/probing_report.ipynb`` runs top to bottom on the embedded default."""

from __future__ import annotations

from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[2] / "notebooks" / "probing_report.ipynb"


@pytest.mark.slow
def test_probing_report_notebook_executes():
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOK.parent)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    # two per-layer figures (truth:colour, oracle), the patching heat-map, the erasure effect
    assert len(images) >= 4, "the figures must render inline"
    text = "".join(o.get("text", "") for o in outputs)
    assert "default instruction" in text and "rewritten (truth:colour)" in text
    assert "rewritten (oracle)" in text and "prompt-swap, image's label" in text
    assert "best patch: llm.layer." in text and "held-out probe accuracy" in text
