"""Does MiniVLA's sideways move depend on where the carrot is? Teacher-forced on the
expert's frames.

    python benchmarks/minivla_lateral.py --checkpoints before=/tmp/old,after=default \
        --demos data/demos_test

In a VL-Think ``grasped`` episode the hand starts over the carrot, and the expert's
sideways move (action dimension y) in the first two steps is the target board's y minus
the carrot's: its correlation with the carrot's start y is about -0.99. A policy that
does not read the carrot's place from the image can only learn the mean move for each
target place; it then drops the carrot beside a middle board whenever the carrot started
more than a board's half-width to the side. For every demonstration under ``--demos``
(held-out ones: ``python -m grounder.recipes.demos --split test --first-seed 90000``), each
checkpoint predicts the action for the expert's frames under the oracle command (greedy).
Writes ``minivla_lateral.csv`` (per checkpoint, step and target place: the correlation of
predicted with expert y, and their mean absolute error; towards a side board both moves
saturate at the action bound, so the middle board's rows are the test; and, per checkpoint,
the cross-validated R^2 of a ridge probe for the carrot's start y on the projector's
features of the first frames) and ``minivla_lateral.png`` under
``--out``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import arg, with_default
from grounder.vla.teacher_forcing import ComparisonArgs, parse_comparison


def lateral_moves(vla, data: dict[str, np.ndarray], specs: list, steps: int) -> pd.DataFrame:
    """Expert and ``vla``'s predicted y action on each demonstration's first ``steps``
    frames (``data``, ``specs``: :func:`grounder.recipes.train_minivla.load_demos`)."""
    from grounder.envs.language import oracle_command

    rows = []
    for ep, spec in enumerate(specs):
        idx = np.flatnonzero((data["episode"] == ep) & (data["step"] < steps))
        predicted = vla.act(data["frames"][idx], [oracle_command(spec)] * len(idx))
        for step, expert, model in zip(data["step"][idx], data["actions"][idx], predicted):
            rows.append({"task": spec.task, "episode": ep, "step": int(step),
                         "target": spec.target.position, "carrot_y": spec.source.xy[1],
                         "expert_y": float(expert[1]), "model_y": float(model[1])})
    return pd.DataFrame(rows)


def carrot_place_probe(vla, data: dict[str, np.ndarray], specs: list) -> float:
    """Cross-validated R^2 (ridge, 3 folds) of the carrot's start y from ``vla``'s
    projector patch features of each episode's first frame: does the image reach the
    language model with the carrot's place in it?"""
    import torch
    from sklearn.linear_model import RidgeCV
    from sklearn.model_selection import cross_val_score

    idx = np.flatnonzero(data["step"] == 0)
    y = np.array([specs[e].source.xy[1] for e in data["episode"][idx]])
    # Every patch flattened, in order: the place is which patch shows the carrot, so the
    # pooled positions of probing.hooks would lose it.
    with torch.no_grad():
        feats = [vla._core.projector(vla._core.vision_backbone(
            vla.image_transform(data["frames"][idx[i:i + 100]]))).flatten(1).numpy()
            for i in range(0, len(idx), 100)]
    ridge = RidgeCV(alphas=np.logspace(-2, 4, 7))
    return float(cross_val_score(ridge, np.concatenate(feats), y, cv=3, scoring="r2").mean())


def summarise(moves: pd.DataFrame) -> pd.DataFrame:
    """Per checkpoint, step and target place (and ``all``): correlation of the predicted
    with the expert's y action, and their mean absolute error."""
    parts = [moves, moves.assign(target="all")]
    return (pd.concat(parts).groupby(["checkpoint", "step", "target"])
            .apply(lambda g: pd.Series({
                "corr": g.expert_y.corr(g.model_y),
                "mae": (g.expert_y - g.model_y).abs().mean(),
                "frames": len(g)}), include_groups=False)
            .reset_index())


@dataclass
class Config(ComparisonArgs):
    """Arguments of ``python benchmarks/minivla_lateral.py``."""

    demos: str = with_default(ComparisonArgs, "demos", "data/demos_test")
    steps: int = arg(4, "first frames of each episode")


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point."""
    a, pairs, data, specs = parse_comparison(Config, argv, "python benchmarks/minivla_lateral.py",
                                             __doc__)
    import torch

    from grounder.vla.minivla import load_minivla

    torch.set_num_threads(1)
    moves, probe = [], {}
    for name, path in pairs:
        vla = load_minivla(path)
        moves.append(lateral_moves(vla, data, specs, a.steps).assign(checkpoint=name))
        probe[name] = carrot_place_probe(vla, data, specs)
    moves = pd.concat(moves, ignore_index=True)
    table = summarise(moves)
    table["carrot_y_probe_r2"] = table.checkpoint.map(probe)
    print("carrot start y from the projector features, ridge R^2:",
          {k: round(v, 3) for k, v in probe.items()})
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "minivla_lateral.csv", index=False)
    # Towards a side board both moves saturate at the action bound; the middle board is
    # where the move must follow the carrot's place.
    print(table[table.target == "center"].pivot(index="step", columns="checkpoint",
                                                values=["corr", "mae"]).round(2).to_string())
    import matplotlib

    matplotlib.use("Agg")
    import seaborn as sns

    first = moves[moves.checkpoint == pairs[0][0]]
    shown = pd.concat([first.assign(checkpoint="expert", model_y=first.expert_y), moves])
    grid = sns.relplot(data=shown[shown.step < 2], x="carrot_y", y="model_y", hue="target",
                       col="checkpoint", row="step", kind="scatter", height=3, s=12)
    for ax in grid.axes.flat:
        ax.axhline(0, color="grey", lw=0.5)
    grid.set_axis_labels("carrot start y (m)", "predicted y action")
    grid.savefig(out / "minivla_lateral.png", dpi=110)


if __name__ == "__main__":
    main()
