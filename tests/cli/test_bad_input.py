"""CLIs answer bad input with one line and exit code 2, before any heavy work."""

from __future__ import annotations

import subprocess
import sys

import pytest

CASES = [
    (["-m", "grounder.envs.show", "--task", "nope"], "unknown task 'nope'"),
    (["-m", "grounder.envs.show", "--task", "shape", "--seed", "-3"], "--seed must be >= 0"),
    (["-m", "grounder.envs.show", "--split", "val"], "invalid choice"),
    (["-m", "grounder.envs.show", "--camera-size", "4"], "--camera-size must be in"),
    (["-m", "probing.run", "--task", "public_infoo"], "known tasks: arrow"),
    (["-m", "probing.run", "--episodes", "0"], "--episodes must be >= 1"),
]


@pytest.mark.parametrize(("args", "needle"), CASES)
def test_cli_bad_input_exits_2_with_one_clear_line(args, needle, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, *args, "--out", str(out)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    # One line, argparse's ``prog: error: ...`` alone (no usage block before it).
    lines = proc.stderr.strip().splitlines()
    assert needle in proc.stderr
    assert len(lines) == 1 and lines[0].startswith(f"python {args[0]} {args[1]}: error:")
    assert "Traceback" not in proc.stderr
    assert not out.exists(), "nothing may be written on bad input"


@pytest.mark.slow
def test_missing_vulkan_driver_is_one_line_naming_setup(tmp_path):
    import os

    env = {**os.environ, "VK_ICD_FILENAMES": str(tmp_path / "no_such_icd.json")}
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "grounder.envs.show", "--task", "color", "--out", str(out)],
        capture_output=True, text=True, timeout=300, env=env,
    )
    assert proc.returncode == 2
    last = proc.stderr.strip().splitlines()[-1]
    assert "scripts/setup.sh" in last and "Vulkan" in last
    assert "Traceback" not in proc.stderr and not out.exists()
