"""First frames of every task as the VLA sees them (128x128), tiled into one PNG.

    python benchmarks/render_gallery.py --seed 3 --out benchmarks/results/gallery.png
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from grounder.args import arg, parse_config

PROG = "python benchmarks/render_gallery.py"


@dataclass
class Config:
    """Arguments of ``python benchmarks/render_gallery.py`` (each field is a flag)."""

    seed: int = arg(3, "episode seed of every task's first frame")
    start: str = arg("pick", "episode start: pick or grasped")
    out: str = arg("benchmarks/results/gallery.png", "the PNG written")


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_config(Config, argv, PROG, __doc__)
    from grounder.envs import TASKS, make_env, sample_spec
    from grounder.envs.scene import CAMERA_NAME

    tiles = []
    for task in TASKS:
        env = make_env(task, start=a.start)
        spec = sample_spec(task, a.seed, start=a.start)
        obs, _ = env.reset(options={"spec": spec})
        rgb = obs["sensor_data"][CAMERA_NAME]["rgb"][0].cpu().numpy()
        env.close()
        tile = Image.new("RGB", (256, 290), "white")
        tile.paste(Image.fromarray(rgb).resize((256, 256), Image.NEAREST), (0, 0))
        ImageDraw.Draw(tile).text((4, 262), f"{task}: {spec.instruction}"[:44], fill="black")
        tiles.append(np.asarray(tile))
    rows = [np.concatenate(tiles[i:i + 5], 1) for i in range(0, len(tiles), 5)]
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(rows, 0)).save(a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
