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
    assert len(images) >= 2, "the per-layer figures must render inline"
    text = "".join(o.get("text", "") for o in outputs)
    assert "default instruction" in text and "rewritten (oracle)" in text
