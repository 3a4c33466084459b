"""benchmarks/heldout_retention.py, wording_factors.py and wording_factors_compare.py: where a policy's
gain survives held-out phrasings, and which part of the wording breaks it."""

from __future__ import annotations

import pandas as pd
import pytest

from grounder.envs import sample_spec
from grounder.envs.language import oracle_command
from grounder.envs.phrasing import INSTRUCTION_TEMPLATES, TARGET_NOUNS, phrase

SEED = 10_000  # the evaluator's first episode of evaluation seed 1


def _folder(tmp_path, name: str, phrasing: str, right: dict[str, list[bool]]):
    """An evaluator folder on arrow and shape: ``raw`` sends the instruction under
    ``phrasing`` and fails; ``grounder`` names the target where ``right`` says so (and a
    distractor board elsewhere) and succeeds exactly then."""
    rows = []
    for task, oks in right.items():
        for i, ok in enumerate(oks):
            spec = sample_spec(task, SEED + i, "test", "grasped")
            wrong = oracle_command(spec.with_target(spec.distractors[0]))
            base = {"family": "vl_think", "task": task, "start": "grasped", "eval_seed": 1,
                    "episode": spec.seed, "phrasing": phrasing}
            rows.append({**base, "policy": "raw", "success": False,
                         "command": phrase(spec, phrasing).instruction})
            rows.append({**base, "policy": "grounder", "success": ok,
                         "command": oracle_command(spec) if ok else wrong})
    folder = tmp_path / name
    folder.mkdir()
    pd.DataFrame(rows).to_csv(folder / "episodes.csv", index=False)
    return folder


def test_retention_and_target_naming_per_group(benchmark_script, tmp_path):
    hr = benchmark_script("heldout_retention")
    suite = _folder(tmp_path, "suite", "suite", {"arrow": [True] * 4, "shape": [True] * 4})
    heldout = _folder(tmp_path, "heldout", "heldout",
                      {"arrow": [True, True, False, False], "shape": [True] * 4})
    out = tmp_path / "out"
    assert hr.main(["--suite", str(suite), "--heldout", str(heldout), "--out", str(out)]) == 0
    table = pd.read_csv(out / "heldout_retention.csv").set_index("group")
    assert table.loc["arrow", "retention"] == pytest.approx(0.5)
    assert table.loc["shape", "retention"] == pytest.approx(1.0)
    assert table.loc["all", "retention"] == pytest.approx(0.75)
    # names_target reads the commands: the distractor's command names another board
    assert table.loc["arrow", "suite_names_target"] == 100
    assert table.loc["arrow", "heldout_names_target"] == 50
    episodes = pd.read_csv(out / "heldout_retention_episodes.csv")
    assert set(episodes.kind) <= set(hr.KINDS)
    assert (out / "heldout_retention.png").stat().st_size > 0


@pytest.mark.parametrize("vocabulary, name, term, kind", [
    ("color", "red", "cherry red", "known word"),
    ("laundry", "hand wash", "hand wash only", "known word"),
    ("shape", "diamond", "lozenge", "new words"),
    # 'bleach' is also the name of another concept: it does not single out do-not-bleach
    ("laundry", "do not bleach", "never bleach", "new words"),
])
def test_known_words_single_out_the_concept(benchmark_script, vocabulary, name, term, kind):
    hr = benchmark_script("heldout_retention")
    assert bool(hr._words(term) & hr.known_words(vocabulary, name)) == (kind == "known word")


def test_another_phrasing_or_missing_folder_exits_2_with_one_line(benchmark_script, tmp_path,
                                                                 capsys):
    hr = benchmark_script("heldout_retention")
    suite = _folder(tmp_path, "suite", "suite", {"arrow": [True, False]})
    # a "held-out" folder that was run under the suite's phrasing
    wrong = _folder(tmp_path, "wrong", "suite", {"arrow": [True, False]})
    for heldout, message in ((wrong, "the held-out instruction is"),
                             (tmp_path / "none", "no episodes.csv")):
        with pytest.raises(SystemExit) as err:
            hr.main(["--suite", str(suite), "--heldout", str(heldout),
                     "--out", str(tmp_path / "out")])
        assert err.value.code == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and message in lines[0]
    assert not (tmp_path / "out").exists()


def test_wording_cells_take_each_part_from_its_split(benchmark_script):
    wf = benchmark_script("wording_factors")
    spec = sample_spec("traffic", SEED, "test", "grasped")
    train = wf.parts(spec, "train", "train", "train")
    for k, part in enumerate(wf.PARTS):
        cell = ["train"] * 3
        cell[k] = "heldout"
        changed = wf.parts(spec, *cell)
        # the held-out part is another text, the other two are the train cell's own
        assert changed[k] != train[k] and [changed[j] for j in range(3) if j != k] == [
            train[j] for j in range(3) if j != k], part
    template, noun, term = wf.parts(spec, "heldout", "heldout", "heldout")
    assert template in INSTRUCTION_TEMPLATES["heldout"]
    assert noun in TARGET_NOUNS["heldout"]["traffic"]
    assert term != spec.target.name
    assert wf.wording(spec, "suite", "suite", "suite") == spec.instruction
    assert wf.wording(spec, "train", "train", "train") == train[0].format(
        object="the carrot", target=train[1].format(c=train[2]))


def test_effects_compare_held_out_with_train_parts(benchmark_script):
    wf = benchmark_script("wording_factors")
    rows = [{"policy": "p", "template": t, "noun": n, "term": m, "task": "arrow",
             # only a held-out term hurts
             "names_target": 0.2 if m == "heldout" else 0.9}
            for t in wf.SPLITS for n in wf.SPLITS for m in wf.SPLITS]
    eff = wf.effects(pd.DataFrame(rows)).set_index("part")
    assert eff.loc["term", "heldout_minus_train"] == pytest.approx(-0.7)
    assert eff.loc["template", "heldout_minus_train"] == pytest.approx(0.0)
    assert eff.loc["noun", "heldout_minus_train"] == pytest.approx(0.0)


@pytest.mark.parametrize("argv, message", [
    (["--policies", "nope"], "unknown policy 'nope'"),
    (["--tasks", "pepper"], "VL-Think tasks only"),
    (["--seeds", "x"], "--seeds must be comma-separated integers"),
    (["--episodes", "0"], "--episodes must be >= 1"),
    (["--policy_model", "./no/such/model"], "no policy model at ./no/such/model"),
])
def test_wording_factors_bad_input_exits_2_with_one_line(benchmark_script, tmp_path, capsys,
                                                        argv, message):
    wf = benchmark_script("wording_factors")
    with pytest.raises(SystemExit) as err:
        wf.main([*argv, "--out", str(tmp_path / "out")])
    assert err.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert not (tmp_path / "out").exists()


def _wording_rows(policy: str, hit: float) -> pd.DataFrame:
    import itertools

    rows = []
    for cell in itertools.product(("suite", "train", "heldout"), repeat=3):
        for episode in range(4):
            rows.append({"policy": policy, "task": "color", "eval_seed": 0, "episode": episode,
                         **dict(zip(("template", "noun", "term"), cell)),
                         "names_target": episode < 4 * (hit if cell[2] != "heldout" else 0.5)})
    return pd.DataFrame(rows)


def test_wording_factors_compare_puts_runs_side_by_side(benchmark_script, tmp_path):
    benchmark_script("wording_factors")
    cmp = benchmark_script("wording_factors_compare")
    for label, hit in (("a", 1.0), ("b", 0.75)):
        (tmp_path / label).mkdir()
        _wording_rows("prior", hit).to_csv(tmp_path / label / "wording_factors.csv", index=False)
    assert cmp.main(["--run", f"a={tmp_path / 'a'}", "--run", f"b={tmp_path / 'b'}",
                     "--out", str(tmp_path / "out")]) == 0
    table = pd.read_csv(tmp_path / "out" / "compare.csv").set_index("label")
    assert list(table.index) == ["a", "b"]
    assert table.loc["a", "all_suite"] == 100.0 and table.loc["b", "all_suite"] == 75.0
    assert table.loc["a", "all_heldout"] == table.loc["b", "all_heldout"] == 50.0
    assert table.loc["a", "effect_term"] == -50.0 and table.loc["b", "effect_term"] == -25.0
    assert table.loc["a", "effect_template"] == 0.0
    assert (tmp_path / "out" / "compare.png").is_file()


@pytest.mark.parametrize("runs, message", [
    (["nolabel"], "--run wants LABEL=DIR"),
    (["a=/no/such/dir"], "no wording_factors.csv in /no/such/dir"),
    (["a=A", "b=B"], "the runs cover other episodes or cells"),
])
def test_wording_factors_compare_bad_input_exits_2(benchmark_script, tmp_path, capsys, runs,
                                                   message):
    benchmark_script("wording_factors")
    cmp = benchmark_script("wording_factors_compare")
    for folder, rows in (("A", _wording_rows("prior", 1.0)),
                         ("B", _wording_rows("prior", 1.0).query("episode < 2"))):
        (tmp_path / folder).mkdir()
        rows.to_csv(tmp_path / folder / "wording_factors.csv", index=False)
    argv = [x for r in runs for x in ("--run", r.replace("=A", f"={tmp_path / 'A'}")
                                      .replace("=B", f"={tmp_path / 'B'}"))]
    with pytest.raises(SystemExit) as err:
        cmp.main([*argv, "--out", str(tmp_path / "out")])
    assert err.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert not (tmp_path / "out").exists()
