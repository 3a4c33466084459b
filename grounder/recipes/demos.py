"""Scripted-expert demonstrations for behaviour cloning (the embedded MiniVLA's data).

    python -m grounder.recipes.demos --tasks vl_think --start grasped --episodes 200 --out data/demos
    python -m grounder.recipes.demos --tasks rl4vla --start pick --episodes 200 --out data/demos

One shard per (task, start): ``{task}_{start}.npz`` with ``frames`` (T, H, W, 3) uint8 as
the VLA camera saw them, ``states`` (T, 4) float32 (the robot's proprioception at each
frame, :func:`grounder.envs.proprio.robot_state`), ``actions`` (T, 7) float32 (the
expert's normalised ``pd_ee_delta_pose`` labels), ``episode`` (T,) and ``step`` (T,), plus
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

import json
import multiprocessing as mp
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from grounder.args import (
    ArgsError,
    CameraArgs,
    SceneArgs,
    arg,
    check_minivla_checkpoint,
    check_out_dir,
    check_tasks,
    parse_config,
    with_default,
)
from grounder.envs.tasks import SPLITS, STARTS, TASKS
from grounder.results import save_npz

PROG = "python -m grounder.recipes.demos"


@dataclass
class DemoConfig(CameraArgs):
    """Arguments of ``python -m grounder.recipes.demos`` (each field is a flag; ``--first-seed``
    and ``--first_seed`` both work)."""

    tasks: str = arg("vl_think,rl4vla", "tasks or groups (vl_think, rl4vla), comma-separated")
    start: str = arg("grasped", "episode start: pick (from the table) or grasped (the "
                     "source object already in the gripper); the shards are "
                     "{task}_{start}.npz", choices=STARTS)
    split: str = with_default(SceneArgs, "split", "train")
    episodes: int = arg(200, "episodes per task")
    first_seed: int = arg(0, "episode seeds are first_seed .. first_seed + episodes - 1")
    noise: float = arg(0.15, "std of the Gaussian (DART) noise added to executed, not "
                       "recorded, actions while the arm travels")
    noise_seed: int = arg(0, "seed of the action-noise generator")
    grip_rise: float = arg(0.0, "the expert's normalised z move while its fingers close and "
                           "open (0.1 = 1 cm a step); 0 = a still hold, the expert behind "
                           "MiniVLA v2")
    workers: int = arg(2, "simulator processes (one task, one env each; a single task runs "
                       "in this process)")
    policy: str = arg("", "DAgger: a MiniVLA / OpenVLA-format checkpoint (folder or shipped "
                      "name) whose actions are executed with probability policy_prob per "
                      "step; empty = the expert alone")
    policy_prob: float = arg(0.6, "DAgger: probability that a step executes the policy's action")
    recover: bool = arg(False, "DAgger: the expert labels the policy's detours (a dropped "
                        "object is grasped again; a grasp that flickers no longer ends the "
                        "episode; the approach, descent, transport and lowering end at their "
                        "goals, not after a step limit that makes the expert close, lower or "
                        "let go wherever the hand is)")
    all_targets: bool = arg(False, "counterfactual demonstrations: each seed's scene once per "
                            "board / receptacle, each as the target (EpisodeSpec.with_target), "
                            "so one first frame leads to different moves and only the "
                            "instruction tells them apart")
    all_sources: bool = arg(False, "counterfactual demonstrations from pick: each seed's scene "
                            "once per object, each as the one to move "
                            "(EpisodeSpec.with_source); with all_targets, every pair")
    hover_steps: int = arg(0, "steps recorded after the expert is done (released and "
                           "retreated): it rises to its carry height and hovers there, "
                           "gripper open, so a cloned policy learns to stay off an object "
                           "it has placed for the rest of an episode; 0 = stop when done")
    out: str = arg("data/demos", "output folder of the shards")

    def task_names(self) -> tuple[str, ...]:
        """The tasks, groups expanded (raises :class:`ArgsError`)."""
        return check_tasks(self.tasks)

    def check(self) -> None:
        """Everything checkable before any work (raises :class:`ArgsError`, one line)."""
        self.task_names()
        if self.start not in STARTS:
            raise ArgsError(f"unknown start {self.start!r}; choose {', '.join(STARTS)}")
        if self.split not in SPLITS:
            raise ArgsError(f"unknown split {self.split!r}; choose {', '.join(SPLITS)}")
        if self.episodes < 1 or self.first_seed < 0 or self.workers < 1:
            raise ArgsError("--episodes and --workers must be >= 1 and --first-seed >= 0")
        if self.hover_steps < 0:
            raise ArgsError(f"--hover-steps must be >= 0, got {self.hover_steps}")
        if self.noise < 0:
            raise ArgsError(f"--noise must be >= 0, got {self.noise}")
        if not 0 <= self.grip_rise <= 1:
            raise ArgsError(f"--grip-rise must be in [0, 1], got {self.grip_rise}")
        self.check_camera()
        if not 0 <= self.policy_prob <= 1:
            raise ArgsError("--policy-prob must be in [0, 1]")
        if self.policy:
            check_minivla_checkpoint(self.policy, "--policy")
        check_out_dir(self.out)


Config = DemoConfig


def collect_task(task: str, cfg: DemoConfig) -> Path:
    """Collect ``cfg.episodes`` expert episodes of ``task`` into one shard; returns its path."""
    import torch

    torch.set_num_threads(1)
    from grounder.envs import make_env, sample_spec
    from grounder.envs.camera import camera_frame
    from grounder.envs.expert import expert_steps
    from grounder.envs.proprio import robot_state

    env = make_env(task, split=cfg.split, start=cfg.start, camera_size=cfg.camera_size)
    rng = np.random.default_rng([cfg.noise_seed, TASKS.index(task)])
    policy = None
    if cfg.policy:
        from grounder.envs.language import training_instruction
        from grounder.envs.objects import objects_for_split
        from grounder.vla.base import load_vla

        policy = load_vla("minivla", cfg.policy)
        known = frozenset(o.name for o in objects_for_split("train"))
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
            # a MiniVLA that reads no state ignores it
            return policy.act(latest["frame"][None], [latest["command"]],
                              states=latest["state"][None])[0]
        return dart(action, expert)

    frames, states, actions, episode, step, specs = [], [], [], [], [], []
    kept = succeeded = 0
    def episode_specs():
        for seed in range(cfg.first_seed, cfg.first_seed + cfg.episodes):
            spec = sample_spec(task, seed, cfg.split, cfg.start)
            sources = [i for i in spec.items if i.kind == "object"] if cfg.all_sources \
                else [spec.source]
            for source in sources:
                moved = spec.with_source(source)
                targets = [i for i in moved.items if i.kind != "object"] if cfg.all_targets \
                    else [moved.target]
                for target in targets:
                    yield moved.with_target(target)

    from tqdm import tqdm

    attempted = 0
    # one bar per shard (a worker's task): the sources / targets expansion is not known
    # ahead, so the bar counts seeds only when each seed is one episode
    expanded = cfg.all_sources or cfg.all_targets
    for spec in tqdm(episode_specs(), desc=f"{task} episodes", unit="ep",
                     total=None if expanded else cfg.episodes, mininterval=10):
        attempted += 1
        if policy is not None:
            latest["command"] = training_instruction(spec, rng, known)
        trajectory, consistent = [], True
        for st in expert_steps(env, spec, perturb=executed, grip_rise=cfg.grip_rise,
                               recover=cfg.recover, steps_after_done=cfg.hover_steps):
            latest["frame"] = camera_frame(st.obs)
            latest["state"] = robot_state(st.obs)
            if not cfg.recover and st.expert.carrying and not st.expert.holding():
                consistent = False  # the expert's next label assumes the object in hand
                break
            trajectory.append(st)
        # each frame with the expert's label at it: the action of the step that follows
        ep_frames = [camera_frame(st.obs) for st in trajectory[:-1]]
        ep_states = [robot_state(st.obs) for st in trajectory[:-1]]
        ep_actions = [st.action for st in trajectory[1:]]
        if policy is None and not (consistent and bool(trajectory[-1].info["success"][0])):
            continue  # the expert alone: clone successes only
        if not ep_frames:
            continue
        succeeded += consistent and bool(trajectory[-1].info["success"][0])
        frames += ep_frames
        states += ep_states
        actions += ep_actions
        episode += [kept] * len(ep_frames)
        step += list(range(len(ep_frames)))
        specs.append(spec.to_dict())
        kept += 1
    env.close()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{task}_{cfg.start}.npz"
    save_npz(path, {"frames": np.stack(frames), "states": np.stack(states),
                    "actions": np.stack(actions).astype(np.float32),
                    "episode": np.asarray(episode, np.int32),
                    "step": np.asarray(step, np.int16)})  # a shard is complete or absent
    with open(out / f"{task}_{cfg.start}.jsonl", "w") as f:
        for s in specs:
            f.write(json.dumps(s) + "\n")
    print(f"{task}: kept {kept}/{attempted} episodes ({succeeded} successful), "
          f"{len(frames)} frames -> {path}", flush=True)
    return path


def _collect(args: tuple[str, DemoConfig]) -> str:
    return str(collect_task(*args))


def run(cfg: DemoConfig) -> list[Path]:
    """Check ``cfg`` (raises :class:`ArgsError`) and collect one shard per task: in
    ``cfg.workers`` fresh processes, or in this one for a single task. Returns the shard
    paths in task order."""
    cfg.check()
    tasks = cfg.task_names()
    if len(tasks) == 1:
        return [collect_task(tasks[0], cfg)]
    from tqdm import tqdm

    ctx = mp.get_context("spawn")
    done: dict[str, Path] = {}
    with ctx.Pool(min(cfg.workers, len(tasks)), maxtasksperchild=1) as pool:
        for path in tqdm(pool.imap_unordered(_collect, [(t, cfg) for t in tasks]),
                         total=len(tasks), desc="demo shards"):
            done[Path(path).stem] = Path(path)
    return [done[f"{t}_{cfg.start}"] for t in tasks]


def parse_args(argv: Sequence[str] | None = None) -> DemoConfig:
    """Parse and check arguments (bad input: one line, exit 2, nothing written)."""
    return parse_config(DemoConfig, argv, PROG, __doc__)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2, nothing written)."""
    run(parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
