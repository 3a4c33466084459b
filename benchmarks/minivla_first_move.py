"""Does a MiniVLA's first move head for the board a command names by colour, shape or place?

    python benchmarks/minivla_first_move.py --checkpoints v1=minivla-v1,v2=runs/minivla_v2/final

A cheap open-loop view of the language-following profile, for checkpoints during
training: on 16 held-out first frames per VL-Think task (``grasped`` start, test split,
episode seeds 20000+), each checkpoint's greedy first action under ``truth:<dims>``
commands; in a ``grasped`` episode the whole sideways move toward the target happens in
the first steps, so the sign of the first lateral action against the sign of (target y -
carrot y) says whether the words picked the right board (chance 0.5), and its correlation
with that offset how well. Scenes the dimension cannot single the target out of are left
out (``n``). Writes ``minivla_first_move.csv`` under ``--out``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import arg, parse_config

PROG = "python benchmarks/minivla_first_move.py"
TASKS = ("color", "public_info", "traffic", "shape", "weather", "arrow", "laundry")
DIMS = ("colour", "shape", "place", "colour+place")


@dataclass
class Config:
    """Arguments of ``python benchmarks/minivla_first_move.py`` (each field is a flag)."""

    checkpoints: str = arg("v1=minivla-v1", "NAME=CHECKPOINT pairs (a shipped name or a "
                           "folder), comma-separated")
    episodes: int = arg(16, "first frames per task")
    out: str = arg("benchmarks/results", "folder of minivla_first_move.csv")


def main(argv: list[str] | None = None) -> int:
    a = parse_config(Config, argv, PROG, __doc__)
    import torch

    torch.set_num_threads(1)
    from grounder.envs import sample_spec
    from grounder.envs.language import truth_command
    from grounder.vla.minivla import load_minivla
    from probing.data import render_frames

    specs = {t: [sample_spec(t, 20_000 + i, "test", "grasped") for i in range(a.episodes)]
             for t in TASKS}
    frames = {t: render_frames(specs[t])[0] for t in TASKS}
    rows = []
    for pair in a.checkpoints.split(","):
        name, _, ckpt = pair.partition("=")
        vla = load_minivla(ckpt or None)
        for dims in DIMS:
            commands, images, offsets = [], [], []
            for t in TASKS:
                for spec, frame in zip(specs[t], frames[t]):
                    command = truth_command(spec, dims)
                    if command is not None:
                        commands.append(command)
                        images.append(frame)
                        offsets.append(spec.target.xy[1] - spec.source.xy[1])
            dy = vla.act(np.stack(images), commands)[:, 1]
            offsets = np.asarray(offsets)
            rows.append({"checkpoint": name, "dims": dims, "n": len(commands),
                         "sign_right": float(np.mean(np.sign(dy) == np.sign(offsets))),
                         "correlation": float(np.corrcoef(dy, offsets)[0, 1])})
            print(rows[-1], flush=True)
    df = pd.DataFrame(rows)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "minivla_first_move.csv", index=False)
    print(df.pivot(index="checkpoint", columns="dims", values="sign_right").round(2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
