"""Result tables on disk: the one way the ``benchmarks/`` scripts write their CSVs."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any


def labelled_run(spec: str, name: str) -> tuple[str, Path]:
    """``LABEL=DIR`` (a ``--run`` of the ``*_compare.py`` benchmarks) -> ``(label,
    DIR/name)``, or ``DIR/name.gz`` where only the compressed table is there (as the
    repository's result folders keep it).

    Raises:
        ValueError: one line (no ``=``, an empty part, or neither file in DIR).
    """
    label, sep, folder = spec.partition("=")
    if not sep or not label or not folder:
        raise ValueError(f"--run wants LABEL=DIR, got {spec!r}")
    path = next((p for p in (Path(folder) / name, Path(folder) / f"{name}.gz")
                 if p.is_file()), None)
    if path is None:
        raise ValueError(f"no {name} in {folder}")
    return label, path


def open_text(path: str | Path) -> Any:
    """A text file for reading, gzip-compressed when its name ends in ``.gz`` (a kept
    rollout log is compressed in the repository); undecodable bytes are replaced."""
    import gzip

    path = Path(path)
    if path.suffix == ".gz":
        return gzip.open(path, "rt", encoding="utf-8", errors="replace", newline="")
    return path.open(encoding="utf-8", errors="replace", newline="")


def save_csvs(out: str | Path, tables: Mapping[str, Any]) -> Path:
    """Write each ``{file name: DataFrame}`` of ``tables`` as a CSV without the index into
    folder ``out`` (created with its parents if missing); returns the folder."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    for name, table in tables.items():
        table.to_csv(folder / name, index=False)
    return folder


def save_npz(path: str | Path, arrays: Mapping[str, Any]) -> Path:
    """Write ``arrays`` as a compressed ``.npz`` atomically (a temporary file renamed into
    place: a killed run never leaves half a file) and reproducibly: ``np.savez_compressed``
    stamps each member with the wall-clock time, so the same arrays would hash differently
    on every run; here every member carries one fixed timestamp, so equal arrays give equal
    bytes and a data file's sha256 identifies its content. Returns ``path``."""
    import zipfile

    import numpy as np

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)
    tmp.replace(path)
    return path
