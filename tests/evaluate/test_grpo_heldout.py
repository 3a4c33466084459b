"""benchmarks/grpo_heldout.py: held-out success by GRPO step, from evaluator folders."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "grpo_heldout.py"


def _load():
    spec = importlib.util.spec_from_file_location("grpo_heldout", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _episodes(folder: Path, success: dict[str, list[list[bool]]]) -> Path:
    """episodes.csv with, per policy, success[seed][episode] on two tasks."""
    rows = [{"family": "vl_think", "task": task, "policy": policy, "eval_seed": seed,
             "episode": i, "success": ok}
            for policy, seeds in success.items() for seed, oks in enumerate(seeds)
            for task in ("arrow", "shape") for i, ok in enumerate(oks)]
    folder.mkdir(parents=True)
    pd.DataFrame(rows).to_csv(folder / "episodes.csv", index=False)
    return folder


def test_points_are_per_seed_means_and_the_figure_is_written(tmp_path):
    before = _episodes(tmp_path / "a", {"raw": [[False, False]], "prior": [[True, False]],
                                        "grounder": [[True, True]]})
    out = tmp_path / "out"
    assert _load().main(["--eval", f"run:0={before}", "--eval", f"run:300={before}",
                         "--out", str(out)]) == 0
    summary = pd.read_csv(out / "grpo_heldout_summary.csv")
    assert summary.set_index("step")["mean"].to_dict() == {0: 50.0, 300: 100.0}
    assert (out / "grpo_heldout.png").stat().st_size > 1000
    assert set(pd.read_csv(out / "grpo_heldout.csv").policy) == {"prior", "grounder"}


@pytest.mark.parametrize("spec, message", [
    ("run=somewhere", "expected LABEL:STEP=DIR"),
    ("run:x=somewhere", "expected LABEL:STEP=DIR"),
    ("run:3=/no/such/dir", "no episodes.csv"),
])
def test_bad_points_exit_2_with_one_line(spec, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        _load().main(["--eval", spec, "--out", str(tmp_path / "out")])
    assert err.value.code == 2
    assert message in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "out").exists()


def test_a_folder_without_the_step_s_policy_is_refused(tmp_path, capsys):
    only_raw = _episodes(tmp_path / "a", {"raw": [[True, False]]})
    with pytest.raises(SystemExit) as err:
        _load().main(["--eval", f"run:150={only_raw}", "--out", str(tmp_path / "out")])
    assert err.value.code == 2 and "no grounder rows" in capsys.readouterr().err
