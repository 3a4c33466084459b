"""``python -m aliasing.run`` answers bad input with one line and exit code 2."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from aliasing.measure import Observations
from grounder.envs import sample_spec


def _run(args: list[str], out) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "aliasing.run", *args, "--out", str(out)],
                          capture_output=True, text=True, timeout=120)


@pytest.fixture()
def color_observations(tmp_path):
    path = tmp_path / "color_obs.npz"
    frames = np.zeros((2, 128, 128, 3), dtype=np.uint8)
    Observations(sample_spec("color", 0, "test", "grasped"), frames, [0, 5]).save(path)
    return path


CASES = [
    (["--families", "", "--command", "put the carrot on the red board"],
     "at least two commands, got 1"),
    (["--families", "base"], "at least two commands, got 1"),
    (["--vla", "pi0", "--mode", "exact"], "pi0 is a continuous VLA"),
    (["--task", "shapes"], "unknown task 'shapes'"),
    (["--samples", "1"], "--samples must be >= 2"),
    (["--families", "base,deep"], "unknown command family 'deep'"),
]


@pytest.mark.parametrize(("args", "needle"), CASES)
def test_bad_input_exits_2_with_one_line(args, needle, tmp_path):
    out = tmp_path / "out"
    proc = _run(args, out)
    assert proc.returncode == 2, proc.stderr
    assert needle in proc.stderr.strip().splitlines()[-1]
    assert "Traceback" not in proc.stderr
    assert not out.exists(), "nothing may be written on bad input"


def test_observations_from_another_task(color_observations, tmp_path):
    out = tmp_path / "out"
    proc = _run(["--task", "shape", "--observations", str(color_observations)], out)
    assert proc.returncode == 2
    last = proc.stderr.strip().splitlines()[-1]
    assert "observations are from task 'color', not 'shape'" in last
    assert "Traceback" not in proc.stderr and not out.exists()
