"""See an episode: ``python -m grounder.envs.show --task public_info --seed 3 --out DIR``.

Writes the first frame as the VLA sees it (``first_frame.png``), a large annotated frame
with the instruction and ground truth (``first_frame_annotated.png``), the spec
(``spec.json``) and a video of the scripted expert (``expert.mp4``, or ``.gif`` with
``--video gif``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from grounder.envs.tasks import SPLITS, STARTS, TASKS, UnknownTaskError, resolve_tasks


@dataclass
class ShowConfig:
    """Arguments of ``grounder.envs.show``."""

    task: str = "public_info"
    """Suite task name."""
    seed: int = 0
    """Episode seed (decodes the scene)."""
    split: str = "train"
    """``train`` or ``test``."""
    start: str = "pick"
    """``pick`` or ``grasped``."""
    out: str = "outputs/show"
    """Output folder (created)."""
    video: str = "mp4"
    """``mp4`` or ``gif``."""
    camera_size: int = 128
    """VLA camera side in pixels."""


def parse_args(argv: list[str] | None = None) -> ShowConfig:
    """Parse CLI arguments into a :class:`ShowConfig` (exit 2 on bad input)."""
    p = argparse.ArgumentParser(prog="python -m grounder.envs.show", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    d = ShowConfig()
    p.add_argument("--task", default=d.task, help=f"one of: {', '.join(TASKS)}")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--split", default=d.split, choices=SPLITS)
    p.add_argument("--start", default=d.start, choices=STARTS)
    p.add_argument("--out", default=d.out)
    p.add_argument("--video", default=d.video, choices=("mp4", "gif"))
    p.add_argument("--camera-size", type=int, default=d.camera_size)
    a = p.parse_args(argv)
    try:
        (task,) = resolve_tasks(a.task)[:1]
    except UnknownTaskError as err:
        p.error(str(err))
    if a.seed < 0:
        p.error(f"--seed must be >= 0, got {a.seed}")
    if not 16 <= a.camera_size <= 2048:
        p.error(f"--camera-size must be in [16, 2048], got {a.camera_size}")
    return ShowConfig(task=task, seed=a.seed, split=a.split, start=a.start, out=a.out,
                      video=a.video, camera_size=a.camera_size)


def annotate(image, lines: list[str]):
    """Return ``image`` (PIL) with a caption band holding ``lines``."""
    from PIL import Image, ImageDraw

    band = 14 * len(lines) + 8
    canvas = Image.new("RGB", (image.width, image.height + band), (255, 255, 255))
    canvas.paste(image, (0, 0))
    draw = ImageDraw.Draw(canvas)
    for i, line in enumerate(lines):
        draw.text((6, image.height + 4 + 14 * i), line, fill=(0, 0, 0))
    return canvas


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    cfg = parse_args(argv)
    import imageio.v2 as imageio
    import numpy as np
    from PIL import Image

    from grounder.envs import RenderBackendError, make_env, sample_spec
    from grounder.envs.expert import ScriptedExpert

    spec = sample_spec(cfg.task, cfg.seed, cfg.split, cfg.start)
    try:
        env = make_env(cfg.task, split=cfg.split, start=cfg.start,
                       camera_size=cfg.camera_size, render_mode="rgb_array")
    except RenderBackendError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    obs, info = env.reset(options={"spec": spec})
    rgb = obs["sensor_data"]["3rd_view_camera"]["rgb"][0].cpu().numpy()
    Image.fromarray(rgb).save(out / "first_frame.png")
    big = Image.fromarray(env.render()[0].cpu().numpy())
    t = spec.target
    lines = [
        f"instruction: {spec.instruction}",
        f"target: {t.name} ({t.description}) at {t.position}",
        f"source: {spec.source.name} ({spec.source.description}); table: {spec.table}",
    ] + [f"{d.role}: {d.name} ({d.description}) at {d.position}" for d in spec.distractors]
    annotate(big, lines).save(out / "first_frame_annotated.png")
    (out / "spec.json").write_text(json.dumps(spec.to_dict(), indent=2))

    expert = ScriptedExpert(env)
    frames = [np.asarray(big)]
    while True:
        obs, _, terminated, truncated, info = env.step(expert.act(obs))
        frames.append(env.render()[0].cpu().numpy())
        if bool(truncated[0]) or expert.done:
            break
    video = out / f"expert.{cfg.video}"
    if cfg.video == "gif":
        imageio.mimsave(video, [f[::2, ::2] for f in frames], duration=1000 / 10, loop=0)
    else:
        imageio.mimsave(video, frames, fps=10, macro_block_size=1)
    ok = bool(info["success"][0])
    print(f"{spec.instruction!r}: expert {'succeeded' if ok else 'FAILED'} in "
          f"{len(frames) - 1} steps -> {out}/")
    env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
