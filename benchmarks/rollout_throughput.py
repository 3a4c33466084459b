"""Rollout-engine throughput vs its floor, and the cache hit rate of a typical GRPO group.

    python benchmarks/rollout_throughput.py --task color --episodes 4 --workers 2

Measured in one run, on the same machine state:

1. **simulator + render alone**: each of ``--workers`` processes resets and steps its own
   env with fixed actions (no VLA, no IPC) -> seconds per step ``t_sim``;
2. **batched VLA forward alone**: ``vla.act`` on a batch of ``--workers`` frames ->
   seconds per call ``t_vla``;
3. **the engine**: ``--episodes`` episodes through :class:`grounder.rollout.RolloutEngine`
   -> env steps per second.

In lockstep every round is one parallel sim step then one batched VLA call, so the floor
is ``workers / (t_sim + t_vla)`` steps per second; the report gives engine / floor
(target >= 0.85). The three are measured back to back ``--repeats`` times, interleaved
(these machines are noisy), and the repeat with the median ratio is reported; every
repeat goes to ``rollout_throughput.csv``. The cache part builds GRPO groups the way the trainer does (8 sampled
commands per episode, a peaked distribution over the episode's grounded phrasings as a
trained policy produces, plus the raw-instruction baseline rolled out 8 times) and runs
them greedily through the engine: identical pairs are simulated once.
Writes ``rollout_throughput.json`` under ``--out``.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import VLAArgs, WorkerArgs, arg, check_minimums, parse_config, with_default

PROG = "python benchmarks/rollout_throughput.py"


@dataclass
class Config(VLAArgs):
    """Arguments of ``python benchmarks/rollout_throughput.py`` (each field is a flag): the
    VLA (:class:`grounder.args.VLAArgs`) and the measurement."""

    task: str = arg("color", "suite task")
    start: str = arg("grasped", "episode start: pick or grasped")
    # the engine's set-up, then the size of each measured part in the order they run
    workers: int = arg(2, "simulator worker processes (and the VLA batch)")
    max_steps: int | None = with_default(WorkerArgs, "max_steps", None)
    sim_steps: int = arg(60, "steps per worker, floor 1")
    vla_calls: int = arg(30, "calls, floor 2")
    episodes: int = arg(4, "episodes through the rollout engine per repeat")
    groups: int = arg(2, "GRPO groups for the cache part")
    repeats: int = arg(5, "interleaved measurement rounds")
    out: str = arg("benchmarks/results", "folder of rollout_throughput.json and .csv")

    def check(self) -> None:
        """Bad input -> :class:`grounder.args.ArgsError`."""
        self.check_vla()
        check_minimums(("--repeats", self.repeats, 1))


def _sim_only(args: tuple[str, str, int, int]) -> tuple[int, float]:
    task, start, steps, seed = args
    import torch

    torch.set_num_threads(1)
    from grounder.envs import make_env, sample_spec
    from grounder.envs.scene import episode_limit

    env = make_env(task, split="test", start=start)
    spec = sample_spec(task, seed, "test", start)
    env.reset(options={"spec": spec})
    limit = episode_limit(env, start)
    action = np.zeros(7, np.float32)
    done, t0, k = 0, time.perf_counter(), 0
    while done < steps:
        _, _, _, trunc, _ = env.step(action)
        done += 1
        k += 1
        if bool(trunc[0]) or k >= limit:
            env.reset(options={"spec": spec})  # resets are part of the sim cost too
            k = 0
    elapsed = time.perf_counter() - t0
    env.close()
    return done, elapsed


def grpo_groups(specs, n_commands: int, baseline: int, rng: np.random.Generator):
    """(specs, commands) of GRPO groups: sampled grounded commands + the raw baseline."""
    from grounder.envs.language import source_phrases, target_phrases

    out_specs, out_cmds = [], []
    for spec in specs:
        pool = [f"put {src} on {tgt}" for tgt in target_phrases(spec)[:4]
                for src in source_phrases(spec)[:1]] + [spec.instruction]
        weights = 1.0 / np.arange(1, len(pool) + 1)  # a peaked (Zipf) policy
        picks = rng.choice(len(pool), size=n_commands, p=weights / weights.sum())
        out_specs += [spec] * (n_commands + baseline)
        out_cmds += [pool[int(k)] for k in picks] + [spec.instruction] * baseline
    return out_specs, out_cmds


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_config(Config, argv, PROG, __doc__)
    import torch

    torch.set_num_threads(1)
    from grounder.envs import sample_spec
    from grounder.rollout import RolloutConfig, RolloutEngine

    vla = a.build_vla()
    rounds = []
    with RolloutEngine(vla, RolloutConfig(workers=a.workers, max_steps=a.max_steps)) as engine, \
            mp.get_context("spawn").Pool(a.workers) as sim_pool:
        for r in range(a.repeats):
            # Interleaved: each repeat measures all three back to back, so a slow moment of
            # the machine hits the floor and the engine alike; the median repeat is reported.
            # 1. simulator + render alone (one env per process, in parallel, like the engine).
            sims = sim_pool.map(_sim_only, [(a.task, a.start, a.sim_steps, 100 + i)
                                            for i in range(a.workers)])
            t_sim = float(np.mean([el / n for n, el in sims]))
            # 2. batched VLA forward alone, on real first frames (new episodes per repeat:
            # the engine's cache must not answer part 3).
            specs = [sample_spec(a.task, 10_000 + 1000 * r + i, "test", a.start)
                     for i in range(a.episodes)]
            frames = engine.first_frames(specs[: a.workers])
            commands = [s.instruction for s in specs[: a.workers]]
            vla.act(frames, commands)  # warm-up
            t0 = time.perf_counter()
            for _ in range(a.vla_calls):
                vla.act(frames, commands)
            t_vla = (time.perf_counter() - t0) / a.vla_calls
            # 3. the engine (workers already warm: env built by first_frames).
            t0 = time.perf_counter()
            results = engine.run(specs, [s.instruction for s in specs])
            wall = time.perf_counter() - t0
            steps = sum(res.steps for res in results)
            floor_sps = a.workers / (t_sim + t_vla)
            rounds.append({"repeat": r, "sim_seconds_per_step": t_sim,
                           "vla_seconds_per_batched_call": t_vla, "engine_steps": steps,
                           "engine_seconds": wall, "engine_steps_per_s": steps / wall,
                           "floor_steps_per_s": floor_sps,
                           "engine_over_floor": steps / wall / floor_sps})
        table = pd.DataFrame(rounds)
        median = table.iloc[(table.engine_over_floor
                             - table.engine_over_floor.median()).abs().argmin()]
        t_sim, t_vla = median.sim_seconds_per_step, median.vla_seconds_per_batched_call
        steps, wall = int(median.engine_steps), median.engine_seconds
        engine_sps, floor_sps = median.engine_steps_per_s, median.floor_steps_per_s
        # 4. cache hit rate in GRPO groups (the last repeat's episodes: their raw baseline
        # was run in part 3).
        before = engine.stats.as_dict()
        gspecs, gcmds = grpo_groups(specs[: a.groups], 8, 8, np.random.default_rng(0))
        t0 = time.perf_counter()
        engine.run(gspecs, gcmds)
        group_wall = time.perf_counter() - t0
        after = engine.stats.as_dict()
    hits = after["hits"] - before["hits"]
    requested = after["requested"] - before["requested"]
    # the raw baseline of the groups was already run in part 3 for these episodes
    unique = len(set(zip([s.seed for s in gspecs], gcmds)))
    report = {
        "task": a.task, "start": a.start, "workers": a.workers, "episodes": a.episodes,
        "vla": vla.describe().get("checkpoint"),
        "sim_seconds_per_step": t_sim, "sim_steps_per_s_per_worker": 1 / t_sim,
        "vla_seconds_per_batched_call": t_vla, "vla_batch": a.workers,
        "engine_steps": steps, "engine_seconds": wall, "engine_steps_per_s": engine_sps,
        "floor_steps_per_s": floor_sps, "engine_over_floor": engine_sps / floor_sps,
        "repeats": a.repeats, "engine_over_floor_per_repeat":
            table.engine_over_floor.round(4).tolist(),
        "engine_stats": after,
        "grpo": {"groups": a.groups, "requests": requested, "hits": hits,
                 "hit_rate": hits / requested, "unique_pairs": unique,
                 "unique_pairs_excluding_baseline_already_cached": unique - a.groups,
                 "seconds": group_wall},
    }
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "rollout_throughput.json").write_text(json.dumps(report, indent=2))
    table.to_csv(out / "rollout_throughput.csv", index=False)
    plot(table, out / "rollout_throughput.png")
    print(f"sim alone {1 / t_sim:.1f} steps/s/worker; batched VLA ({a.workers} rows) "
          f"{1000 * t_vla:.1f} ms/call; floor {floor_sps:.1f} steps/s")
    print(f"engine {engine_sps:.1f} steps/s = {engine_sps / floor_sps:.2f} of the floor "
          f"({steps} steps, {wall:.1f} s)")
    print(f"GRPO groups: {requested} rollouts, {hits} cache hits "
          f"({100 * hits / requested:.0f} %), {unique} unique (episode, command) pairs")


def plot(table: pd.DataFrame, path: Path) -> None:
    """Engine and floor steps/s per repeat."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    long = table.melt(id_vars="repeat", value_vars=["engine_steps_per_s", "floor_steps_per_s"],
                      var_name="measure", value_name="env steps / s")
    fig, ax = plt.subplots(figsize=(6, 4))
    sns.barplot(data=long, x="repeat", y="env steps / s", hue="measure", ax=ax)
    ax.set(title=f"rollout engine vs floor (median ratio "
                 f"{table.engine_over_floor.median():.2f})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
