"""The evaluator: table shape, policy registry, bad input (one line, exit 2), a tiny run."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from grounder.evaluate import (
    CommandSource,
    EvalConfig,
    EvalInputError,
    available_policies,
    check_config,
    make_policy,
    parse_args,
    register_policy,
    resolve_starts,
    shipped_adapter,
    summarize,
)


def _episodes() -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = []
    for family, tasks in (("vl_think", ("color", "shape")), ("rl4vla", ("pepper",))):
        for task in tasks:
            for policy in ("raw", "prior", "oracle"):
                for seed in (0, 1, 2):
                    for ep in range(4):
                        rows.append({"family": family, "task": task, "policy": policy,
                                     "eval_seed": seed, "episode": ep,
                                     "success": bool(rng.random() < 0.5),
                                     "success_any": True, "contract": policy == "prior",
                                     "fallback": "tail" if policy == "prior" and ep else None})
    return pd.DataFrame(rows)


def test_table_shape():
    df = _episodes()
    summary = summarize(df)
    assert list(summary) == ["vl_think", "rl4vla"]
    t = summary["vl_think"]["table"]
    assert list(t.index) == ["color", "shape", "average"]
    assert list(t.columns) == ["raw", "prior", "oracle", "notes"]
    assert all(" ± " in c for c in t[["raw", "prior", "oracle"]].to_numpy().ravel())
    assert t.loc["color", "notes"] == "prior: fallbacks 9/12 (tail 9)"
    assert list(summary["rl4vla"]["table"].index) == ["pepper", "average"]
    # the average row = mean over tasks per seed, then mean over seeds
    per_seed = df[df.family == "vl_think"].groupby(["task", "policy", "eval_seed"]).success.mean()
    expect = per_seed.groupby(["policy", "eval_seed"]).mean().groupby("policy").mean() * 100
    got = summary["vl_think"]["numeric"].query("task == 'average'").set_index("policy")["mean"]
    assert np.allclose(got.sort_index(), expect.sort_index())
    anyt = summarize(df, "any_step")["vl_think"]["table"]
    assert anyt.loc["average", "raw"] == "100.0 ± 0.0"


def test_registry_and_starts():
    assert {"raw", "prior", "simple", "oracle"} <= set(available_policies())

    class Const(CommandSource):
        name = "const"

        def commands(self, specs, frames, seed):
            return ["go"] * len(specs)

    register_policy("const", lambda cfg: Const())
    assert make_policy("const", EvalConfig()).commands([1, 2], None, 0) == ["go", "go"]
    with pytest.raises(EvalInputError, match="unknown policy 'nope'"):
        make_policy("nope", EvalConfig())
    assert resolve_starts("auto") == {"vl_think": "grasped", "rl4vla": "pick"}
    assert resolve_starts("pick") == {"vl_think": "pick", "rl4vla": "pick"}
    assert resolve_starts("vl_think=pick")["vl_think"] == "pick"
    with pytest.raises(EvalInputError):
        resolve_starts("vl_think=fly")
    ok = check_config(EvalConfig(tasks="vl_think,pepper", checkpoint="tiny"))
    assert ok["tasks"][-1] == "pepper" and ok["seeds"] == [0, 1, 2]


BAD = [
    (["--tasks", "nope"], "unknown task 'nope'"),
    (["--policies", "raw,textgradd"], "unknown policy 'textgradd'"),
    (["--checkpoint", "/no/such/ckpt"], "no VLA checkpoint at /no/such/ckpt"),
    (["--seeds", "0,a"], "--seeds must be comma-separated integers"),
    (["--episodes", "0"], "--episodes must be >= 1"),
    (["--metric", "best"], "unknown metric 'best'"),
    (["--prior-rules", "mine"], "unknown prior rules 'mine'"),
    (["--policy-adapter", "/no/adapter"], "no policy adapter at /no/adapter"),
    (["--policy-model", "/no/model"], "no policy model at /no/model"),
    (["--workers", "gpu"], "--workers must be N, ray"),
    (["--vla", "nope"], "unknown VLA backend 'nope'"),
    (["--policies", "raw,truth:smell"], "unknown truth dimension 'smell'"),
    (["--workers", "0"], "--workers must be >= 1"),
    (["--bogus", "1"], "unrecognized arguments: --bogus 1"),
    (["--phrasing", "foo"], "invalid choice: 'foo'"),
    (["--phrasing", "train"], "invalid choice: 'train'"),  # training data's, not an eval's
]


@pytest.mark.parametrize(("args", "needle"), BAD)
def test_bad_input_exits_2_with_one_line(args, needle, tmp_path):
    out = tmp_path / "out"
    base = ["--checkpoint", "tiny"] if "--checkpoint" not in args else []
    proc = subprocess.run([sys.executable, "-m", "grounder.evaluate", *base, *args,
                           "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if "error:" in ln]
    assert len(errors) == 1 and needle in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr and not out.exists()


def test_heldout_phrasing_rewords_the_same_episodes(tmp_path):
    from grounder.envs.phrasing import phrase

    cfg, resolved = parse_args(["--checkpoint", "tiny", "--tasks", "public_info,pepper",
                                "--episodes", "3", "--phrasing", "heldout",
                                "--out", str(tmp_path / "out")])
    assert cfg.phrasing == "heldout" and resolved["tasks"] == ("public_info", "pepper")
    suite = EvalConfig(tasks="public_info,pepper", episodes=3)
    assert suite.phrasing == "suite"
    for task in resolved["tasks"]:
        a, b = suite.episode_specs(task, 1), cfg.episode_specs(task, 1)
        assert [s.seed for s in a] == [s.seed for s in b]
        assert [s.target for s in a] == [s.target for s in b]  # same scenes, other words
        assert [phrase(s, "heldout").instruction for s in a] == [s.instruction for s in b]
        assert all(x.instruction != y.instruction for x, y in zip(a, b))
        assert make_policy("raw", cfg).commands(b, None, 1) == [s.instruction for s in b]
        # the ground truth does not read the instruction
        oracle = make_policy("oracle", cfg)
        assert oracle.commands(a, None, 1) == oracle.commands(b, None, 1)
    with pytest.raises(EvalInputError, match="unknown phrasing 'foo'"):
        check_config(EvalConfig(checkpoint="tiny", phrasing="foo"))


def test_truth_policies_write_only_from_the_asked_dimensions_and_skip_the_rest():
    from grounder.envs import sample_spec
    from grounder.envs.language import truth_command

    specs = [sample_spec("laundry", i, "test", "grasped") for i in range(6)]
    colour = make_policy("truth:colour", EvalConfig()).commands(specs, None, 0)
    assert colour == [None] * 6  # every laundry icon is black: never another command
    place = make_policy("truth:place", EvalConfig()).commands(specs, None, 0)
    assert place == [truth_command(s, "place") for s in specs] and None not in place


def test_summary_counts_skipped_truth_episodes_in_the_notes():
    df = _episodes()
    df["command"] = "go"
    shape_rows = df[df.policy == "oracle"].assign(policy="truth:shape")
    shape_rows["success"] = shape_rows.success.astype(float)
    shape_rows.loc[shape_rows.task == "color", ["command", "success"]] = [None, np.nan]
    summary = summarize(pd.concat([df, shape_rows]))["vl_think"]
    t = summary["table"]
    assert t.loc["color", "truth:shape"] == "n/a"
    assert "truth:shape n/a 12/12" in t.loc["color", "notes"]
    # the average is over the tasks where the dimension ran: here the shape task alone
    assert t.loc["average", "truth:shape"] == t.loc["shape", "oracle"]


@pytest.mark.slow
def test_tiny_end_to_end(tmp_path):
    out = tmp_path / "eval"
    proc = subprocess.run(
        [sys.executable, "-m", "grounder.evaluate", "--tasks", "color,pepper",
         "--policies", "raw,prior,oracle", "--seeds", "0,1", "--episodes", "2",
         "--checkpoint", "tiny", "--max-steps", "4", "--workers", "2", "--out", str(out),
         "--policy-model", "tiny"],  # random-init: its fallbacks must reach the notes
        capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for fam in ("vl_think", "rl4vla"):
        t = pd.read_csv(out / f"table_{fam}.csv", index_col=0)
        assert list(t.columns) == ["raw", "prior", "oracle", "notes"]
        assert t.index[-1] == "average" and (out / f"table_{fam}.png").stat().st_size > 0
        assert "prior: fallbacks" in t.loc["average", "notes"]
    eps = pd.read_csv(out / "episodes.csv")
    assert len(eps) == 2 * 3 * 2 * 2 and (out / "rollouts.jsonl").exists()


@pytest.mark.slow
def test_one_episode_under_heldout_phrasing_records_it(tmp_path):
    import json

    from grounder.envs import sample_spec
    from grounder.envs.phrasing import phrase

    out = tmp_path / "eval"
    proc = subprocess.run(
        [sys.executable, "-m", "grounder.evaluate", "--tasks", "color", "--policies",
         "raw,oracle", "--seeds", "0", "--episodes", "1", "--checkpoint", "tiny",
         "--max-steps", "2", "--workers", "inline", "--phrasing", "heldout",
         "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    eps = pd.read_csv(out / "episodes.csv")
    assert set(eps.phrasing) == {"heldout"} and len(eps) == 2
    raw = eps[eps.policy == "raw"].command.iloc[0]
    assert raw == phrase(sample_spec("color", 0, "test", "grasped"), "heldout").instruction
    assert json.loads((out / "eval.json").read_text())["config"]["phrasing"] == "heldout"
    assert "heldout phrasing" in (out / "table_vl_think.md").read_text().splitlines()[0]


def test_grounder_without_an_adapter_takes_each_familys_shipped_one():
    from grounder.envs import sample_spec

    frames = np.zeros((2, 128, 128, 3), dtype=np.uint8)
    shipped = make_policy("grounder", EvalConfig())
    for task, family in (("color", "vl_think"), ("pepper", "rl4vla")):
        specs = [sample_spec(task, i, "test", "pick") for i in range(2)]
        commands = shipped.commands(specs, frames, 0)
        assert shipped.describe()["by_family"][family]["adapter"] == (
            f"grounder/policy/adapters/embedded_{family}")
        alone = make_policy("grounder", EvalConfig(policy_adapter=str(shipped_adapter(family))))
        assert commands == alone.commands(specs, frames, 0)
        assert shipped.fallbacks() == alone.fallbacks()
    assert set(shipped.describe()["by_family"]) == {"vl_think", "rl4vla"}
