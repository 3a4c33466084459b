"""Data files are written reproducibly: the same arrays give the same bytes (and sha256)."""

from __future__ import annotations

import hashlib
import os
import time

import numpy as np

from grounder.results import save_npz


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_equal_arrays_give_equal_bytes_whenever_written(tmp_path) -> None:
    arrays = {"frames": np.arange(2 * 4 * 4 * 3, dtype=np.uint8).reshape(2, 4, 4, 3),
              "actions": np.linspace(-1, 1, 14, dtype=np.float32).reshape(2, 7)}
    first = save_npz(tmp_path / "a.npz", arrays)
    time.sleep(2.1)  # zip timestamps have a two-second resolution
    second = save_npz(tmp_path / "b.npz", arrays)
    assert _sha(first) == _sha(second)
    changed = save_npz(tmp_path / "c.npz", {**arrays, "actions": arrays["actions"] + 1})
    assert _sha(changed) != _sha(first)


def test_a_written_file_loads_back_and_leaves_no_temporary(tmp_path) -> None:
    arrays = {"episode": np.array([0, 0, 1], np.int32), "step": np.array([0, 1, 0], np.int16)}
    path = save_npz(tmp_path / "shard.npz", arrays)
    with np.load(path) as loaded:
        assert set(loaded.files) == set(arrays)
        for name, value in arrays.items():
            np.testing.assert_array_equal(loaded[name], value)
            assert loaded[name].dtype == value.dtype
    assert os.listdir(tmp_path) == ["shard.npz"]
