"""MiniVLA success under the oracle grounded command vs the raw benchmark instruction.

    python benchmarks/minivla_eval.py --seeds 0,1,2 --episodes 30 --workers 2

Per task and evaluation seed, ``--episodes`` held-out episodes (test split; evaluation
seed ``s`` uses episode seeds ``10000*s + i``) run with greedy actions, once under the
oracle command (:func:`grounder.envs.language.oracle_command`, colour + position from the
ground truth) and once under the raw instruction. VL-Think tasks use the ``grasped``
start (as the shipped MiniVLA was trained), RL4VLA tasks the full ``pick`` start.
Writes ``minivla_eval.csv`` (episodes), ``minivla_eval_summary.csv`` / ``.md`` (success %
mean ± std over seeds) and ``minivla_eval.png`` under ``--out``.

With ``--dimensions`` every episode also runs once per grounding dimension of the
command-space prior that its scene allows (:mod:`grounder.policy.prior_commands`, truthful
commands from the ground truth: what the embedded grounder imitates), as policies
``dim:concept``, ``dim:colour``, ...; the files are then named ``minivla_dimensions*``.
This is the menu GRPO selects among: its per-dimension success bounds what selection alone
can reach.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time
from pathlib import Path

import pandas as pd
from tqdm import tqdm

START = {"vl_think": "grasped", "rl4vla": "pick"}


def _run(args: tuple[str, int, int, str | None, bool]) -> list[dict]:
    task, seed, episodes, checkpoint, dimensions = args
    import numpy as np
    import torch

    torch.set_num_threads(1)
    from grounder.envs import make_env, sample_spec, task_info
    from grounder.envs.language import oracle_command
    from grounder.policy.prior_commands import (
        VERB_FRAMES,
        available_dimensions,
        source_phrase,
        target_phrase,
    )
    from grounder.rollout import run_episode
    from grounder.vla.minivla import load_minivla

    start = START[task_info(task).family]
    vla = load_minivla(checkpoint)
    env = make_env(task, split="test", start=start)
    rows = []
    for i in range(episodes):
        spec = sample_spec(task, 10_000 * seed + i, "test", start)
        commands = [("oracle", oracle_command(spec)), ("raw", spec.instruction)]
        if dimensions:
            rng = np.random.default_rng([seed, i])
            for dim in available_dimensions(spec):
                frame = VERB_FRAMES[0]  # one verb: the dimension is the only variable
                commands.append((f"dim:{dim}", frame.format(src=source_phrase(spec, dim, rng),
                                                             tgt=target_phrase(spec, dim, rng))))
        for policy, command in commands:
            t0 = time.perf_counter()
            r = run_episode(env, vla, spec, command)
            rows.append({"task": task, "family": task_info(task).family, "start": start,
                         "eval_seed": seed, "episode": spec.seed, "policy": policy,
                         "command": command, "success": r.success,
                         "success_any": r.success_any, "grasped_any": r.grasped_any,
                         "wrong_target": r.on_wrong_target_any, "steps": r.steps,
                         "seconds": time.perf_counter() - t0})
    env.close()
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default="vl_think,rl4vla")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--checkpoint", default=None, help="default: the shipped weights")
    p.add_argument("--out", default="benchmarks/results")
    p.add_argument("--dimensions", action="store_true",
                   help="also run one prior command per grounding dimension")
    a = p.parse_args()
    stem = "minivla_dimensions" if a.dimensions else "minivla_eval"
    from grounder.envs import resolve_tasks

    seeds = [int(s) for s in a.seeds.split(",")]
    jobs = [(t, s, a.episodes, a.checkpoint, a.dimensions) for t in resolve_tasks(a.tasks) for s in seeds]
    rows: list[dict] = []
    with mp.get_context("spawn").Pool(a.workers, maxtasksperchild=1) as pool:
        for part in tqdm(pool.imap_unordered(_run, jobs), total=len(jobs), desc="eval jobs"):
            rows.extend(part)
    df = pd.DataFrame(rows)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / f"{stem}.csv", index=False)
    per_seed = df.groupby(["family", "task", "policy", "eval_seed"]).success.mean().mul(100)
    summary = per_seed.groupby(["family", "task", "policy"]).agg(["mean", "std"]).reset_index()
    fam = per_seed.groupby(["family", "policy", "eval_seed"]).mean()
    fam = fam.groupby(["family", "policy"]).agg(["mean", "std"]).reset_index()
    fam["task"] = "average"
    summary = pd.concat([summary, fam], ignore_index=True)
    summary.to_csv(out / f"{stem}_summary.csv", index=False)
    table = summary.assign(cell=lambda d: d["mean"].map("{:.1f}".format) + " ± "
                           + d["std"].fillna(0).map("{:.1f}".format))
    table = table.pivot_table(index=["family", "task"], columns="policy", values="cell",
                              aggfunc="first")
    (out / f"{stem}_summary.md").write_text(table.to_markdown())
    print(table.to_string())
    import matplotlib

    matplotlib.use("Agg")
    import seaborn as sns

    ax = sns.barplot(data=per_seed.reset_index(), x="task", y="success", hue="policy",
                     errorbar="sd")
    ax.set(ylabel="MiniVLA success (%)", ylim=(0, 100))
    ax.tick_params(axis="x", rotation=45)
    ax.figure.tight_layout()
    ax.figure.savefig(out / f"{stem}.png", dpi=120)


if __name__ == "__main__":
    main()
