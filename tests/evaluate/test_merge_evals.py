"""benchmarks/merge_evals.py: one table from policies evaluated in separate runs."""

from __future__ import annotations

import json

import pandas as pd
import pytest


def test_columns_come_from_their_folders_in_the_order_taken(benchmark_script, eval_folder,
                                                            tmp_path):
    merge_evals = benchmark_script("merge_evals")
    old = eval_folder("old", {"raw": [[False, True]], "prior": [[False, False]],
                              "oracle": [[True, True]]})
    new = eval_folder("new", {"prior": [[True, False]], "grounder": [[True, True]]})
    out = tmp_path / "out"
    assert merge_evals.main(["--take", f"raw={old}", "--take", f"prior,grounder={new}",
                             "--take", f"oracle={old}", "--out", str(out)]) == 0
    table = pd.read_csv(out / "table_vl_think.csv", index_col="task")
    assert list(table.columns[:4]) == ["raw", "prior", "grounder", "oracle"]
    # prior is the new folder's (50 %), not the old one's (0 %)
    assert str(table.loc["average", "prior"]) == "50.0"  # one seed: no spread to show
    assert str(table.loc["average", "grounder"]) == "100.0"
    assert (out / "table_vl_think.png").is_file()
    sources = json.loads((out / "merged.json").read_text())["sources"]
    assert [s["policies"] for s in sources] == [["raw"], ["prior", "grounder"], ["oracle"]]


def test_policies_on_other_episodes_are_refused(benchmark_script, eval_folder, tmp_path, capsys):
    merge_evals = benchmark_script("merge_evals")
    two = eval_folder("two", {"raw": [[True, False]]})
    three = eval_folder("three", {"prior": [[True, False, True]]})
    with pytest.raises(SystemExit) as err:
        merge_evals.main(["--take", f"raw={two}", "--take", f"prior={three}",
                          "--out", str(tmp_path / "out")])
    assert err.value.code == 2
    assert "evaluated on other episodes" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("spec, message", [
    ("/somewhere", "expected POLICY[,POLICY...]=DIR"),
    ("raw=/no/such/dir", "no episodes.csv"),
    ("nope={folder}", "no 'nope' rows"),
    ("raw,raw={folder}", "taken twice"),
])
def test_bad_takes_exit_2_with_one_line(benchmark_script, spec, message, eval_folder, tmp_path,
                                        capsys):
    merge_evals = benchmark_script("merge_evals")
    folder = eval_folder("a", {"raw": [[True]]})
    with pytest.raises(SystemExit) as err:
        merge_evals.main(["--take", spec.format(folder=folder), "--out",
                          str(tmp_path / "out")])
    assert err.value.code == 2
    assert message in capsys.readouterr().err.strip().splitlines()[-1]


def test_tables_of_different_phrasings_are_refused(benchmark_script, eval_folder, tmp_path,
                                                  capsys):
    merge_evals = benchmark_script("merge_evals")
    suite = eval_folder("suite", {"raw": [[True, False]]})  # no column: written before it
    heldout = eval_folder("heldout", {"prior": [[True, True]], "raw": [[False, False]]})
    eps = pd.read_csv(heldout / "episodes.csv")
    eps.assign(phrasing="heldout").to_csv(heldout / "episodes.csv", index=False)
    with pytest.raises(SystemExit) as err:
        merge_evals.main(["--take", f"raw={suite}", "--take", f"prior={heldout}",
                          "--out", str(tmp_path / "out")])
    assert err.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "evaluated under --phrasing heldout" in lines[0]
    assert "'raw' under --phrasing suite" in lines[0] and not (tmp_path / "out").exists()
    out = tmp_path / "same"
    assert merge_evals.main(["--take", f"raw={heldout}", "--take", f"prior={heldout}",
                             "--out", str(out)]) == 0
    assert json.loads((out / "merged.json").read_text())["phrasing"] == "heldout"
    assert "heldout phrasing" in (out / "table_vl_think.md").read_text().splitlines()[0]
    assert set(pd.read_csv(out / "episodes.csv").phrasing) == {"heldout"}


def test_family_keeps_one_familys_rows_of_a_folder_that_has_both(benchmark_script,
                                                                 eval_folder, tmp_path, capsys):
    merge_evals = benchmark_script("merge_evals")
    both = eval_folder("both", {"raw": [[True, False]]})
    eps = pd.read_csv(both / "episodes.csv")
    rl4vla = eps.assign(family="rl4vla", task="pepper")
    pd.concat([eps, rl4vla]).to_csv(both / "episodes.csv", index=False)
    one = eval_folder("one", {"prior": [[True, True]]})
    eps = pd.read_csv(one / "episodes.csv")
    eps[eps.task == "arrow"].assign(family="rl4vla", task="pepper").to_csv(
        one / "episodes.csv", index=False)
    with pytest.raises(SystemExit) as err:  # without it the episode sets differ
        merge_evals.main(["--take", f"raw={both}", "--take", f"prior={one}",
                          "--out", str(tmp_path / "all")])
    assert err.value.code == 2 and "evaluated on other episodes" in capsys.readouterr().err
    out = tmp_path / "out"
    assert merge_evals.main(["--take", f"raw={both}", "--take", f"prior={one}",
                             "--family", "rl4vla", "--out", str(out)]) == 0
    merged = pd.read_csv(out / "episodes.csv")
    assert set(merged.family) == {"rl4vla"} and set(merged.policy) == {"raw", "prior"}
    assert not (out / "table_vl_think.csv").exists()
    table = pd.read_csv(out / "table_rl4vla.csv", index_col="task")
    assert str(table.loc["average", "prior"]) == "100.0"
    assert json.loads((out / "merged.json").read_text())["family"] == "rl4vla"
