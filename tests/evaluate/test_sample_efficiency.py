"""benchmarks/sample_efficiency.py: success against rollouts, one curve per method."""

from __future__ import annotations

import pandas as pd
import pytest


def test_points_are_seed_means_of_the_task_average(benchmark_script, eval_folder, tmp_path):
    se = benchmark_script("sample_efficiency")
    base = eval_folder("base", {"prior": [[False, True], [False, False]],
                                "raw": [[False, False], [False, False]]})
    later = eval_folder("later", {"grounder": [[True, True], [True, False]]})
    out = tmp_path / "out"
    assert se.main(["--point", f"grpo:0:prior={base}", "--point", f"grpo:900:grounder={later}",
                    "--point", f"gepa:0:raw={base}", "--out", str(out)]) == 0
    table = pd.read_csv(out / "sample_efficiency.csv")
    grpo = table[table.method == "grpo"].set_index("rollouts")
    # seed 0: 50 % on each task, seed 1: 0 %  ->  25 ± 35.4
    assert grpo.loc[0, "success_mean"] == pytest.approx(25.0)
    assert grpo.loc[0, "success_std"] == pytest.approx(35.355, abs=1e-3)
    assert grpo.loc[900, "success_mean"] == pytest.approx(75.0)
    assert grpo.loc[900, "per_seed"] == "100.0 / 50.0"
    assert table[table.method == "gepa"].success_mean.tolist() == [0.0]
    assert (out / "sample_efficiency.png").stat().st_size > 0
    assert (out / "sample_efficiency.md").is_file()


@pytest.mark.parametrize("spec, message", [
    ("grpo:0=/x", "expected METHOD:ROLLOUTS:POLICY=DIR"),
    ("grpo:many:prior={folder}", "ROLLOUTS must be a whole number"),
    ("grpo:0:prior=/no/such/dir", "no episodes.csv"),
    ("grpo:0:nope={folder}", "no 'nope' rows"),
])
def test_bad_points_exit_2_with_one_line(benchmark_script, eval_folder, tmp_path, capsys, spec,
                                         message):
    se = benchmark_script("sample_efficiency")
    folder = eval_folder("a", {"prior": [[True]]})
    with pytest.raises(SystemExit) as err:
        se.main(["--point", spec.format(folder=folder), "--out", str(tmp_path / "out")])
    assert err.value.code == 2
    assert message in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "out").exists()


def test_points_on_other_episodes_are_refused(benchmark_script, eval_folder, tmp_path, capsys):
    se = benchmark_script("sample_efficiency")
    two = eval_folder("two", {"prior": [[True, False]]})
    three = eval_folder("three", {"gepa": [[True, False, True]]})
    with pytest.raises(SystemExit) as err:
        se.main(["--point", f"grpo:0:prior={two}", "--point", f"gepa:900:gepa={three}",
                 "--out", str(tmp_path / "out")])
    assert err.value.code == 2
    assert "other episodes" in capsys.readouterr().err
