"""Probing that tells the scene from the words, on the shipped MiniVLA: the controls of
``probing.run``, the activation-patching heat-map and closed loop of ``probing.patch``, and
the concept erasure of ``probing.erase``.

    python benchmarks/probing_controls.py --episodes 24 --rollouts 12

Each stage runs its command line in its own process (so each reports its own peak memory),
one torch thread, one simulator:

1. ``probing.run --task public_info`` on ``--episodes`` episodes, twice: the default
   (``--label position --rewrite-source truth:colour``: the command names the board's
   colour, never its place) and ``--rewrite-source oracle`` (colour + place: the position
   is spelt in the words). Figures: the controls at the best layer — text-only,
   prompt-swap image vs command label, the shuffled-label null band — and the table's
   verdict in words;
2. ``probing.patch``: the layer x position-group map of recovered KL on the first frames of
   ``--episodes`` episodes (A names a distractor board, B the target), then ``--rollouts``
   held-out episodes closed loop: A, B, and A with the best patch at every step;
3. ``probing.erase``: position erased (LEACE) at the layer whose probe reads it best, under
   the oracle command (colour + place) and under ``truth:place`` (the place word is the
   only cue): held-out probe accuracy before / after vs the majority class, the action KL
   to the unerased run, closed-loop success of ``--rollouts`` held-out episodes;
4. memory: one patching sweep of the first frames of ``--episodes`` episodes (all layers x
   4 position groups), peak RSS against (RSS before + B's states the sweep keeps), a fresh
   process's first sweep and the steady state, for each of :data:`MEMORY_VARIANTS` side by
   side, each in its own process: the sweep before its memory fix (B's whole layer outputs,
   logits at every position, groups x all frames per forward), the lean sweep in one
   forward per layer, and the lean sweep in chunks (``probing.patch``'s default). Also the
   largest difference of each variant's recovered KL from the first's (they must agree).

Writes under ``--out``: ``probing_controls.csv`` (both tables) + ``probing_controls.png``,
``probing_layers.png`` (the default run's per-layer curves), ``probing_patch_recovered.csv``
+ ``probing_patch_heatmap.png``, ``probing_patch_success.csv``, ``probing_erasure.csv`` +
``probing_erasure.png`` (oracle) / ``probing_erasure_place.png``, ``probing_bench.csv`` (per
stage: wall time, peak RSS) and ``probing_patch_memory.csv`` (the memory stage).
"""

from __future__ import annotations

import argparse
import gc
import json
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import arg, parse_config
from grounder.memory import reset_peak, rss_mb

PROG = "python benchmarks/probing_controls.py"

SOURCES = ("truth:colour", "oracle")
ERASE_SOURCES = ("oracle", "truth:place")
"""Erasure under the oracle command (colour + place) and under truth:place (the place word
is the only cue to the target)."""
BARS = (("probe", "{rew}"), ("text-only", "text-only (grey frame), {rew}"),
        ("swap: image's label", "prompt-swap, image's label, {rew}"),
        ("swap: command's label", "prompt-swap, command's label, {rew}"),
        ("shuffled labels (null)", "shuffled labels, {rew}"))
MEMORY_VARIANTS = {
    "before": "one forward per layer over groups x all frames; B's whole layer outputs "
              "kept; logits at every position",
    "lean, one forward per layer": "one forward per layer over groups x all frames; B's "
                                   "states at the patched positions only; logits at the 7 "
                                   "action positions only",
    "lean, chunked (default)": "as lean, frames in chunks of batch_size // groups "
                               "(probing.patch's default batch_size)",
}
"""The patching sweep's memory, measured side by side (each variant in a fresh process)."""


@dataclass
class Config:
    """Arguments of ``python benchmarks/probing_controls.py`` (each field is a flag;
    ``--memory-variant`` is internal: the memory stage runs this script once per variant)."""

    episodes: int = arg(24, "public_info episodes of every stage")
    rollouts: int = arg(12, "held-out closed-loop episodes of probing.patch and probing.erase")
    folds: int = arg(3, "cross-validation folds of probing.run and probing.erase")
    permutations: int = arg(100, "label permutations of probing.run's shuffled-label null")
    stages: str = arg("run,patch,erase,memory", "comma-separated stages: run, patch, erase, "
                      "memory")
    work: str = arg("outputs/probing_bench", "each stage's own outputs")
    out: str = arg("benchmarks/results", "folder of the tables and figures")
    memory_variant: str | None = arg(None, argparse.SUPPRESS, choices=list(MEMORY_VARIANTS))


def stage(name: str, module: str, args: list[str], work: Path) -> tuple[dict, float]:
    """Run one CLI in its own process; returns its results JSON and wall time."""
    out = work / name
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", module, *args, "--out", str(out)],
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{module} failed:\n{proc.stderr[-3000:]}")
    print(proc.stdout)
    result = next(out.glob("*_results.json"))
    return json.loads(result.read_text()), wall


def plot_controls(table: pd.DataFrame, path: Path) -> None:
    """Per rewrite source, the rewritten row's probe and its controls at the best layer."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SOURCES), figsize=(6.2 * len(SOURCES), 4.6), sharey=True)
    for ax, source in zip(axes, SOURCES):
        t = table[table.rewrite_source == source].set_index("prompt")
        rew = f"rewritten ({source})"
        names, vals, lo, hi = [], [], [], []
        for label, row in BARS:
            r = t.loc[row.format(rew=rew)]
            names.append(label)
            vals.append(r.accuracy)
            lo.append(r.accuracy - r.ci_low)
            hi.append(r.ci_high - r.accuracy)
        colours = ["tab:blue", "tab:grey", "tab:green", "tab:red", "tab:purple"]
        ax.bar(range(len(vals)), vals, yerr=[lo, hi], capsize=4, color=colours)
        ax.axhline(t.loc["majority class"].accuracy, color="k", ls=":", label="majority class")
        ax.set_xticks(range(len(vals)), names, rotation=25, ha="right")
        verdict = t.loc[rew].reads.split(" (")[0]
        ax.set(ylim=(0, 1.05), title=f"{rew} @ {t.loc[rew].layer}\nreads {verdict}")
        ax.legend(fontsize=8, loc="upper right")
    axes[0].set_ylabel("probe accuracy on 'position' (95% CI; null: 95% band)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def sweep_before(vla, images, cmd_a, cmd_b, layers, groups):
    """The sweep as it ran before its memory fix, kept here to measure it beside the new
    one: returns ``({(layer, group): KL(A patched || B)}, KL(A || B), bytes kept)``."""
    import torch

    from probing.hooks import release_freed_memory
    from probing.patch import (
        _index,
        capture_states,
        group_positions,
        joint_kl,
        patched_distributions,
    )

    positions = {g: group_positions(vla, images, cmd_a, cmd_b, g) for g in groups}
    prefix = vla.greedy_prefix(images, cmd_a)
    p_a = vla.action_distributions(images, cmd_a, prefix)
    p_b, states_b = capture_states(vla, images, cmd_b, prefix, layers)
    kl_ab = joint_kl(p_a, p_b)
    n = len(images)
    index = [_index(positions[g], row_offset=k * n) for k, g in enumerate(groups)]
    index = tuple(torch.cat([ix[j] for ix in index]) for j in range(4))
    kl = {}
    for layer in layers:
        probs = patched_distributions(vla, np.concatenate([images] * len(groups)),
                                      cmd_a * len(groups),
                                      np.concatenate([prefix] * len(groups)),
                                      {layer: (states_b[layer], index)})
        release_freed_memory()
        for k, g in enumerate(groups):
            kl[layer, g] = joint_kl(probs[k * n:(k + 1) * n], p_b)
    return kl, kl_ab, sum(v.nbytes for v in states_b.values())


def patch_memory(n: int, variant: str) -> list[dict]:
    """Peak RSS of one patching sweep (``variant`` of :data:`MEMORY_VARIANTS`) vs (RSS
    before + the states it keeps of B), twice: a fresh process's first sweep, then the
    steady state. Also the recovered KL per (layer, group), to check the variants agree."""
    import inspect

    import torch

    from grounder.vla.base import load_vla
    from probing.data import episode_specs
    from probing.patch import GROUPS, command_pairs, group_positions, patch_sweep

    torch.set_num_threads(1)
    vla = load_vla("minivla")
    size = vla.model.config.vision_config.image_size
    kept_specs, cmd_a, cmd_b = command_pairs(vla, episode_specs("public_info", n))
    images = np.random.default_rng(0).integers(0, 256, (len(kept_specs), size, size, 3),
                                               dtype=np.uint8)
    layers = [k for k in vla.layer_modules() if k.startswith("llm.")]
    groups = list(GROUPS)
    default_batch = inspect.signature(patch_sweep).parameters["batch_size"].default
    batch = {"before": None, "lean, one forward per layer": len(groups) * len(images),
             "lean, chunked (default)": default_batch}[variant]
    d = vla.model.config.text_config.hidden_size
    forwards: list[int] = []
    vla.model.register_forward_pre_hook(lambda *args: forwards.append(1))

    def sweep(imgs, a, b):
        if batch is None:
            kl, kl_ab, kept = sweep_before(vla, imgs, a, b, layers, groups)
            return {k: 1 - v.sum() / kl_ab.sum() for k, v in kl.items()}, kept
        rows = patch_sweep(vla, imgs, a, b, batch_size=batch)
        sums = rows.groupby(["layer", "group"])[["kl_ab", "kl_patched"]].sum()
        # B's states at the patched positions, for the largest chunk of frames
        chunk = max(1, batch // len(groups))
        sizes = np.zeros(len(imgs), dtype=int)
        for g in groups:
            sizes += [len(dst) for dst, _ in group_positions(vla, imgs, a, b, g)]
        most = max(sizes[i:i + chunk].sum() for i in range(0, len(imgs), chunk))
        return ({k: 1 - r.kl_patched / r.kl_ab for k, r in sums.iterrows()},
                int(most) * d * 4 * len(layers))

    sweep(images[:2], cmd_a[:2], cmd_b[:2])  # warm-up (lazy allocations)
    rows = []
    for rep in (1, 2):
        gc.collect()
        model_rss = rss_mb()
        reset_peak()
        forwards.clear()
        t0 = time.perf_counter()
        recovered, kept = sweep(images, cmd_a, cmd_b)
        seconds = time.perf_counter() - t0
        peak = rss_mb("VmHWM")
        kept_mb = kept / 2**20
        rows.append({"variant": variant, "pass": rep, "frames": len(images),
                     "layers": len(layers), "groups": len(groups),
                     "batch_rows": batch or len(groups) * len(images),
                     "teacher_forced_forwards": len(forwards), "seconds": seconds,
                     "model_rss_mb": model_rss, "kept_states_mb": kept_mb,
                     "peak_rss_mb": peak, "peak_growth_mb": peak - model_rss,
                     "ratio": peak / (model_rss + kept_mb),
                     "recovered": {f"{k[0]}@{k[1]}": float(v) for k, v in recovered.items()}})
    return rows


def memory_stage(n: int) -> pd.DataFrame:
    """Every :data:`MEMORY_VARIANTS` in its own fresh process, side by side; adds the
    largest difference of each variant's recovered KL from the first one's."""
    rows = []
    for variant in MEMORY_VARIANTS:
        proc = subprocess.run([sys.executable, __file__, "--memory-variant", variant,
                               "--episodes", str(n)], capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"memory variant {variant!r} failed:\n{proc.stderr[-3000:]}")
        rows += json.loads(proc.stdout.strip().splitlines()[-1])
    ref = rows[0]["recovered"]
    for r in rows:
        rec = r.pop("recovered")
        r["recovered_max_abs_diff"] = max(abs(rec[k] - ref[k]) for k in ref)
    return pd.DataFrame(rows)


def episode_flags(a: Config, folds: bool = True) -> list[str]:
    """The flags every stage shares: the same public_info episodes (and CV folds)."""
    return ["--task", "public_info", "--episodes", str(a.episodes),
            *(["--folds", str(a.folds)] if folds else [])]


def controls_stage(a: Config, work: Path, out: Path, timing: list) -> None:
    """Stage 1: probing.run with its controls, under both rewrite sources."""
    tables = []
    for source in SOURCES:
        name = "run_" + source.replace(":", "_")
        res, wall = stage(name, "probing.run", [
            *episode_flags(a), "--rewrite-source", source, "--bootstrap", "500",
            "--permutations", str(a.permutations)], work)
        timing.append({"stage": f"probing.run ({source})", "wall_s": wall,
                       "peak_rss_mb": res["peak_rss_mb"], "episodes": res["n_episodes"],
                       "dropped": res["dropped_episodes"]})
        tables.append(pd.DataFrame(res["summary"]).assign(
            rewrite_source=source, best_layer=res["best_layer"],
            episodes=res["n_episodes"], dropped=res["dropped_episodes"]))
        if source == SOURCES[0]:
            shutil.copy(work / name / "probe_layers.png", out / "probing_layers.png")
    controls = pd.concat(tables, ignore_index=True)
    cols = ["rewrite_source", "prompt", "kind", "layer", "position", "accuracy", "ci_low",
            "ci_high", "selectivity", "control_accuracy", "vs_random_init", "reads",
            "episodes", "dropped"]
    controls[cols].to_csv(out / "probing_controls.csv", index=False)
    plot_controls(controls, out / "probing_controls.png")


def patch_stage(a: Config, work: Path, out: Path, timing: list) -> None:
    """Stage 2: probing.patch, heat-map and closed loop."""
    res, wall = stage("patch", "probing.patch", [
        *episode_flags(a, folds=False), "--rollouts", str(a.rollouts)], work)
    timing.append({"stage": "probing.patch", "wall_s": wall, "peak_rss_mb": res["peak_rss_mb"],
                   "episodes": res["n_frames"], "dropped": res["dropped_episodes"],
                   "sweep_s": res["timing_s"]["sweep"],
                   "sweep_rss_growth_mb": res["rss_after_sweep_mb"] - res["rss_before_sweep_mb"]})
    shutil.copy(work / "patch" / "patch_recovered.csv", out / "probing_patch_recovered.csv")
    shutil.copy(work / "patch" / "patch_heatmap.png", out / "probing_patch_heatmap.png")
    success = pd.DataFrame(res["success"]).assign(
        best_layer=res["best"]["layer"], best_group=res["best"]["group"],
        best_recovered=res["best"]["recovered"])
    success.to_csv(out / "probing_patch_success.csv", index=False)


def erase_stage(a: Config, work: Path, out: Path, timing: list) -> None:
    """Stage 3: probing.erase under each of ERASE_SOURCES."""
    rows = []
    for source in ERASE_SOURCES:
        name = "erase_" + source.replace(":", "_")
        res, wall = stage(name, "probing.erase", [
            *episode_flags(a), "--source", source, "--rollouts", str(a.rollouts)], work)
        timing.append({"stage": f"probing.erase ({source})", "wall_s": wall,
                       "peak_rss_mb": res["peak_rss_mb"], "episodes": res["n_fit_episodes"],
                       "dropped": np.nan})
        part = [{"measure": f"probe accuracy @ {r['position']}, {when}", "value": r[when],
                 "ci_low": r[f"{when}_low"], "ci_high": r[f"{when}_high"]}
                for r in res["probe"] for when in ("before", "after")]
        part += [{"measure": f"majority class @ {r['position']}", "value": r["majority"]}
                 for r in res["probe"]]
        part.append({"measure": "action KL(unerased || erased), nats",
                     "value": res["kl_mean"], "ci_low": res["kl_ci"][0],
                     "ci_high": res["kl_ci"][1]})
        part.append({"measure": "greedy action changed (fraction of held-out frames)",
                     "value": res["greedy_changed"]})
        part += [{"measure": f"closed-loop success: {r['row']}", "value": r["success"],
                  "ci_low": r["ci_low"], "ci_high": r["ci_high"], "episodes": r["episodes"]}
                 for r in res["success"]]
        rows += [{"source": source, "layer": res["layer"], **r} for r in part]
        suffix = "" if source == ERASE_SOURCES[0] else "_" + source.split(":")[-1]
        shutil.copy(work / name / "erase_effect.png", out / f"probing_erasure{suffix}.png")
    pd.DataFrame(rows).to_csv(out / "probing_erasure.csv", index=False)


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_config(Config, argv, PROG, __doc__)
    work, out = Path(a.work), Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    stages = set(a.stages.split(","))
    timing = []
    if a.memory_variant:
        print(json.dumps(patch_memory(a.episodes, a.memory_variant)))
        return
    if "memory" in stages:
        mem = memory_stage(a.episodes)
        mem.to_csv(out / "probing_patch_memory.csv", index=False)
        print(mem.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
        for variant, g in mem.groupby("variant", sort=False):
            print(f"{variant}: peak <= 1.2 x (model + kept states) on both passes: "
                  f"{bool((g.ratio <= 1.2).all())} (max {g.ratio.max():.2f})")
    if stages == {"memory"}:
        return

    for name, fn in (("run", controls_stage), ("patch", patch_stage),
                     ("erase", erase_stage)):
        if name in stages:
            fn(a, work, out, timing)
    pd.DataFrame(timing).to_csv(out / "probing_bench.csv", index=False)
    print(pd.DataFrame(timing).to_string(index=False))


if __name__ == "__main__":
    main()
