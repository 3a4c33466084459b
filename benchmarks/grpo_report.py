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
  simulated, and served from the cache;
- ``grpo_table_*.md``: the evaluator's tables, copied.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from grounder.rollout import RolloutLog  # noqa: E402


def parse_runs(specs: list[str]) -> dict[str, Path]:
    """``label=path`` or ``path`` (labelled by its folder name) -> {label: path}."""
    runs: dict[str, Path] = {}
    for spec in specs:
        label, _, path = spec.rpartition("=")
        runs[label or Path(path).name] = Path(path)
    return runs


def training_curve(log: Path, window: int) -> pd.DataFrame:
    """Per step: candidate and baseline success, plus a rolling mean over ``window``."""
    df = pd.DataFrame(RolloutLog.read(log))
    if df.empty:
        raise SystemExit(f"no records in {log}")
    per = (df.groupby(["step", "role"]).success.mean().unstack("role")
           .rename(columns={"candidate": "commands", "baseline": "raw instruction"}))
    per = per.reset_index()
    for col in ("commands", "raw instruction"):
        if col in per:
            per[f"{col} (rolling {window})"] = per[col].rolling(window, min_periods=1).mean()
    return per


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", action="append", required=True,
                   help="output_dir of grounder.train, optionally label=DIR; repeatable")
    p.add_argument("--eval", default=None, help="output folder of grounder.evaluate")
    p.add_argument("--window", type=int, default=20, help="rolling-mean window (steps)")
    p.add_argument("--prefix", default="grpo", help="file-name prefix of the outputs")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    a = p.parse_args(argv)
    runs, out = parse_runs(a.run), Path(a.out)
    for run in runs.values():
        if not (run / "rollouts.jsonl").is_file():
            p.error(f"no rollouts.jsonl in {run}")
    out.mkdir(parents=True, exist_ok=True)
    pre = a.prefix

    curve = pd.concat([training_curve(run / "rollouts.jsonl", a.window).assign(run=label)
                       for label, run in runs.items()], ignore_index=True)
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

    parts = ["generation_s", "rollouts_s", "update_s", "total_s"]
    times = [pd.read_csv(run / "timings.csv").assign(run=label)
             for label, run in runs.items() if (run / "timings.csv").is_file()]
    if times:
        t = pd.concat(times, ignore_index=True)
        summary = (t.groupby("run")[parts].agg(["mean", "median", "sum"]).stack(0)
                   .reset_index(names=["run", "part"]))
        summary.to_csv(out / f"{pre}_step_time.csv", index=False)
        fig, ax = plt.subplots(figsize=(6, 3.5))
        sns.barplot(data=t.melt(id_vars="run", value_vars=parts[:3], var_name="part",
                                value_name="seconds"),
                    x="part", y="seconds", hue="run", errorbar="sd", ax=ax)
        ax.set(title="wall time per GRPO step")
        fig.tight_layout()
        fig.savefig(out / f"{pre}_step_time.png", dpi=120)
        plt.close(fig)
        print(summary.to_string(index=False))

    rows = []
    for label, run in runs.items():
        if (run / "rollout_accounting.json").is_file():
            acc = json.loads((run / "rollout_accounting.json").read_text())
            eng = acc.get("engine", {})
            rows.append({"run": label, "requested by groups": acc["requested"],
                         "shared by filter": acc["filtered"],
                         "sent to engine": eng.get("requested"), "cache hits": eng.get("hits"),
                         "simulated": acc["simulated"], "groups": acc["groups"]})
    if rows:
        pd.DataFrame(rows).to_csv(out / f"{pre}_rollouts.csv", index=False)
        print(pd.DataFrame(rows).to_string(index=False))

    if a.eval:
        for table in Path(a.eval).glob("table_*.md"):
            shutil.copy(table, out / f"{pre}_{table.name}")
            print(table.read_text())
    print(curve.groupby("run").tail(3).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
