"""Scripted-expert success per task (the upper bound of every table).

    python benchmarks/expert_success.py --tasks vl_think,rl4vla --seeds 100 --workers 2

Writes ``expert_success.csv`` (one row per episode) and ``expert_success_summary.csv`` +
``expert_success.png`` (success % per task) under ``--out``.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from grounder.args import arg, parse_config

PROG = "python benchmarks/expert_success.py"


@dataclass
class Config:
    """Arguments of ``python benchmarks/expert_success.py`` (each field is a flag)."""

    tasks: str = arg("vl_think,rl4vla", "comma-separated tasks and/or groups")
    seeds: int = arg(100, "episodes per task: episode seeds 0 .. seeds-1")
    split: str = arg("train", "episode split: train or test (held out)")
    start: str = arg("pick", "episode start: pick or grasped")
    workers: int = arg(2, "simulator worker processes")
    chunk: int = arg(25, "episodes per worker job")
    out: str = arg("benchmarks/results", "folder of expert_success.csv, "
                   "expert_success_summary.csv and expert_success.png")


def _run_task(args: tuple[str, list[int], str, str]) -> list[dict]:
    task, seeds, split, start = args
    import torch

    torch.set_num_threads(1)
    from grounder.envs import make_env, sample_spec
    from grounder.envs.expert import run_expert

    env = make_env(task, split=split, start=start)
    rows = []
    for seed in seeds:
        spec = sample_spec(task, seed, split, start)
        t0 = time.perf_counter()
        r = run_expert(env, spec=spec)
        rows.append({
            "task": task, "seed": seed, "split": split, "start": start,
            "success": r["success"], "success_any": r["success_any"],
            "grasped_any": r["grasped_any"], "steps": r["steps"],
            "seconds": time.perf_counter() - t0, "target_position": spec.target_position,
            "instruction": spec.instruction,
        })
    env.close()
    return rows


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_config(Config, argv, PROG, __doc__)
    from grounder.envs import resolve_tasks

    tasks = resolve_tasks(a.tasks)
    jobs = [(t, list(range(s, min(s + a.chunk, a.seeds))), a.split, a.start)
            for t in tasks for s in range(0, a.seeds, a.chunk)]
    rows: list[dict] = []
    ctx = mp.get_context("spawn")  # one simulator per process (ManiSkill CPU backend)
    with ctx.Pool(a.workers, maxtasksperchild=1) as pool:
        for part in tqdm(pool.imap_unordered(_run_task, jobs), total=len(jobs),
                         desc="expert episodes", unit="job"):
            rows.extend(part)
    df = pd.DataFrame(rows).sort_values(["task", "seed"])
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "expert_success.csv", index=False)
    summary = df.groupby("task").agg(
        episodes=("success", "size"), success_pct=("success", lambda s: 100 * s.mean()),
        success_any_pct=("success_any", lambda s: 100 * s.mean()),
        mean_steps=("steps", "mean"), mean_seconds=("seconds", "mean"),
    ).reset_index()
    summary.to_csv(out / "expert_success_summary.csv", index=False)
    print(summary.to_string(index=False, float_format=lambda v: f"{v:.1f}"))
    import matplotlib

    matplotlib.use("Agg")
    import seaborn as sns

    ax = sns.barplot(data=summary, x="task", y="success_pct", color="tab:green")
    ax.set(ylim=(0, 100), ylabel="expert success (%)", title=f"scripted expert, {a.seeds} seeds")
    ax.tick_params(axis="x", rotation=45)
    ax.figure.tight_layout()
    ax.figure.savefig(out / "expert_success.png", dpi=120)
    print(f"wrote {out}/expert_success*.csv and expert_success.png (pid {os.getpid()})")


if __name__ == "__main__":
    main()
