"""Rendered control steps/s per task family, full vs decimated Panda, and peak RSS.

    python benchmarks/env_speed.py --episodes 6 --repeats 2

Each (family, robot) configuration runs in its own fresh process (ManiSkill's CPU
backend holds one env per process, and peak RSS must be per process); configurations are
interleaved across repeats so machine noise hits them alike. The expert drives the
episodes, so the steps are the ones demonstrations and rollouts pay for. Writes
``env_speed.csv`` and ``env_speed.png`` under ``--out``.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from grounder.args import arg, parse_config

PROG = "python benchmarks/env_speed.py"


@dataclass
class Config:
    """Arguments of ``python benchmarks/env_speed.py`` (each field is a flag)."""

    episodes: int = arg(6, "expert episodes per (family, robot) configuration and repeat")
    repeats: int = arg(2, "interleaved rounds over the configurations")
    camera: int = arg(128, "camera side in pixels")
    out: str = arg("benchmarks/results", "folder of env_speed.csv and .png")

FAMILY_TASKS = {"vl_think": "public_info", "rl4vla": "multi_plate"}
ROBOTS = ("panda", "panda_decimated")


def _measure(args: tuple[str, str, int, int]) -> dict:
    task, robot, episodes, camera = args
    import torch

    torch.set_num_threads(1)
    from grounder.envs import make_env, sample_spec
    from grounder.envs.expert import ScriptedExpert

    t0 = time.perf_counter()
    env = make_env(task, robot=robot, camera_size=camera)
    env.reset(options={"spec": sample_spec(task, 0)})
    make_s = time.perf_counter() - t0
    steps, step_time, episode_time = 0, 0.0, []
    for seed in range(episodes):
        obs, _ = env.reset(options={"spec": sample_spec(task, seed)})
        expert = ScriptedExpert(env)
        t_ep = time.perf_counter()
        while True:
            action = expert.act(obs)
            t = time.perf_counter()
            obs, _, _, truncated, _ = env.step(action)
            step_time += time.perf_counter() - t
            steps += 1
            if bool(truncated[0]) or expert.done:
                break
        episode_time.append(time.perf_counter() - t_ep)
    env.close()
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"task": task, "robot": robot, "camera": camera, "steps": steps,
            "steps_per_s": steps / step_time, "episode_s": sum(episode_time) / episodes,
            "make_s": make_s, "peak_rss_mb": rss_mb}


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_config(Config, argv, PROG, __doc__)
    ctx = mp.get_context("spawn")
    rows = []
    for rep in range(a.repeats):
        for family, task in FAMILY_TASKS.items():
            for robot in ROBOTS:
                with ctx.Pool(1) as pool:  # fresh process: honest per-process peak RSS
                    row = pool.apply(_measure, ((task, robot, a.episodes, a.camera),))
                row.update(family=family, repeat=rep)
                print(row, flush=True)
                rows.append(row)
    df = pd.DataFrame(rows)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "env_speed.csv", index=False)
    summary = df.groupby(["family", "robot"]).agg(
        steps_per_s=("steps_per_s", "mean"), steps_per_s_std=("steps_per_s", "std"),
        episode_s=("episode_s", "mean"), peak_rss_mb=("peak_rss_mb", "max"),
    ).reset_index()
    full = summary[summary.robot == "panda"].set_index("family").steps_per_s
    dec = summary[summary.robot == "panda_decimated"].set_index("family").steps_per_s
    print(summary.to_string(index=False, float_format=lambda v: f"{v:.1f}"))
    print("speed-up decimated / full:", (dec / full).round(2).to_dict())
    import matplotlib

    matplotlib.use("Agg")
    import seaborn as sns

    ax = sns.barplot(data=df, x="family", y="steps_per_s", hue="robot")
    ax.axhline(40, ls="--", color="grey", label="target 40 steps/s")
    ax.set(ylabel=f"rendered control steps/s ({a.camera}px camera)")
    ax.legend()
    ax.figure.tight_layout()
    ax.figure.savefig(out / "env_speed.png", dpi=120)


if __name__ == "__main__":
    main()
