"""Capture cost of an OpenVLA-format backend: vision-tower calls and seconds per batch.

    python benchmarks/openvla_capture_cost.py                  # both models, batch 8
    python benchmarks/openvla_capture_cost.py --repeats 10 --batch 16

OpenVLA's ``PrismaticVisionBackbone`` has no ``num_patches`` attribute. The backend used
to count the patches of every batch by running vision + projector over it inside
``prepare_inputs``, then :class:`probing.hooks.LayerCapture` ran the model's forward: the
vision towers ran twice per capture batch. It now reads the count from the backbone (the
timm featurisers' ``patch_embed``), with no forward. Both are measured side by side in one
run, on random-init MiniVLA models whose backbone is given OpenVLA's layout (no
``num_patches``; a ``patch_embed`` that knows the grid):

- ``before``: the old ``prepare_inputs`` (vision + projector over the batch to count);
- ``after``: the backend as it is.

The two alternate batch by batch (the same load on a shared machine); the CSV keeps the
minimum and the median seconds per batch of ``--repeats`` batches.

Two captures per model: the first layers only (``projector``, ``llm.layer.0``: the forward
stops there, so the vision towers dominate, as for the early layers of OpenVLA-7B), and
every layer. Models: ``tiny`` (the tests' MiniVLA, 96 px, 36 patches, 1 vision block) and
``vision-heavy`` (224 px, 196 patches, 6 SigLIP blocks of width 192 before a 2-layer
language model). Writes ``openvla_capture_cost.csv`` under ``--out``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from grounder.args import ThreadArgs, arg, parse_config

PROG = "python benchmarks/openvla_capture_cost.py"


@dataclass
class Config(ThreadArgs):
    """Arguments of ``python benchmarks/openvla_capture_cost.py`` (each field is a flag)."""

    batch: int = arg(8, "observations per capture batch")
    repeats: int = arg(5, "timed batches per version (after one untimed)")
    out: str = arg("benchmarks/results", "folder of openvla_capture_cost.csv")

COMMANDS = ["put the carrot on the red board", "put the carrot on the blue board on the left"]


def build(kind: str):
    """A random-init MiniVLA (``tiny`` or ``vision-heavy``), its tokenizer, its size."""
    from grounder.vla.action_tokens import compute_norm_stats
    from grounder.vla.minivla import build_tiny_minivla
    from grounder.vla.minivla.modeling import MiniVLAForActionPrediction, tiny_config

    if kind == "tiny":
        model, tokenizer = build_tiny_minivla(seed=0)
        return model, tokenizer, 96
    _, tokenizer = build_tiny_minivla(seed=0)
    stats = {"vlg_suite": compute_norm_stats(
        np.random.default_rng(0).uniform(-1, 1, (256, 7)), np.array([True] * 6 + [False]))}
    torch.manual_seed(0)
    cfg = tiny_config(vocab_size=len(tokenizer), image_size=224, patch_size=16,
                      vision_dim=192, vision_layers=6, llm_dim=128, llm_layers=2, heads=2,
                      bos_token_id=tokenizer.bos_token_id,
                      eos_token_id=tokenizer.eos_token_id,
                      pad_token_id=tokenizer.pad_token_id, norm_stats=stats)
    return MiniVLAForActionPrediction(cfg).eval(), tokenizer, 224


def as_prismatic_layout(model: torch.nn.Module) -> None:
    """Give the backbone OpenVLA's layout: no ``num_patches``; a timm-style
    ``featurizer.patch_embed.num_patches``."""
    tower = model.vision_backbone
    n = tower.num_patches
    del tower.num_patches
    tower.featurizer.patch_embed = torch.nn.Module()
    tower.featurizer.patch_embed.num_patches = n


def backends(model: torch.nn.Module, tokenizer, size: int) -> dict:
    """``before`` and ``after`` backends over the same model."""
    from grounder.vla.token_backend import OpenVLAFormatVLA, resize_normalize

    class Before(OpenVLAFormatVLA):
        """The old prepare_inputs: vision + projector over the batch to count patches."""

        def patches_per_image(self, pixel_values: torch.Tensor) -> int:
            with torch.no_grad():
                return int(self._core.projector(
                    self._core.vision_backbone(pixel_values)).shape[1])

    cfg = model.config
    kwargs = dict(norm_stats=cfg.norm_stats, vocab_size=cfg.text_config.vocab_size)
    transform = resize_normalize(size, cfg.image_mean, cfg.image_std)
    return {"before": Before(model, tokenizer, transform, **kwargs),
            "after": OpenVLAFormatVLA(model, tokenizer, transform, **kwargs)}


def measure(vlas: dict, layers: list[str] | None, images: np.ndarray, commands: list[str],
            repeats: int) -> dict[str, tuple[float, float, float]]:
    """Per version: (min, median) seconds per capture batch, vision-backbone calls per batch.

    The versions alternate batch by batch, so that both see the same load on a shared
    machine; the minimum is the least disturbed measurement.
    """
    from probing.hooks import LayerCapture

    calls = dict.fromkeys(vlas, 0)
    active = [""]  # the version capturing now (both backends share one model)

    def count(*_: object) -> None:
        calls[active[0]] += 1

    times: dict[str, list[float]] = {v: [] for v in vlas}
    towers = {id(vla._core.vision_backbone): vla._core.vision_backbone for vla in vlas.values()}
    handles = [tower.register_forward_hook(count) for tower in towers.values()]
    caps = {}
    try:
        for version, vla in vlas.items():
            caps[version] = LayerCapture(vla, layers).__enter__()
        for _ in range(repeats + 1):  # the first round is a warm-up
            for version, cap in caps.items():
                active[0] = version
                t0 = time.perf_counter()
                cap.capture(images, commands)
                times[version].append(time.perf_counter() - t0)
    finally:
        for cap in caps.values():
            cap.__exit__(None, None, None)
        for handle in handles:
            handle.remove()
    return {v: (min(times[v][1:]), float(np.median(times[v][1:])),
                calls[v] / (repeats + 1)) for v in vlas}


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_config(Config, argv, PROG, __doc__.splitlines()[0])
    args.set_threads()

    rows = []
    for kind in ("tiny", "vision-heavy"):
        model, tokenizer, size = build(kind)
        as_prismatic_layout(model)
        vlas = backends(model, tokenizer, size)
        images = np.random.default_rng(0).integers(0, 256, (args.batch, size, size, 3),
                                                   dtype=np.uint8)
        commands = (COMMANDS * args.batch)[: args.batch]
        for capture, layers in (("first layers", ["projector", "llm.layer.0"]),
                                ("all layers", None)):
            result = measure(vlas, layers, images, commands, args.repeats)
            for version, (fastest, median, calls) in result.items():
                rows.append({"model": kind, "capture": capture, "version": version,
                             "batch": args.batch, "vision_calls_per_batch": calls,
                             "min_seconds_per_batch": round(fastest, 4),
                             "median_seconds_per_batch": round(median, 4)})
                print(rows[-1], flush=True)
    table = pd.DataFrame(rows)
    for stat in ("min", "median"):
        wide = table.pivot_table(index=["model", "capture"], columns="version",
                                 values=f"{stat}_seconds_per_batch")
        for (model_kind, capture), row in wide.iterrows():
            mask = (table.model == model_kind) & (table.capture == capture)
            table.loc[mask, f"{stat}_after_over_before"] = round(row["after"] / row["before"], 3)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "openvla_capture_cost.csv", index=False)
    print(table.to_string(index=False))


if __name__ == "__main__":
    main()
