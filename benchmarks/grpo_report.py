"""Figures of GRPO runs: training curve, wall time per step, rollouts requested vs run.

    python benchmarks/grpo_report.py --run runs/grpo_embedded [--eval runs/eval_grpo]
    python benchmarks/grpo_report.py --run plain=runs/grpo_embedded \
        --run aliasing=runs/grpo_aliasing --prefix grpo_aliasing   # side by side

Reads what ``python -m grounder.train`` wrote under each ``--run`` (``rollouts.jsonl``,
``timings.csv``, ``rollout_accounting.json``; ``label=path`` names a run) and, with
``--eval``, the evaluator's ``table_*.md``; writes under ``--out`` (default
``benchmarks/results``), every file prefixed by ``--prefix`` (default ``grpo``):

- ``grpo_curve.csv`` / ``.png``: per training step, the success rate of the sampled
  commands and of the raw-instruction baseline on the same episodes (rolling mean);
- ``grpo_step_time.csv`` / ``.png``: seconds per step split into generation / rollouts /
  update (mean, median over steps);
- ``grpo_rollouts.csv``: rollouts requested by the groups, shared by a candidate filter,
  simulated (counted from the log; ``--max-step`` cuts every run at one step), candidate
  success;
- ``grpo_position.csv``: candidate success by what the command says about the target's
  position (right / wrong / not named, read by ``prior_commands.grounding_check``), for
  each third of the steps: whether naming the position pays, and whether
  GRPO moves the mix toward it;
- ``grpo_grounding.csv``: candidate success by colour x position (each right / wrong /
  none): which grounding word the VLA acts on;
- ``grpo_think.csv`` (thinking runs): candidate share and success by whether the
  ``<think>`` block's ``target:`` line gives the target's true place (``think_place``:
  right / wrong / none) x whether the command names a place, per third of the steps:
  whether GRPO improves the reading or only how often the reading is used;
- ``grpo_think_errors.csv`` (thinking runs): where the wrong readings went wrong (the
  target's board, the listing, or the copy of the listing's place), per third, with the
  share of groups whose candidates disagree on the place;
- ``grpo_table_*.md``: the evaluator's tables, copied;
- ``grpo_eval_position.csv`` (with ``--eval``): the evaluated commands' success by the
  target position they name (right / wrong / none), per policy: how much of the
  grounder's gain over the prior is naming the place more often, and how often it is
  the right place;
- ``grpo_eval_per_seed.csv`` (with ``--eval``): success per policy and evaluation seed,
  with each policy's difference from the prior on the same seed's episodes.
"""

from __future__ import annotations

import json
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd
import seaborn as sns

from diagnostics.grpo import (
    STEP_PARTS,
    candidate_tables,
    eval_outcomes,
    read_log,
    rollout_accounting,
    step_time_summary,
    training_curve,
)
from grounder.args import arg, exit_with_error, parse_config, repeated

PROG = "python benchmarks/grpo_report.py"
ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Config:
    """Arguments of ``python benchmarks/grpo_report.py`` (each field is a flag; ``--run``
    repeats)."""

    run: list[str] = repeated("output_dir of grounder.train, optionally label=DIR; repeatable")
    eval: str | None = arg(None, "output folder of grounder.evaluate")
    window: int = arg(20, "rolling-mean window (steps)")
    prefix: str = arg("grpo", "file-name prefix of the outputs")
    max_step: int | None = arg(None, "only steps <= this (compare runs cut at the same step)")
    out: str = arg(str(ROOT / "benchmarks" / "results"), "folder of the tables and figures")


def parse_runs(specs: list[str]) -> dict[str, Path]:
    """``label=path`` or ``path`` (labelled by its folder name) -> {label: path}."""
    runs: dict[str, Path] = {}
    for spec in specs:
        label, _, path = spec.rpartition("=")
        runs[label or Path(path).name] = Path(path)
    return runs


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    a = parse_config(Config, argv, PROG, __doc__)
    runs, out = parse_runs(a.run), Path(a.out)
    for run in runs.values():
        if not (run / "rollouts.jsonl").is_file():
            exit_with_error(PROG, f"no rollouts.jsonl in {run}")
    out.mkdir(parents=True, exist_ok=True)
    pre = a.prefix

    def write(table: pd.DataFrame, name: str) -> None:
        table.to_csv(out / f"{pre}_{name}.csv", index=False)
        print(table.to_string(index=False))

    try:
        logs = {label: read_log(run / "rollouts.jsonl", a.max_step)
                for label, run in runs.items()}
    except ValueError as err:
        exit_with_error(PROG, str(err))
    curve = pd.concat([training_curve(df, a.window).assign(run=label)
                       for label, df in logs.items()], ignore_index=True)
    curve.to_csv(out / f"{pre}_curve.csv", index=False)
    long = curve.melt(id_vars=["step", "run"], value_vars=[c for c in curve if "rolling" in c],
                      var_name="series", value_name="success").dropna()
    fig, ax = plt.subplots(figsize=(7, 4))
    sns.lineplot(data=long, x="step", y="success", hue="series",
                 style="run" if len(runs) > 1 else None, ax=ax)
    ax.set(ylim=(0, 1), ylabel="training-episode success",
           title="GRPO on the embedded world: sampled commands vs the raw instruction")
    fig.tight_layout()
    fig.savefig(out / f"{pre}_curve.png", dpi=120)
    plt.close(fig)

    times = [pd.read_csv(run / "timings.csv").assign(run=label)
             for label, run in runs.items() if (run / "timings.csv").is_file()]
    if a.max_step is not None:
        times = [t[t.step <= a.max_step] for t in times]
    if times:
        t = pd.concat(times, ignore_index=True)
        write(step_time_summary(t), "step_time")
        fig, ax = plt.subplots(figsize=(6, 3.5))
        sns.barplot(data=t.melt(id_vars="run", value_vars=list(STEP_PARTS[:3]), var_name="part",
                                value_name="seconds"),
                    x="part", y="seconds", hue="run", errorbar="sd", ax=ax)
        ax.set(title="wall time per GRPO step")
        fig.tight_layout()
        fig.savefig(out / f"{pre}_step_time.png", dpi=120)
        plt.close(fig)

    rows = []
    for label, run in runs.items():
        row = {"run": label, **rollout_accounting(logs[label])}
        acc_file = run / "rollout_accounting.json"
        if a.max_step is None and acc_file.is_file():  # the trainer's own count, to compare
            acc = json.loads(acc_file.read_text())
            row.update({"trainer: simulated": acc["simulated"],
                        "engine: cache hits": acc.get("engine", {}).get("hits")})
        rows.append(row)
    write(pd.DataFrame(rows), "rollouts")

    for name, table in candidate_tables(logs).items():
        write(table, name)

    if a.eval:
        for table in Path(a.eval).glob("table_*.md"):
            shutil.copy(table, out / f"{pre}_{table.name}")
            print(table.read_text())
        if (Path(a.eval) / "episodes.csv").is_file():  # older evaluations wrote none
            eval_position, per_seed = eval_outcomes(Path(a.eval))
            write(eval_position, "eval_position")
            write(per_seed, "eval_per_seed")
    print(curve.groupby("run").tail(3).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
