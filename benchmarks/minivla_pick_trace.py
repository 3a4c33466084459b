"""Why does a VLA not pick from the table? Its closed-loop trace against the expert's labels.

    python benchmarks/minivla_pick_trace.py --checkpoints v2=minivla --episodes 6

On RL4VLA episodes from ``pick`` (``--split test``: the held-out objects; the oracle
command), each checkpoint acts alone for the whole episode (greedy) while the scripted
expert labels every state it visits (the action the expert would take there, as in a
DAgger round with ``recover``: a dropped object is labelled with a new grasp). Per step
it records the expert's phase, both actions, the hand's distance
to the object and whether the object is held. Writes ``minivla_pick_trace.csv`` (every
step), ``minivla_pick_trace_summary.csv`` (per checkpoint and expert phase: how often the
policy moves along x / y / z as the expert does (the same sign, and more than 0.1), how
often its gripper command is the expert's, the share of steps where it closes while the
expert would keep the gripper open, and ``still_held``: the share where it holds the
object and keeps still while the expert would move it) and
``minivla_pick_trace.png`` (the hand's distance to the object over the episode) under
``--out``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from grounder.args import MiniVLAsArgs, SceneArgs, arg, parse_benchmark, with_default
from grounder.envs.expert import MOVING
from grounder.results import save_csvs

PROG = "python benchmarks/minivla_pick_trace.py"


@dataclass
class Config(MiniVLAsArgs):
    """Arguments of ``python benchmarks/minivla_pick_trace.py`` (each field is a flag)."""

    tasks: str = arg("multi_carrot,multi_plate,pepper", "RL4VLA tasks, comma-separated")
    episodes: int = arg(6, "episodes per task (seeds 0..episodes-1)")
    split: str = with_default(SceneArgs, "split", "test")
    out: str = arg("benchmarks/results/minivla_pick_trace", "output folder")


# The action dimensions traced: the hand's move and the gripper command.
AXES = ((0, "x"), (1, "y"), (2, "z"), (6, "gripper"))


def trace(vla, task: str, seeds: Sequence[int], split: str = "test") -> pd.DataFrame:
    """``vla`` acting alone on ``task``'s ``pick`` episodes of ``split`` under the oracle
    command, each visited state labelled by the expert: one row per step."""
    from grounder.envs import make_env, sample_spec
    from grounder.envs.camera import camera_frame
    from grounder.envs.expert import expert_steps
    from grounder.envs.language import oracle_command
    from grounder.envs.proprio import robot_state

    env = make_env(task, split=split, start="pick")
    scene = env.unwrapped
    rows, latest = [], {}

    def policy_acts(expert_action: np.ndarray, expert) -> np.ndarray:
        # (a MiniVLA that reads no state ignores it)
        action = vla.act(latest["frame"][None], [latest["command"]],
                         states=latest["state"][None])[0]
        rows.append({"task": task, "seed": latest["seed"], "step": latest["step"],
                     "phase": expert.phase_name, "distance": latest["distance"],
                     "held": latest["held"],
                     **{f"expert_{k}": float(expert_action[i]) for i, k in AXES},
                     **{f"policy_{k}": float(action[i]) for i, k in AXES}})
        return action

    for seed in seeds:
        spec = sample_spec(task, seed, split, "pick")
        latest.update(seed=seed, command=oracle_command(spec))
        for st in expert_steps(env, spec, perturb=policy_acts, until_done=False,
                               recover=True):
            state = robot_state(st.obs)
            hand, obj = state[:3], scene.source.pose.p[0].numpy()
            latest.update(frame=camera_frame(st.obs), state=state, step=st.step,
                          distance=float(np.linalg.norm(hand - obj)),
                          held=st.expert.holding())
    env.close()
    return pd.DataFrame(rows)


def summarise(steps: pd.DataFrame) -> pd.DataFrame:
    """Per checkpoint and expert phase: how often the policy moves the way the expert does
    on each axis, gripper agreement, premature closing, the share of steps where it holds
    the object and keeps still while the expert would move (the freeze), steps and the
    share of steps with the object held."""
    moves = [f"{who}_{k}" for who in ("expert", "policy") for k in ("x", "y", "z")]

    def agree(g: pd.DataFrame, k: str) -> float:
        # A near-zero policy move is no agreement, whatever its sign.
        expert, policy = g[f"expert_{k}"], g[f"policy_{k}"]
        moving = expert.abs() > MOVING
        same = (np.sign(expert) == np.sign(policy)) & (policy.abs() > MOVING)
        return float(same[moving].mean())

    def freezes(g: pd.DataFrame) -> float:
        expert_moves = g[moves[:3]].abs().max(axis=1) > MOVING
        policy_still = g[moves[3:]].abs().max(axis=1) <= MOVING
        return float((g.held & expert_moves & policy_still).mean())

    return (steps.groupby(["checkpoint", "phase"])
            .apply(lambda g: pd.Series({
                "steps": len(g), "x_sign": agree(g, "x"), "y_sign": agree(g, "y"),
                "z_sign": agree(g, "z"),
                "gripper": float((np.sign(g.expert_gripper) == np.sign(g.policy_gripper)).mean()),
                "closes_early": float(((g.expert_gripper > 0) & (g.policy_gripper < 0)).mean()),
                "still_held": freezes(g),
                "held": float(g.held.mean()), "distance": float(g.distance.mean())}),
                include_groups=False)
            .reset_index())


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point."""
    a = parse_benchmark(Config, argv, PROG, __doc__)
    import seaborn as sns

    parts = []
    for name, vla in a.named_minivlas():
        for task in a.tasks.split(","):
            parts.append(trace(vla, task, range(a.episodes), a.split).assign(checkpoint=name))
    steps = pd.concat(parts, ignore_index=True)
    table = summarise(steps)
    out = save_csvs(a.out, {"minivla_pick_trace.csv": steps,
                            "minivla_pick_trace_summary.csv": table})
    print(table.round(2).to_string(index=False))
    grid = sns.relplot(data=steps, x="step", y="distance", hue="checkpoint", col="task",
                       units="seed", estimator=None, kind="line", height=3, alpha=0.6)
    grid.set_axis_labels("step", "hand to object (m)")
    grid.savefig(out / "minivla_pick_trace.png", dpi=110)


if __name__ == "__main__":
    main()
