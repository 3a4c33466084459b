"""Does a VLA's first move from ``pick`` follow the object its command names?

    python benchmarks/minivla_pick_binding.py --checkpoints v2=minivla --scenes 24

On RL4VLA ``pick`` scenes with two objects (``--tasks``; ``multi_carrot``), one image per
scene, the command names each object in turn as the one to move
(:meth:`grounder.envs.spec.EpisodeSpec.with_source`: ``put the <object> on the <plate>``).
The expert's first move goes sideways (y) toward the named object, so on this one image
the only thing that can tell the two answers apart is the object word. Per checkpoint,
scene and named object it records the VLA's exact distribution of the first action's y
token (on its greedy prefix): the probability mass on the named object's side
(``p_toward``; 0.5 is a VLA that ignores the word), and whether the expected y moves
toward it. ``ordered`` per scene: the expected y under the left object's command is left
of that under the right one's. Both objects' ``--split`` decides whether their names
were seen in training (``train``) or never (``test``).

Localization, on every scene of every ``--tasks`` task (one object or two): under the
scene's own instruction, the correlation across scenes between the VLA's expected first
y and the scripted expert's first y (``localization_r``; the expert's is a linear
function of where the object lies, so 0 is a VLA that does not find it in the image).

Writes ``minivla_pick_binding.csv`` (every binding row), ``minivla_pick_localization.csv``
(every scene), ``minivla_pick_binding_summary.csv`` and ``minivla_pick_binding.png``
under ``--out``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from grounder.args import MiniVLAsArgs, arg, parse_benchmark
from grounder.results import save_csvs

PROG = "python benchmarks/minivla_pick_binding.py"


@dataclass
class Config(MiniVLAsArgs):
    """Arguments of ``python benchmarks/minivla_pick_binding.py`` (each field is a flag)."""

    tasks: str = arg("multi_carrot,multi_plate,pepper", "RL4VLA tasks, comma-separated "
                     "(binding: the scenes with two objects off the middle; localization: all)")
    scenes: int = arg(24, "scenes per task and split (seeds 0..scenes-1)")
    splits: str = arg("train,test", "object splits, comma-separated")
    out: str = arg("benchmarks/results/minivla_pick_binding", "output folder")


Y = 1  # the action dimension of the sideways move


def scene_questions(env, task: str, seed: int, split: str) -> tuple[np.ndarray, object, float, list]:
    """The first camera image of one ``pick`` scene (reset in ``env``, made for ``task``
    and ``split``), its spec, the scripted expert's first y action and, for each of its
    objects off the middle, the counterfactual spec naming it as the one to move."""
    from grounder.envs import sample_spec
    from grounder.envs.camera import camera_frame
    from grounder.envs.expert import expert_steps

    spec = sample_spec(task, seed, split, "pick")
    reset = next(iter(expert_steps(env, spec, until_done=False)))
    expert_y = float(np.asarray(reset.expert.act(reset.obs)).reshape(-1)[Y])
    objects = [i for i in spec.items if i.kind == "object" and i.position in ("left", "right")]
    return camera_frame(reset.obs), spec, expert_y, [spec.with_source(o) for o in objects]


def expected_y(vla, images: np.ndarray, commands: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The first action's y distribution (on the greedy prefix) and its expectation in
    action units, one per row."""
    from grounder.vla.action_tokens import unnormalize_actions

    probs = vla.action_distributions(images, commands)[:, Y]  # (n, centres)
    grid = np.zeros((len(vla.bin_centers()), 7))
    grid[:, Y] = vla.bin_centers()
    centres = unnormalize_actions(grid, vla.norm_stats, vla.unnorm_key)[:, Y]
    return probs, centres


def binding_rows(vla, frame: np.ndarray, specs: list, **meta) -> list[dict]:
    """One row per counterfactual spec: the y distribution's mass toward its object."""
    commands = [s.instruction for s in specs]
    probs, centres = expected_y(vla, np.repeat(frame[None], len(specs), axis=0), commands)
    rows = []
    for s, p in zip(specs, probs):
        side = -1.0 if s.source.position == "left" else 1.0  # y < 0 is the robot's left
        expected = float(p @ centres)
        rows.append({**meta, "object": s.source.name, "side": s.source.position,
                     "command": s.instruction, "expected_y": expected,
                     "p_toward": float(p[np.sign(centres) == side].sum()),
                     "moves_toward": bool(np.sign(expected) == side)})
    return rows


def localization_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Per checkpoint, task and split: correlation of the VLA's expected first y with the
    expert's across scenes, and the share of scenes whose signs agree."""
    return (rows.groupby(["checkpoint", "task", "split"])
            .apply(lambda g: pd.Series({
                "scenes": len(g),
                "localization_r": float(np.corrcoef(g.expected_y, g.expert_y)[0, 1]),
                "sign_agrees": float((np.sign(g.expected_y) == np.sign(g.expert_y)).mean())}),
                include_groups=False)
            .reset_index())


def summarise(rows: pd.DataFrame) -> pd.DataFrame:
    """Per checkpoint and split: mean mass toward the named object, share of commands whose
    expected y moves toward it, and share of scenes whose two commands are ordered."""
    def ordered(g: pd.DataFrame) -> float:
        per = g.pivot_table(index=["task", "seed"], columns="side", values="expected_y")
        per = per.dropna()
        return float((per["left"] < per["right"]).mean()) if len(per) else float("nan")

    return (rows.groupby(["checkpoint", "split"])
            .apply(lambda g: pd.Series({"commands": len(g), "p_toward": g.p_toward.mean(),
                                        "moves_toward": g.moves_toward.mean(),
                                        "ordered": ordered(g)}), include_groups=False)
            .reset_index())


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point."""
    a = parse_benchmark(Config, argv, PROG, __doc__)
    from tqdm import tqdm

    from grounder.envs import make_env

    questions = []
    bar = tqdm(total=len(a.tasks.split(",")) * len(a.splits.split(",")) * a.scenes,
               desc="scenes", unit="scene")
    for task in a.tasks.split(","):
        for split in a.splits.split(","):
            env = make_env(task, split=split, start="pick")
            for seed in range(a.scenes):
                questions.append(((task, seed, split),
                                  *scene_questions(env, task, seed, split)))
                bar.update()
            env.close()
    bar.close()
    # every checkpoint sees the same first frames under the scenes' own instructions
    frames = np.stack([frame for _, frame, _, _, _ in questions])
    commands = [spec.instruction for _, _, spec, _, _ in questions]
    rows, located, order = [], [], []
    for name, vla in a.named_minivlas():
        order.append(name)
        probs, centres = expected_y(vla, frames, commands)
        for ((task, seed, split), _, spec, expert_y, _), p in zip(questions, probs):
            located.append({"checkpoint": name, "task": task, "seed": seed, "split": split,
                            "command": spec.instruction, "expert_y": expert_y,
                            "expected_y": float(p @ centres)})
        for (task, seed, split), frame, _, _, specs in questions:
            if len(specs) == 2:  # both objects off the middle: two sides to tell apart
                rows += binding_rows(vla, frame, specs, checkpoint=name, task=task,
                                     seed=seed, split=split)
    df, loc = pd.DataFrame(rows), pd.DataFrame(located)
    table, loc_table = summarise(df), localization_table(loc)
    out = save_csvs(a.out, {"minivla_pick_binding.csv": df,
                            "minivla_pick_binding_summary.csv": table,
                            "minivla_pick_localization.csv": loc,
                            "minivla_pick_localization_summary.csv": loc_table})
    print(table.round(3).to_string(index=False))
    print(loc_table.round(3).to_string(index=False))
    plot(df, loc_table, order, out / "minivla_pick_binding.png")


def plot(binding: pd.DataFrame, localization: pd.DataFrame, order: list[str],
         path) -> None:
    """Left: binding per checkpoint and split; right: localization per checkpoint and task
    (checkpoints in ``order``)."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.5))
    sns.barplot(data=binding, x="checkpoint", y="p_toward", hue="split", order=order, ax=left)
    left.axhline(0.5, color="grey", ls="--", lw=1)
    left.set(ylabel="first-move mass toward the named object", ylim=(0, 1),
             title="binding: does the first move follow the object word?")
    sns.barplot(data=localization, x="checkpoint", y="localization_r", hue="task",
                order=order, ax=right)
    right.axhline(0.0, color="grey", lw=1)
    right.set(ylabel="r(expected first y, expert's first y)", ylim=(-0.6, 1),
              title="localization: does the first move find the object?")
    for ax in (left, right):
        ax.tick_params(axis="x", labelrotation=25)
    fig.tight_layout()
    fig.savefig(path, dpi=110)

if __name__ == "__main__":
    main()
