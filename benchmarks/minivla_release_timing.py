"""When does MiniVLA open the gripper? Teacher-forced on the expert's demonstration frames.

    python benchmarks/minivla_release_timing.py --checkpoints old=/tmp/old,new=default

For every VL-Think demonstration shard under ``--demos`` (``grasped`` start), the first
``--episodes`` episodes are replayed frame by frame: each checkpoint predicts the action
for the expert's frame under the episode's oracle command (greedy), and we record whether
its gripper action is "open" next to the expert's. The expert lowers the carrot and opens
at step ~8; a policy that opens at step 3 drops the carrot from carrying height.
Writes ``minivla_release_timing.csv`` (per checkpoint and step: the expert's and the
model's open rate) and ``minivla_release_timing.png`` under ``--out``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import arg
from grounder.vla.teacher_forcing import ComparisonArgs, parse_comparison


def open_rates(checkpoint: str | None, data: dict[str, np.ndarray], specs: list,
               episodes: int) -> pd.DataFrame:
    """Per frame of the first ``episodes`` demonstrations of each task: whether the expert
    and the model open the gripper (``data``, ``specs``: :func:`load_demos`)."""
    import torch

    from grounder.envs.language import oracle_command
    from grounder.vla.minivla import load_minivla

    torch.set_num_threads(1)
    vla = load_minivla(checkpoint)
    per_task: dict[str, int] = {}
    rows = []
    for ep, spec in enumerate(specs):
        per_task[spec.task] = per_task.get(spec.task, 0) + 1
        if per_task[spec.task] > episodes:
            continue
        idx = np.flatnonzero(data["episode"] == ep)
        actions = vla.act(data["frames"][idx], [oracle_command(spec)] * len(idx))
        for step, (expert, model) in enumerate(zip(data["actions"][idx], actions)):
            rows.append({"task": spec.task, "episode": ep, "step": step,
                         "expert_open": float(expert[6] > 0),
                         "model_open": float(model[6] > 0)})
    return pd.DataFrame(rows)


@dataclass
class Config(ComparisonArgs):
    """Arguments of ``python benchmarks/minivla_release_timing.py``."""

    episodes: int = arg(20, "demonstrations replayed per task")
    max_step: int = arg(12, "last demonstration step shown")


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point."""
    a, pairs, data, specs = parse_comparison(
        Config, argv, "python benchmarks/minivla_release_timing.py", __doc__)
    frames = []
    for name, path in pairs:
        df = open_rates(path, data, specs, a.episodes)
        frames.append(df.assign(checkpoint=name))
    df = pd.concat(frames)
    df = df[df.step <= a.max_step]
    table = (df.groupby(["checkpoint", "step"])[["expert_open", "model_open"]].mean()
             .reset_index())
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "minivla_release_timing.csv", index=False)
    print(table.pivot(index="step", columns="checkpoint", values="model_open")
          .assign(expert=table.groupby("step").expert_open.first()).round(2).to_string())

    import matplotlib

    matplotlib.use("Agg")
    import seaborn as sns

    long = table.melt(id_vars=["checkpoint", "step"], value_vars=["model_open"],
                      value_name="open rate")
    expert = table[table.checkpoint == pairs[0][0]].assign(checkpoint="expert")
    long = pd.concat([long, expert.rename(columns={"expert_open": "open rate"})])
    ax = sns.lineplot(data=long, x="step", y="open rate", hue="checkpoint", marker="o")
    ax.set(title="Gripper 'open' on the expert's frames (teacher-forced)",
           xlabel="demonstration step")
    ax.figure.tight_layout()
    ax.figure.savefig(out / "minivla_release_timing.png", dpi=120)


if __name__ == "__main__":
    main()
