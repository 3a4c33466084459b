"""Held-out success against rollouts spent, for GRPO and the language-space baselines.

    python benchmarks/sample_efficiency.py \\
        --point grpo:0:prior=benchmarks/results/grpo_v3/eval_suite \\
        --point grpo:900:grounder=benchmarks/results/grpo_v3/eval_suite_step100 \\
        --point grpo:2700:grounder=benchmarks/results/grpo_v3/eval_suite \\
        --point textgrad:0:raw=benchmarks/results/grpo_v3/eval_suite \\
        --point textgrad:900:textgrad=benchmarks/results/language_baselines_v3/eval \\
        --out benchmarks/results/sample_efficiency

Each ``--point METHOD:ROLLOUTS:POLICY=DIR`` is one point of one method's curve: the
``POLICY`` rows of the evaluator folder ``DIR`` (``episodes.csv`` of ``grounder.evaluate``
or ``benchmarks/merge_evals.py``), reached after ``ROLLOUTS`` training rollouts requested
(GRPO: steps x (generations + baseline rollouts); TextGrad / GEPA: their
``--budget-episodes``, every rollout requested counted as GRPO's are). A method's start is
its point at 0 rollouts: GRPO starts from its prior, TextGrad and GEPA from the
benchmark's instruction (``raw``). Every point must be measured on the same episodes
(task, evaluation seed, episode), so that the curves compare commands, not episodes.

Writes ``sample_efficiency.csv`` (one row per point: success mean and std over
evaluation seeds, each seed's success, the source), ``sample_efficiency.md`` and
``sample_efficiency.png`` (success against rollouts, one line per method, the seed std
as a band), and prints the table.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from grounder.args import exit_with_error, parse_config, repeated
from grounder.evaluate import episode_set, policy_rows, summarize

PROG = "python benchmarks/sample_efficiency.py"


@dataclass
class Config:
    """Arguments of ``python benchmarks/sample_efficiency.py`` (``--point`` repeats)."""

    point: list[str] = repeated("one point of a method's curve; repeatable",
                                "METHOD:ROLLOUTS:POLICY=DIR")
    out: str = field(default="benchmarks/results/sample_efficiency",
                     metadata={"help": "folder of the table and the figure"})


def parse_point(spec: str) -> tuple[str, int, str, Path]:
    """``METHOD:ROLLOUTS:POLICY=DIR`` -> its parts; ValueError with a one-line reason."""
    head, sep, folder = spec.partition("=")
    parts = head.split(":")
    if not sep or len(parts) != 3 or not all(parts) or not folder:
        raise ValueError(f"--point {spec!r}: expected METHOD:ROLLOUTS:POLICY=DIR")
    method, rollouts, policy = parts
    if not rollouts.isdigit():
        raise ValueError(f"--point {spec!r}: ROLLOUTS must be a whole number, not "
                         f"{rollouts!r}")
    if not (Path(folder) / "episodes.csv").is_file():
        raise ValueError(f"--point {spec!r}: no episodes.csv in {folder}")
    return method, int(rollouts), policy, Path(folder)


def measure(points: list[tuple[str, int, str, Path]]) -> pd.DataFrame:
    """One row per point (success %, mean and std over evaluation seeds of the task
    average); ValueError when a policy is missing from its folder or a point was
    measured on other episodes than the first."""
    rows, first = [], None
    for method, rollouts, policy, folder in points:
        mine = policy_rows(pd.read_csv(folder / "episodes.csv"), policy,
                           folder / "episodes.csv")
        keys = episode_set(mine)
        if first is None:
            first = keys
        elif keys != first:
            raise ValueError(f"{method}:{rollouts}:{policy} in {folder} was evaluated on "
                             "other episodes than the first point")
        # Per seed: the mean over tasks of the evaluator's per-task success.
        per_task = pd.concat([s["per_seed"] for s in summarize(mine).values()])
        per_seed = per_task.groupby("eval_seed")["success"].mean()
        rows.append({"method": method, "rollouts": rollouts, "policy": policy,
                     "success_mean": per_seed.mean(), "success_std": per_seed.std(ddof=1),
                     "per_seed": " / ".join(f"{v:.1f}" for v in per_seed),
                     "episodes": len(mine), "source": str(folder)})
    return pd.DataFrame(rows).sort_values(["method", "rollouts"], ignore_index=True)


def plot(table: pd.DataFrame, path: Path) -> None:
    """Success against rollouts, one line per method, the seed std as a band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    sns.set_theme(style="whitegrid")
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    palette = dict(zip(table.method.unique(), sns.color_palette(n_colors=table.method.nunique())))
    for method, rows in table.groupby("method", sort=False):
        ax.fill_between(rows.rollouts, rows.success_mean - rows.success_std,
                        rows.success_mean + rows.success_std, alpha=0.2,
                        color=palette[method])
    sns.lineplot(data=table, x="rollouts", y="success_mean", hue="method", marker="o",
                 palette=palette, ax=ax)
    ax.set(xlabel="training rollouts requested", ylabel="held-out success % (mean over seeds)",
           title="Sample efficiency")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    a = parse_config(Config, argv, PROG, __doc__)
    try:
        table = measure([parse_point(s) for s in a.point])
    except ValueError as err:  # one line alone, exit 2
        exit_with_error(PROG, str(err))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "sample_efficiency.csv", index=False)
    shown = table.drop(columns="source").round(1)
    (out / "sample_efficiency.md").write_text(shown.to_markdown(index=False) + "\n")
    plot(table, out / "sample_efficiency.png")
    print(shown.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
