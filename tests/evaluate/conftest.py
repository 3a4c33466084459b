"""Shared by the tests of the scripts that read ``grounder.evaluate`` folders."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pandas as pd
import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.fixture
def benchmark_script(monkeypatch):
    """``benchmark_script(name)`` imports ``benchmarks/{name}.py`` (not a package),
    registered in ``sys.modules`` for the test (its ``Config`` dataclass needs its module)."""

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        monkeypatch.setitem(sys.modules, name, module)
        spec.loader.exec_module(module)
        return module

    return load


@pytest.fixture
def eval_folder(tmp_path):
    """``eval_folder(name, {policy: [[success per episode] per seed]})`` writes an
    evaluator-like ``episodes.csv`` (tasks arrow and shape) under ``tmp_path / name``."""

    def write(name: str, success: dict[str, list[list[bool]]]) -> Path:
        rows = [{"family": "vl_think", "task": task, "policy": policy, "eval_seed": seed,
                 "episode": i, "success": ok, "success_any": ok, "contract": False,
                 "fallback": None}
                for policy, seeds in success.items() for seed, oks in enumerate(seeds)
                for task in ("arrow", "shape") for i, ok in enumerate(oks)]
        folder = tmp_path / name
        folder.mkdir(parents=True)
        pd.DataFrame(rows).to_csv(folder / "episodes.csv", index=False)
        return folder

    return write
