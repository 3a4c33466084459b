"""Probing memory and speed: peak RSS vs (model RSS + kept features), extraction examples/s.

    python benchmarks/probing_memory.py                       # shipped MiniVLA
    python benchmarks/probing_memory.py --checkpoint tiny     # random-init tiny MiniVLA

For each batch size, ``--examples`` synthetic (image, command) rows go through
:func:`probing.hooks.extract_features` with every layer and every position hooked, and
the number of language-model forwards is counted (one per batch: all layers from one
forward). The peak RSS of the extraction (``VmHWM``, reset through
``/proc/self/clear_refs`` after a warm-up batch of the same size) is compared with the
process's RSS before it plus the bytes of the features kept (the issue's bound: peak <=
1.2 x (model + features)). Each batch size runs twice (a fresh process's first pass over
new inputs, then the steady state). Without :func:`probing.hooks.release_freed_memory`
(glibc's ``malloc_trim`` after every batch) the first pass grew RSS once by ~150-250 MB
that glibc kept in its heap; the ratio at large batches is the forward's own activations.
A reference row keeps ``output_hidden_states`` instead of hooks, to show what the hooks
save. Writes ``probing_memory.csv`` under ``--out``.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import ThreadArgs, VLAArgs, arg, parse_config
from grounder.memory import reset_peak, rss_mb

PROG = "python benchmarks/probing_memory.py"


@dataclass
class Config(VLAArgs, ThreadArgs):
    """Arguments of ``python benchmarks/probing_memory.py`` (each field is a flag): the VLA
    (:class:`grounder.args.VLAArgs`, as probing.run's) and the measurement."""

    examples: int = arg(512, "synthetic (image, command) rows per batch size")
    batches: str = arg("1,16,64", "comma-separated batch sizes")
    out: str = arg("benchmarks/results", "folder of probing_memory.csv")

    def check(self) -> None:
        """Bad input -> :class:`grounder.args.ArgsError`."""
        self.check_vla()


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_config(Config, argv, PROG, __doc__)

    import torch

    a.set_threads()
    from probing.hooks import extract_features

    vla = a.build_vla()
    size = getattr(getattr(vla, "model", None), "config", None)
    size = size.vision_config.image_size if size is not None else 128
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (a.examples, size, size, 3), dtype=np.uint8)
    words = ["wifi", "stop", "red", "blue", "left", "right", "elevator", "toilet"]
    commands = [f"put the carrot on the {rng.choice(words)} board on the {rng.choice(words)}"
                for _ in range(a.examples)]
    extract_features(vla, images[:2], commands[:2])  # warm-up (lazy allocations)
    lm = vla._core.language_model if hasattr(vla, "_core") else None
    calls: list[int] = []
    if lm is not None:
        lm.register_forward_pre_hook(lambda *args: calls.append(1))
    rows = []
    for b in [int(x) for x in a.batches.split(",")]:
        # "model RSS" = a process that has loaded the model and run one batch of this size
        # (the allocator's working set for one forward is part of serving the model)
        extract_features(vla, images[:b], commands[:b], batch_size=b)
        for run in (1, 2):  # pass 2: glibc's arenas already hold pass 1's freed blocks
            gc.collect()
            model_rss = rss_mb()
            reset_peak()
            calls.clear()
            t = time.perf_counter()
            feats = extract_features(vla, images, commands, batch_size=b)
            dt = time.perf_counter() - t
            peak = rss_mb("VmHWM")
            kept = sum(v.nbytes for v in feats.values()) / 2**20
            rows.append({"mode": "hooks", "pass": run, "batch": b, "examples": a.examples,
                         "layers": len({k[0] for k in feats}),
                         "positions": len({k[1] for k in feats}), "forwards": len(calls),
                         "examples_per_s": a.examples / dt, "model_rss_mb": model_rss,
                         "kept_features_mb": kept, "peak_rss_mb": peak,
                         "ratio": peak / (model_rss + kept)})
            del feats
    if hasattr(vla, "forward_inputs"):
        # reference: whole-sequence hidden states of every layer, kept for every example
        b = max(int(x) for x in a.batches.split(","))
        vla.forward_inputs(vla.prepare_inputs(images[:b], commands[:b]))
        gc.collect()
        model_rss = rss_mb()
        reset_peak()
        t = time.perf_counter()
        kept_hs = []
        for i in range(0, a.examples, b):
            out = vla.forward_inputs(vla.prepare_inputs(images[i:i + b], commands[i:i + b]))
            kept_hs.append(torch.stack(out.hidden_states[1:]).float().numpy())
            del out
        dt = time.perf_counter() - t
        peak = rss_mb("VmHWM")
        kept = sum(h.nbytes for h in kept_hs) / 2**20
        rows.append({"mode": "output_hidden_states (reference)", "pass": 1, "batch": b,
                     "examples": a.examples, "examples_per_s": a.examples / dt,
                     "model_rss_mb": model_rss, "kept_features_mb": kept, "peak_rss_mb": peak,
                     "ratio": peak / (model_rss + kept)})
        del kept_hs
    df = pd.DataFrame(rows)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "probing_memory.csv", index=False)
    print(f"{a.vla} ({vla.describe().get('checkpoint')}), {a.examples} examples")
    print(df.to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    hooks = df[df["mode"] == "hooks"]
    one_forward = bool((hooks.forwards == np.ceil(a.examples / hooks.batch)).all())
    print(f"one forward per batch: {one_forward}")
    for batch, g in hooks.groupby("batch"):
        print(f"batch {batch}: peak <= 1.2 x (model + kept features) on both passes: "
              f"{bool((g.ratio <= 1.2).all())} (max {g.ratio.max():.2f})")


if __name__ == "__main__":
    main()
