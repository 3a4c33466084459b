"""Exact token divergences vs estimating the same distributions by sampling.

    python benchmarks/aliasing_speed.py --frames 1 --commands 6 --samples 16,64,256,1024

Both sides serve the same job: the per-dimension action distributions of every
(observation, command) of an aliasing table (observations of the shape/test/grasped/0
reference trajectory, commands from :func:`aliasing.commands.build_command_set`).

- **exact**: :func:`aliasing.measure.token_distributions`: one greedy decode per frame for the
  shared prefix plus one batched teacher-forced forward for all (frame, command) rows.
- **sampling**: ``S`` sampled action-token sequences per (frame, command) from
  ``_decode_tokens(..., temperature=1)`` (batched, KV-cached), histogrammed per dimension.

Accuracy is compared where both estimate the same distribution: dimension 0 (no prefix;
later sampled dimensions are marginals over sampled prefixes, not the teacher-forced
conditionals). ``tv_dim0`` is the mean total variation between the sampled and the exact
distribution, ``js_err_dim0`` the mean absolute error of the pairwise JS matrix. The
headline speed-up is at the smallest ``S`` whose ``tv_dim0 <= --tv-target``.
Writes ``aliasing_speed.csv`` / ``.png`` under ``--out``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aliasing.run import MiniVLAWeightsArgs
from grounder.args import arg, parse_benchmark

PROG = "python benchmarks/aliasing_speed.py"


@dataclass
class Config(MiniVLAWeightsArgs):
    """Arguments of ``python benchmarks/aliasing_speed.py`` (each field is a flag)."""

    frames: int = arg(1, "K frames besides the first")
    commands: int = arg(6, "commands of the command set compared (its first ones)")
    samples: str = arg("16,64,256,1024", "comma-separated sample counts S of the sampling "
                       "side")
    repeats: int = arg(3, "timing repeats of the exact path")
    tv_target: float = arg(0.05, "total variation (dimension 0) the headline speed-up's S "
                           "must reach")
    out: str = arg("benchmarks/results", "folder of aliasing_speed.csv and .png")


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_benchmark(Config, argv, PROG, __doc__)

    import pandas as pd
    import seaborn as sns
    import torch

    from aliasing import divergence as dv
    from aliasing.commands import build_command_set
    from aliasing.measure import reference_observations, token_distributions
    from grounder.envs import sample_spec

    vla = a.load_minivla()
    spec = sample_spec("shape", 0, "test", "grasped")
    frames = reference_observations(spec, a.frames).frames
    cmds = [c.text for c in build_command_set(spec)][: a.commands]
    n_f, n_c = len(frames), len(cmds)
    token_distributions(vla, frames[:1], cmds[:2])  # warm-up (first-call allocations)

    times = []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        exact, _ = token_distributions(vla, frames, cmds)
        times.append(time.perf_counter() - t0)
    t_exact = float(np.median(times))
    n_values = exact.shape[-1]

    def js_dim0(probs: np.ndarray) -> np.ndarray:  # (F, C, V) -> (F, C, C)
        return dv.js(probs[:, :, None], probs[:, None, :])

    exact_js = js_dim0(exact[:, :, 0])
    rows = [{"method": "exact", "samples": 0, "seconds": t_exact, "tv_dim0": 0.0,
             "js_err_dim0": 0.0, "rows": n_f * n_c}]
    gen = torch.Generator().manual_seed(0)
    for s in [int(x) for x in a.samples.split(",")]:
        images = np.repeat(frames, n_c * s, axis=0)
        commands = [c for _ in range(n_f) for c in cmds for _ in range(s)]
        t0 = time.perf_counter()
        tokens = np.concatenate([
            vla._decode_tokens(images[i:i + vla.max_batch], commands[i:i + vla.max_batch], 1.0,
                               gen) for i in range(0, len(images), vla.max_batch)])
        bins = vla.tokens_to_bins(tokens).reshape(n_f, n_c, s, -1)
        hist = np.zeros((n_f, n_c, bins.shape[-1], n_values))
        for d in range(bins.shape[-1]):
            for f in range(n_f):
                for c in range(n_c):
                    hist[f, c, d] = np.bincount(bins[f, c, :, d], minlength=n_values) / s
        seconds = time.perf_counter() - t0
        rows.append({"method": "sampling", "samples": s, "seconds": seconds,
                     "tv_dim0": float(dv.tv(hist[:, :, 0], exact[:, :, 0]).mean()),
                     "js_err_dim0": float(np.abs(js_dim0(hist[:, :, 0]) - exact_js).mean()),
                     "rows": n_f * n_c * s})
        print(rows[-1])
    df = pd.DataFrame(rows)
    df["speedup_of_exact"] = df["seconds"] / t_exact
    df["checkpoint"] = str(vla.describe().get("checkpoint"))
    df["frames"], df["commands"] = n_f, n_c
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "aliasing_speed.csv", index=False)
    samp = df[df.method == "sampling"]
    ok = samp[samp.tv_dim0 <= a.tv_target]
    fig, axes = __import__("matplotlib.pyplot").pyplot.subplots(1, 2, figsize=(10, 3.8))
    sns.lineplot(data=samp, x="samples", y="seconds", marker="o", ax=axes[0],
                 label="sampling (_decode_tokens, T=1)")
    axes[0].axhline(t_exact, color="crimson", ls="--", label="exact (one teacher-forced pass)")
    axes[0].set(xscale="log", yscale="log", xlabel="samples per (frame, command)",
                title=f"{n_f} frames x {n_c} commands")
    axes[0].legend(fontsize=8)
    sns.lineplot(data=samp, x="samples", y="tv_dim0", marker="o", ax=axes[1])
    axes[1].axhline(a.tv_target, color="grey", ls=":", label="accuracy target")
    axes[1].set(xscale="log", yscale="log", ylabel="TV(sampled, exact), dim 0",
                xlabel="samples per (frame, command)", title="sampling error (exact: 0)")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "aliasing_speed.png", dpi=110)
    print(df.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    if len(ok):
        best = ok.iloc[0]
        print(f"speed-up at S={int(best.samples)} (TV {best.tv_dim0:.3f} <= {a.tv_target}): "
              f"{best.speedup_of_exact:.1f}x  [{df.checkpoint.iloc[0]}]")
    else:
        print(f"no S reached TV <= {a.tv_target}; at S={int(samp.samples.max())} the exact path "
              f"is {samp.speedup_of_exact.iloc[-1]:.1f}x faster [{df.checkpoint.iloc[0]}]")


if __name__ == "__main__":
    main()
