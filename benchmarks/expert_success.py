"""Scripted-expert success per task (the upper bound of every table).

    python benchmarks/expert_success.py --tasks vl_think,rl4vla --seeds 100 --workers 2

Writes ``expert_success.csv`` (one row per episode) and ``expert_success_summary.csv`` +
``expert_success.png`` (success % per task) under ``--out``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time
from pathlib import Path

import pandas as pd
from tqdm import tqdm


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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default="vl_think,rl4vla")
    p.add_argument("--seeds", type=int, default=100)
    p.add_argument("--split", default="train")
    p.add_argument("--start", default="pick")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--chunk", type=int, default=25, help="episodes per worker job")
    p.add_argument("--out", default="benchmarks/results")
    a = p.parse_args()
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
