"""Does a pick policy's hidden state know how high its hand is above the object?

    python benchmarks/minivla_height_probe.py --checkpoints v2=minivla,p4a=data/p4a/final

Pick policies close too high: a median 4 cm above the object's centre, where the
expert closes at it. Is the height in the VLA's state (then the action head fails to use
it) or not (then the camera frame, as the tower sees it, does not give it)? On the
scripted expert's RL4VLA ``pick`` episodes (train split, DART noise on the approach so
the hand passes over the object at many heights), every frame with the hand within
``--radius`` of the object's axis is labelled *low* (the hand's TCP under 1.5 cm above
the object's centre: the expert's grasp height) or *high* (2.5 to 10 cm above: where
the policies close). A linear probe per layer (state of the last prompt token, the one
that predicts the first action token; 5-fold by episode) against a control task with
the same capacity, and a probe on the raw pixels (32 x 32 grey) for what the frame itself
gives a linear reader. Writes ``minivla_height_probe.csv`` and ``.png`` under ``--out``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from grounder.args import MiniVLAsArgs, arg, parse_benchmark
from grounder.results import save_csvs

PROG = "python benchmarks/minivla_height_probe.py"
LOW, HIGH = (-1.0, 0.015), (0.025, 0.10)  # hand above the object's centre (m)


@dataclass
class Config(MiniVLAsArgs):
    """Arguments of ``python benchmarks/minivla_height_probe.py`` (each field is a flag)."""

    tasks: str = arg("multi_carrot,multi_plate,pepper", "RL4VLA tasks, comma-separated")
    episodes: int = arg(30, "expert episodes per task (seeds 0..episodes-1)")
    radius: float = arg(0.02, "keep frames with the hand within this of the object's axis (m)")
    noise: float = arg(0.3, "std of the DART noise on the executed approach")
    seed: int = arg(0, "seed of the noise and of the folds")
    out: str = arg("benchmarks/results/minivla_height_probe", "output folder")


def collect(tasks: Sequence[str], episodes: int, radius: float, noise: float, seed: int
            ) -> pd.DataFrame:
    """Expert frames near the object's axis: frame, command, height label, episode."""
    import torch

    from grounder.envs import make_env, sample_spec
    from grounder.envs.camera import camera_frame
    from grounder.envs.expert import expert_steps
    from grounder.envs.language import oracle_command

    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    rows = []
    for task in tasks:
        env = make_env(task, split="train", start="pick")
        scene = env.unwrapped

        def noisy(action: np.ndarray, expert) -> np.ndarray:
            executed = action.copy()
            if expert.phase_name in ("approach", "descend"):
                executed[:3] = np.clip(executed[:3] + rng.normal(0, noise, 3), -1, 1)
            return executed

        for ep in range(episodes):
            spec = sample_spec(task, ep, "train", "pick")
            command = oracle_command(spec)
            for st in expert_steps(env, spec, perturb=noisy):
                if st.expert.phase_name not in ("approach", "descend", "close"):
                    break
                hand = scene.agent.tcp.pose.p[0].numpy()
                obj = scene.source.pose.p[0].numpy()
                dz = float(hand[2] - obj[2])
                label = ("low" if LOW[0] <= dz < LOW[1] else
                         "high" if HIGH[0] <= dz < HIGH[1] else None)
                if label and np.linalg.norm(hand[:2] - obj[:2]) < radius:
                    rows.append({"task": task, "episode": f"{task}/{ep}", "height": dz,
                                 "label": label, "command": command,
                                 "frame": camera_frame(st.obs)})
        env.close()
    return pd.DataFrame(rows)


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point."""
    a = parse_benchmark(Config, argv, PROG, __doc__)
    import seaborn as sns

    from probing.hooks import LayerCapture
    from probing.probes import control_labels, cross_validate_probe, outer_folds

    data = collect(a.tasks.split(","), a.episodes, a.radius, a.noise, a.seed)
    y = data.label.to_numpy()
    groups = data.episode.to_numpy()
    folds = outer_folds(y, groups, seed=a.seed)
    control = control_labels(groups, y, seed=a.seed)  # a random label per episode
    frames = np.stack(data.frame.to_numpy())
    print(f"{len(data)} frames from {len(np.unique(groups))} episodes: "
          f"{(y == 'low').sum()} low, {(y == 'high').sum()} high")

    def score(name: str, layer: str, X: np.ndarray) -> dict:
        r = cross_validate_probe(X, y, groups, folds, control_y=control)
        return {"checkpoint": name, "layer": layer, "accuracy": float(r["correct"].mean()),
                "control_accuracy": float(r["control_correct"].mean())}

    grey = frames.reshape(len(frames), 32, frames.shape[1] // 32, 32, frames.shape[2] // 32,
                          3).mean(axis=(2, 4, 5)).reshape(len(frames), -1) / 255.0
    rows = [score("pixels", "pixels (32 x 32 grey)", grey)]
    for name, vla in a.named_minivlas():
        feats: dict = {}
        with LayerCapture(vla, positions=("last_prompt",)) as cap:
            for i in range(0, len(frames), 32):
                got = cap.capture(frames[i:i + 32], list(data.command[i:i + 32]))
                for k, v in got.items():
                    feats.setdefault(k[0], []).append(v)
        for layer, parts in feats.items():
            rows.append(score(name, layer, np.concatenate(parts)))
    table = pd.DataFrame(rows).assign(majority=float(max((y == "low").mean(),
                                                         (y == "high").mean())))
    out = save_csvs(a.out, {"minivla_height_probe.csv": table})
    print(table.round(3).to_string(index=False))
    long = table.melt(id_vars=["checkpoint", "layer"],
                      value_vars=["accuracy", "control_accuracy"], var_name="probe")
    grid = sns.catplot(data=long, x="layer", y="value", hue="probe", col="checkpoint",
                       kind="bar", height=3.2, aspect=1.3, sharex=False)
    grid.set_xticklabels(rotation=45, ha="right")
    grid.set_axis_labels("", "hand low / high: accuracy")
    grid.savefig(out / "minivla_height_probe.png", dpi=110, bbox_inches="tight")


if __name__ == "__main__":
    main()
