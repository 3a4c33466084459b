"""The optimiser CLI (bad input: one line, exit 2, nothing written), its outputs, and the
evaluator's textgrad / gepa policies reading them."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest
from baseline_fakes import FakeRun, ScriptedLM

from grounder.baselines.optimize import OptimizeConfig, check_config, parse_args, run_optimization
from grounder.baselines.policy import BaselineFileError, check_baseline_commands, commands_path
from grounder.evaluate import EvalConfig, EvalInputError, make_policy
from grounder.evaluate import check_config as check_eval

BAD = [
    (["--method", "dspy"], "invalid choice"),
    (["--tasks", "colr"], "unknown task 'colr'"),
    (["--granularity", "word"], "unknown granularity 'word'"),
    (["--budget-episodes", "0"], "--budget-episodes must be >= 1"),
    (["--budget-episodes", "3"], "cannot even score the starting command"),
    (["--split", "test"], "only --granularity episode may optimise on --split test"),
    (["--rollouts-per-episode", "2"], "set --vla-temperature > 0"),
    (["--reflection-lm", "openai:localhost"], "use openai:URL:MODEL"),
    (["--reflection-lm", "./no/such/model"], "no model at ./no/such/model"),
    (["--reflection-lm", "someone/not-cached-model-xyz"], "local Hugging Face cache"),
    (["--workers", "many"], "--workers must be"),
    (["--checkpoint", "/no/such/ckpt"], "no VLA checkpoint"),
]


@pytest.mark.parametrize(("args", "needle"), BAD)
def test_bad_input_is_one_line_exit_2_nothing_written(args, needle, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        parse_args(["--tasks", "color", *args, "--out", str(out)] if "--tasks" not in args
                   else [*args, "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert needle in err[-1] and err[-1].startswith("python -m grounder.baselines.optimize")
    assert not out.exists()


def test_cli_subprocess_exit_2_writes_nothing(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "grounder.baselines.optimize", "--tasks",
                           "vl_think", "--budget-episodes", "27", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "28 rollouts" in proc.stderr.strip().splitlines()[-1]  # 7 tasks x 4 val episodes
    assert not out.exists() and not (tmp_path / "logs").exists()


def _optimise(tmp_path, method, marker, reply, granularity="template", tasks="color,pepper"):
    cfg = OptimizeConfig(method=method, tasks=tasks, budget_episodes=30,
                         granularity=granularity, reflection_lm="tiny", out=str(tmp_path),
                         episodes=3, val_episodes=2, minibatch=2, checkpoint="tiny")
    resolved = check_config(cfg)
    return run_optimization(cfg, resolved, lm=ScriptedLM([reply], marker), run=FakeRun("red"))


@pytest.mark.parametrize(("method", "marker", "reply"), [
    ("textgrad", "IMPROVED_VARIABLE",
     "<IMPROVED_VARIABLE>put the {object} on the red {target}</IMPROVED_VARIABLE>"),
    ("gepa", "```", "```\nput the {object} on the red {target}\n```"),
])
def test_outputs_and_the_evaluator_policy(tmp_path, method, marker, reply):
    out = _optimise(tmp_path, method, marker, reply)
    doc = json.loads(commands_path(tmp_path, method).read_text())
    assert doc["method"] == method and doc["granularity"] == "template"
    assert set(doc["commands"]) == {"color", "pepper"}
    assert doc["episodes_used"] <= doc["budget_episodes"] == 30
    assert sum(c["episodes_used"] for c in doc["commands"].values()) == doc["episodes_used"]
    for c in doc["commands"].values():
        assert c["success"] == 1.0 and c["text"] == "put the {object} on the red {target}"
    hist = pd.read_csv(tmp_path / f"{method}_history.csv")
    assert {"key", "phase", "score", "episodes_used", "best_val_so_far"} <= set(hist.columns)
    assert hist.episodes_used.max() == doc["episodes_used"]
    assert (tmp_path / f"{method}_history.png").stat().st_size > 1000
    assert len(out["results"]) == 2
    # the evaluator reads the file and renders one command per evaluation episode
    cfg = EvalConfig(tasks="color,pepper", policies=f"raw,{method}", seeds="0", episodes=3,
                     checkpoint="tiny", baselines_dir=str(tmp_path))
    check_eval(cfg)
    from grounder.envs import sample_spec

    specs = [sample_spec("pepper", 10_000 * 0 + i, "test", "pick") for i in range(3)]
    policy = make_policy(method, cfg)
    assert policy.commands(specs, None, 0) == [
        f"put the {s.source.name} on the red {s.target.name}" for s in specs]
    assert policy.describe()["granularity"] == "template"
    # a task without a command is one clear line
    partial = tmp_path / "partial"
    partial.mkdir()
    commands_path(partial, method).write_text(
        json.dumps({**doc, "commands": {"pepper": doc["commands"]["pepper"]}}))
    with pytest.raises(EvalInputError, match="no command for 'color'"):
        check_eval(EvalConfig(tasks="color", policies=method, seeds="0", episodes=1,
                              checkpoint="tiny", baselines_dir=str(partial)))


def test_instruction_granularity_is_checked_per_instruction(tmp_path):
    _optimise(tmp_path, "gepa", "```", "```\nput the carrot on the red board\n```",
              granularity="instruction", tasks="arrow")
    from grounder.envs import sample_spec

    specs = [sample_spec("arrow", i, "test", "grasped") for i in range(6)]
    doc = check_baseline_commands(tmp_path, "gepa", specs)  # arrow has 4 instructions
    assert len(doc["commands"]) == 4
    with pytest.raises(BaselineFileError, match="no command for 'color|"):
        check_baseline_commands(tmp_path, "gepa", [sample_spec("color", 0, "test", "grasped")])


def test_evaluator_missing_commands_is_one_line_exit_2(tmp_path):
    with pytest.raises(EvalInputError, match="needs --baselines-dir"):
        check_eval(EvalConfig(tasks="color", policies="raw,textgrad", checkpoint="tiny"))
    with pytest.raises(EvalInputError, match="no gepa commands at"):
        check_eval(EvalConfig(tasks="color", policies="gepa", checkpoint="tiny",
                              baselines_dir=str(tmp_path)))
    out = tmp_path / "eval"
    proc = subprocess.run([sys.executable, "-m", "grounder.evaluate", "--tasks", "color",
                           "--policies", "raw,gepa", "--baselines-dir", str(tmp_path / "none"),
                           "--checkpoint", "tiny", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "no gepa commands at" in proc.stderr.strip().splitlines()[-1]
    assert not out.exists()


@pytest.mark.slow
def test_cli_then_evaluator_on_the_simulator(tmp_path):
    """End to end: optimise with the real simulator and the tiny grounder, then evaluate."""
    base = tmp_path / "baselines"
    common = ["--checkpoint", "tiny", "--workers", "inline:1", "--max-steps", "5"]
    proc = subprocess.run(
        [sys.executable, "-m", "grounder.baselines.optimize", "--method", "gepa", "--tasks",
         "color", "--budget-episodes", "4", "--episodes", "2", "--val-episodes", "1",
         "--minibatch", "1", "--reflection-lm", "tiny", "--lm-max-new-tokens", "24",
         *common, "--out", str(base)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(commands_path(base, "gepa").read_text())
    assert doc["episodes_used"] <= 4 and doc["simulated_episodes"] <= doc["episodes_used"]
    assert (base / "gepa_history.png").is_file() and (base / "gepa_rollouts.jsonl").is_file()
    out = tmp_path / "eval"
    proc = subprocess.run(
        [sys.executable, "-m", "grounder.evaluate", "--tasks", "color", "--policies",
         "raw,gepa", "--seeds", "0", "--episodes", "2", "--baselines-dir", str(base),
         *common, "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    episodes = pd.read_csv(out / "episodes.csv")
    assert set(episodes.policy) == {"raw", "gepa"} and len(episodes) == 4
    text = doc["commands"]["color"]["text"]
    gepa_cmds = episodes[episodes.policy == "gepa"].command.tolist()
    from grounder.envs import sample_spec

    assert gepa_cmds == [text.format(target=sample_spec("color", i, "test", "grasped").target.name,
                                     object="carrot") for i in range(2)]
