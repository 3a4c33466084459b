"""See an episode: ``python -m grounder.envs.show --task public_info --seed 3 --out DIR``.

Writes the first frame as the VLA sees it (``first_frame.png``), a large annotated frame
with the instruction and ground truth (``first_frame_annotated.png``), the spec
(``spec.json``) and a video of the scripted expert (``expert.mp4``, or ``.gif`` with
``--video gif``).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from grounder.args import CameraArgs, SceneArgs, arg, check_out_dir, with_default

PROG = "python -m grounder.envs.show"


@dataclass
class ShowConfig(SceneArgs, CameraArgs):
    """Arguments of ``grounder.envs.show``: one episode (:class:`grounder.args.SceneArgs`)
    and how to show it."""

    split: str = with_default(SceneArgs, "split", "train")
    start: str = with_default(SceneArgs, "start", "pick")
    out: str = arg("outputs/show", "output folder (created)")
    video: str = arg("mp4", "format of the expert's video", choices=("mp4", "gif"))

    def check(self) -> None:
        """Validate before any work (raises :class:`ArgsError`, one line)."""
        self.check_scene()
        self.check_camera()
        check_out_dir(self.out)


Config = ShowConfig


def annotate(image: Any, lines: list[str]) -> Any:
    """Return ``image`` (PIL) with a caption band holding ``lines``."""
    from PIL import Image, ImageDraw

    band = 14 * len(lines) + 8
    canvas = Image.new("RGB", (image.width, image.height + band), (255, 255, 255))
    canvas.paste(image, (0, 0))
    draw = ImageDraw.Draw(canvas)
    for i, line in enumerate(lines):
        draw.text((6, image.height + 4 + 14 * i), line, fill=(0, 0, 0))
    return canvas


def run(cfg: ShowConfig) -> dict[str, Any]:
    """Render the episode and the expert's video into ``cfg.out``.

    Returns:
        ``{"spec", "success", "steps", "out"}``.

    Raises:
        ArgsError: bad config (one line).
        grounder.envs.RenderBackendError: no usable CPU renderer (nothing written).
    """
    import imageio.v2 as imageio
    from PIL import Image

    from grounder.envs import expert_steps, make_env

    cfg.check()
    spec = cfg.scene_spec()
    env = make_env(spec.task, split=spec.split, start=spec.start,
                   camera_size=cfg.camera_size, render_mode="rgb_array")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "spec.json").write_text(json.dumps(spec.to_dict(), indent=2))
    t = spec.target
    lines = [
        f"instruction: {spec.instruction}",
        f"target: {t.name} ({t.description}) at {t.position}",
        f"source: {spec.source.name} ({spec.source.description}); table: {spec.table}",
    ] + [f"{d.role}: {d.name} ({d.description}) at {d.position}" for d in spec.distractors]
    frames = []
    try:
        for step in expert_steps(env, spec):
            big = env.render()[0].cpu().numpy()
            if step.step == 0:
                Image.fromarray(step.frame()).save(out / "first_frame.png")
                annotate(Image.fromarray(big), lines).save(out / "first_frame_annotated.png")
            frames.append(big)
    finally:
        env.close()
    video = out / f"expert.{cfg.video}"
    if cfg.video == "gif":
        imageio.mimsave(video, [f[::2, ::2] for f in frames], duration=1000 / 10, loop=0)
    else:
        imageio.mimsave(video, frames, fps=10, macro_block_size=1)
    return {"spec": spec, "success": bool(step.info["success"][0]), "steps": step.step,
            "out": out}


def _report(cfg: ShowConfig, result: dict[str, Any]) -> None:
    ok = "succeeded" if result["success"] else "FAILED"
    print(f"{result['spec'].instruction!r}: expert {ok} in {result['steps']} steps "
          f"-> {result['out']}/")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2, nothing written)."""
    from grounder.args import cli_main
    from grounder.envs import RenderBackendError

    return cli_main(ShowConfig, run, argv, PROG, __doc__, (RenderBackendError,), _report)


if __name__ == "__main__":
    sys.exit(main())
