"""Does a VLA carry the object towards the plate its command names? multi_plate, offline.

    python benchmarks/minivla_plate_grounding.py --checkpoints q6a=data/q6a/final

multi_plate is the one RL4VLA task with two plates (one left, one right), so it is the
one where the words decide where the object goes: the image and the robot state show
both plates. On the expert's own episodes (``--split test``: held-out objects and
phrasings), every frame where the expert carries the object sideways (a y move above
half the largest) is shown to each checkpoint under several commands: the oracle's
(target colour and side), the same with the side swapped, the side only, the colour only,
the other plate's colour, the plate's name. Writes ``minivla_plate_grounding.csv`` (one
row per frame, command and checkpoint), ``minivla_plate_grounding_summary.csv`` (per
checkpoint and command: ``follows``, the share of frames whose y move goes the way of the
plate the command names, moving more than 0.1; 0.5 is a policy that ignores the words
but moves) and ``minivla_plate_grounding.png`` under ``--out``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from grounder.args import MiniVLAsArgs, SceneArgs, arg, parse_benchmark, with_default
from grounder.envs.expert import MOVING
from grounder.results import save_csvs

PROG = "python benchmarks/minivla_plate_grounding.py"


@dataclass
class Config(MiniVLAsArgs):
    """Arguments of ``python benchmarks/minivla_plate_grounding.py`` (each field is a flag)."""

    episodes: int = arg(100, "multi_plate episodes from pick (seeds 0..episodes-1)")
    split: str = with_default(SceneArgs, "split", "test")
    out: str = arg("benchmarks/results/minivla_plate_grounding", "output folder")


SIDES = {"left": "on the left", "right": "on the right"}


def carried_frames(episodes: int, split: str) -> pd.DataFrame:
    """The expert's sideways carrying frames on multi_plate: one row per frame with its
    image, robot state, the expert's y move, the episode's spec and the hand's table y."""
    from grounder.envs import make_env, sample_spec
    from grounder.envs.camera import camera_frame
    from grounder.envs.expert import expert_steps
    from grounder.envs.proprio import robot_state

    env = make_env("multi_plate", split=split, start="pick")
    rows = []
    for seed in range(episodes):
        spec = sample_spec("multi_plate", seed, split, "pick")
        before = None
        for st in expert_steps(env, spec):
            if before is not None:  # the frame and the move made from it
                rows.append({**before, "seed": seed, "spec": spec,
                             "expert_y": float(st.action[1]), "carrying": st.expert.carrying})
            state = robot_state(st.obs)
            before = {"frame": camera_frame(st.obs), "state": state, "hand_y": float(state[1])}
    env.close()
    frames = pd.DataFrame(rows)
    big = frames.expert_y.abs() > 0.5 * frames.expert_y.abs().max()
    return frames[frames.carrying & big].drop(columns="carrying").reset_index(drop=True)


def commands(spec) -> dict[str, tuple[str, object]]:
    """Command variant -> (command, the plate it names) for one multi_plate episode."""
    target = spec.target
    other = next(i for i in spec.items if i.role == "distractor")
    src = f"put the {spec.source.description} on the"
    return {
        "oracle": (f"{src} {target.colour} plate {SIDES[target.position]}", target),
        "side swapped": (f"{src} {target.colour} plate {SIDES[other.position]}", other),
        "side only": (f"{src} plate {SIDES[target.position]}", target),
        "colour only": (f"{src} {target.colour} plate", target),
        "other colour": (f"{src} {other.colour} plate", other),
        "name": (f"{src} {target.name}", target),
    }


def follows(vla, frames: pd.DataFrame, batch: int = 32) -> pd.DataFrame:
    """One row per frame and command variant: the policy's y move, the sign of the named
    plate's side relative to the hand and whether the move follows it."""
    rows = []
    for start in range(0, len(frames), batch):
        part = frames.iloc[start:start + batch]
        images = np.stack(part.frame.to_list())
        states = np.stack(part.state.to_list())
        variants = [commands(s) for s in part.spec]
        for name in variants[0]:
            ys = vla.act(images, [v[name][0] for v in variants], states=states)[:, 1]
            for (_, f), v, y in zip(part.iterrows(), variants, ys):
                plate = v[name][1]
                # the way to the named plate: the expert's, unless the plate lies on the
                # other side of the hand than the target (the expert heads to the target)
                to_target = f.spec.target.xy[1] - f.hand_y
                way = np.sign(f.expert_y) * np.sign((plate.xy[1] - f.hand_y) / to_target)
                rows.append({"seed": f.seed, "command": name, "policy_y": float(y),
                             "named_way": float(way),
                             "follows": bool(np.sign(y) == way and abs(y) > MOVING)})
    return pd.DataFrame(rows)


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point."""
    a = parse_benchmark(Config, argv, PROG, __doc__)
    import seaborn as sns

    frames = carried_frames(a.episodes, a.split)
    per_frame = pd.concat([follows(vla, frames).assign(checkpoint=name)
                           for name, vla in a.named_minivlas()], ignore_index=True)
    table = (per_frame.groupby(["checkpoint", "command"], sort=False)
             .agg(frames=("follows", "size"), follows=("follows", "mean"),
                  moving=("policy_y", lambda y: float((y.abs() > MOVING).mean())))
             .reset_index())
    out = save_csvs(a.out, {"minivla_plate_grounding.csv": per_frame,
                            "minivla_plate_grounding_summary.csv": table})
    print(f"{len(frames)} carrying frames from {frames.seed.nunique()} episodes")
    print(table.round(3).to_string(index=False))
    grid = sns.catplot(data=per_frame, x="command", y="follows", hue="checkpoint",
                       kind="bar", height=3.5, aspect=2)
    grid.refline(y=0.5, color="grey", linestyle=":")
    grid.set_axis_labels("command", "y move towards the named plate")
    grid.savefig(out / "minivla_plate_grounding.png", dpi=110)


if __name__ == "__main__":
    main()
