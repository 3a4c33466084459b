"""Scripted-expert demonstrations for behaviour cloning (the embedded MiniVLA's data).

    python -m grounder.recipes.demos --tasks vl_think --start grasped --episodes 200 --out data/demos
    python -m grounder.recipes.demos --tasks rl4vla --start pick --episodes 200 --out data/demos

One shard per (task, start): ``{task}_{start}.npz`` with ``frames`` (T, H, W, 3) uint8 as
the VLA camera saw them, ``actions`` (T, 7) float32 (the expert's normalised
``pd_ee_delta_pose`` labels), ``episode`` (T,) and ``step`` (T,), plus
``{task}_{start}.jsonl`` with one episode spec per line. Executed actions get DART-style
noise (the label stays the expert's clean action at the visited state), so the cloned
policy sees how to recover from its own small errors.

With ``--policy CHECKPOINT`` the shards are a DAgger round: at each step the policy's own
action (greedy, on a training instruction of the episode) is executed with probability
``--policy-prob``, otherwise the expert's; every frame is still labelled with the expert's
action at the visited state, so the data covers the states the policy itself reaches
(a wrong board, a hover above the object) with the way back from them. Failed episodes
are kept up to the first frame whose label no longer fits the state (the expert carrying
an object the gripper has lost).

    python -m grounder.recipes.demos --tasks vl_think --start grasped --episodes 150 \
        --policy runs/minivla/final --policy-prob 0.6 --out data/dagger1
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from grounder.envs.tasks import SPLITS, STARTS, TASKS, UnknownTaskError, resolve_tasks


@dataclass
class DemoConfig:
    """Arguments of ``grounder.recipes.demos``."""

    tasks: str = "vl_think,rl4vla"
    """Tasks or groups, comma-separated."""
    start: str = "grasped"
    """Episode start: ``pick`` or ``grasped``."""
    split: str = "train"
    """Split the demonstrations come from (evaluation uses ``test``)."""
    episodes: int = 200
    """Episodes per task."""
    first_seed: int = 0
    """Seeds are ``first_seed .. first_seed + episodes - 1``."""
    noise: float = 0.15
    """Std of the Gaussian noise added to executed (not recorded) actions."""
    noise_seed: int = 0
    """Seed of the action-noise generator."""
    workers: int = 2
    """Simulator processes (one env each)."""
    camera_size: int = 128
    """VLA camera side in pixels."""
    policy: str = ""
    """DAgger: a MiniVLA / OpenVLA-format checkpoint whose actions are executed (with
    probability ``policy_prob`` per step); empty = the expert alone."""
    policy_prob: float = 0.6
    """DAgger: probability that a step executes the policy's action."""
    out: str = "data/demos"
    """Output folder."""


def collect_task(task: str, cfg: DemoConfig) -> Path:
    """Collect ``cfg.episodes`` expert episodes of ``task`` into one shard; returns its path."""
    import torch

    torch.set_num_threads(1)
    from grounder.envs import make_env, sample_spec
    from grounder.envs.camera import camera_frame
    from grounder.envs.expert import expert_steps

    env = make_env(task, split=cfg.split, start=cfg.start, camera_size=cfg.camera_size)
    rng = np.random.default_rng([cfg.noise_seed, TASKS.index(task)])
    policy = None
    if cfg.policy:
        from grounder.envs.language import training_instruction
        from grounder.envs.objects import objects_for_split
        from grounder.vla.base import load_vla

        policy = load_vla("minivla", cfg.policy)
        known = frozenset(o.name for o in objects_for_split("train"))
    scene = env.unwrapped
    latest: dict = {}

    def dart(action: np.ndarray, expert) -> np.ndarray:
        """DART noise on the executed move while the arm travels; the label stays clean."""
        executed = action.copy()
        if cfg.noise > 0 and expert.phase_name in ("approach", "transport", "lift"):
            executed[:3] = np.clip(executed[:3] + rng.normal(0, cfg.noise, 3), -1, 1)
        return executed

    def executed(action: np.ndarray, expert) -> np.ndarray:
        """The policy's action (DAgger) or the expert's with DART noise."""
        if policy is not None and rng.random() < cfg.policy_prob:
            return policy.act(latest["frame"][None], [latest["command"]])[0]
        return dart(action, expert)

    frames, actions, episode, step, specs = [], [], [], [], []
    kept = succeeded = 0
    for seed in range(cfg.first_seed, cfg.first_seed + cfg.episodes):
        spec = sample_spec(task, seed, cfg.split, cfg.start)
        if policy is not None:
            latest["command"] = training_instruction(spec, rng, known)
        trajectory, consistent = [], True
        for st in expert_steps(env, spec, perturb=executed):
            latest["frame"] = camera_frame(st.obs)
            carrying = st.expert.phase_name in ("lift", "transport", "lower")
            if carrying and not bool(scene.agent.is_grasping(scene.source)[0]):
                consistent = False  # the expert's next label assumes the object in hand
                break
            trajectory.append(st)
        # each frame with the expert's label at it: the action of the step that follows
        ep_frames = [camera_frame(st.obs) for st in trajectory[:-1]]
        ep_actions = [st.action for st in trajectory[1:]]
        if policy is None and not (consistent and bool(trajectory[-1].info["success"][0])):
            continue  # the expert alone: clone successes only
        if not ep_frames:
            continue
        succeeded += consistent and bool(trajectory[-1].info["success"][0])
        frames += ep_frames
        actions += ep_actions
        episode += [kept] * len(ep_frames)
        step += list(range(len(ep_frames)))
        specs.append(spec.to_dict())
        kept += 1
    env.close()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{task}_{cfg.start}.npz"
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, frames=np.stack(frames), actions=np.stack(actions).astype(np.float32),
                        episode=np.asarray(episode, np.int32), step=np.asarray(step, np.int16))
    tmp.rename(path)  # a shard is either complete or absent
    with open(out / f"{task}_{cfg.start}.jsonl", "w") as f:
        for s in specs:
            f.write(json.dumps(s) + "\n")
    print(f"{task}: kept {kept}/{cfg.episodes} episodes ({succeeded} successful), "
          f"{len(frames)} frames -> {path}", flush=True)
    return path


def _collect(args: tuple[str, DemoConfig]) -> str:
    return str(collect_task(*args))


def parse_args(argv: list[str] | None = None) -> DemoConfig:
    """Parse arguments (exit 2 on bad input)."""
    d = DemoConfig()
    p = argparse.ArgumentParser(prog="python -m grounder.recipes.demos", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=d.tasks)
    p.add_argument("--start", default=d.start, choices=STARTS)
    p.add_argument("--split", default=d.split, choices=SPLITS)
    p.add_argument("--episodes", type=int, default=d.episodes)
    p.add_argument("--first-seed", type=int, default=d.first_seed)
    p.add_argument("--noise", type=float, default=d.noise)
    p.add_argument("--noise-seed", type=int, default=d.noise_seed)
    p.add_argument("--workers", type=int, default=d.workers)
    p.add_argument("--camera-size", type=int, default=d.camera_size)
    p.add_argument("--out", default=d.out)
    p.add_argument("--policy", default=d.policy)
    p.add_argument("--policy-prob", type=float, default=d.policy_prob)
    a = p.parse_args(argv)
    try:
        resolve_tasks(a.tasks)
    except UnknownTaskError as err:
        p.error(str(err))
    if a.episodes < 1 or a.first_seed < 0 or a.workers < 1:
        p.error("--episodes and --workers must be >= 1 and --first-seed >= 0")
    if not 0 <= a.policy_prob <= 1:
        p.error("--policy-prob must be in [0, 1]")
    if a.policy:
        from grounder.vla.base import VLAError
        from grounder.vla.minivla import resolve_checkpoint

        try:
            resolve_checkpoint(a.policy)
        except VLAError as err:
            p.error(f"--policy: {err}")
    return DemoConfig(tasks=a.tasks, start=a.start, split=a.split, episodes=a.episodes,
                      first_seed=a.first_seed, noise=a.noise, noise_seed=a.noise_seed,
                      workers=a.workers, camera_size=a.camera_size, out=a.out,
                      policy=a.policy, policy_prob=a.policy_prob)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    cfg = parse_args(argv)
    from tqdm import tqdm

    tasks = resolve_tasks(cfg.tasks)
    ctx = mp.get_context("spawn")
    with ctx.Pool(min(cfg.workers, len(tasks)), maxtasksperchild=1) as pool:
        for _ in tqdm(pool.imap_unordered(_collect, [(t, cfg) for t in tasks]),
                      total=len(tasks), desc="demo shards"):
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
