"""Result tables on disk: the one way the ``benchmarks/`` scripts write their CSVs."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any


def save_csvs(out: str | Path, tables: Mapping[str, Any]) -> Path:
    """Write each ``{file name: DataFrame}`` of ``tables`` as a CSV without the index into
    folder ``out`` (created with its parents if missing); returns the folder."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    for name, table in tables.items():
        table.to_csv(folder / name, index=False)
    return folder
