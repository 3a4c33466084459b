"""benchmarks/grpo_heldout.py: held-out success by GRPO step, from evaluator folders."""

from __future__ import annotations

import pandas as pd
import pytest


def test_points_are_per_seed_means_and_the_figure_is_written(benchmark_script, eval_folder,
                                                             tmp_path):
    heldout = benchmark_script("grpo_heldout")
    folder = eval_folder("a", {"raw": [[False, False]], "prior": [[True, False]],
                               "grounder": [[True, True]]})
    out = tmp_path / "out"
    assert heldout.main(["--eval", f"run:0={folder}", "--eval", f"run:300={folder}",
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
def test_bad_points_exit_2_with_one_line(benchmark_script, spec, message, tmp_path, capsys):
    heldout = benchmark_script("grpo_heldout")
    with pytest.raises(SystemExit) as err:
        heldout.main(["--eval", spec, "--out", str(tmp_path / "out")])
    assert err.value.code == 2
    assert message in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "out").exists()


def test_a_folder_without_the_step_s_policy_is_refused(benchmark_script, eval_folder, tmp_path,
                                                       capsys):
    heldout = benchmark_script("grpo_heldout")
    only_raw = eval_folder("a", {"raw": [[True, False]]})
    with pytest.raises(SystemExit) as err:
        heldout.main(["--eval", f"run:150={only_raw}", "--out", str(tmp_path / "out")])
    assert err.value.code == 2 and "no grounder rows" in capsys.readouterr().err
