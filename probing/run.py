"""``python -m probing.run --task public_info``: linear probes on the frozen VLA's hidden states,
default instruction vs rewritten command (the paper's RQ4 table).

For ``--episodes`` episodes of ``--task`` (VL-Think tasks from the ``grasped`` start the
embedded MiniVLA is trained on, RL4VLA tasks from ``pick``) it renders the first frame,
runs the VLA once per (frame, prompt) with forward hooks on every layer (``vision``,
``projector``, ``llm.layer.{i}``) and probes the ground-truth ``--label`` from each layer
with standardised logistic regression, cross-validated by episode. Reported beside each
accuracy: a 95 % bootstrap interval (over episodes), the Hewitt & Liang control task and
selectivity, the majority class, the image-feature (projector) baseline, the same
architecture with random weights, and the MDL online code length (Voita & Titov).

Outputs in ``--out``: ``probe_summary.csv`` (the paper-style table at the best layer),
``probe_layers.csv`` (every layer), ``probe_results.json`` (both, plus the config, the
model, timings and peak memory), ``probe_layers.png`` (per-layer curves) and
``features/`` (the captured features as ``.npz`` shards + ``meta.csv``).

The default label is the target's position: the task-relevant distinction the VLA must
recover from the image when the instruction names an abstract symbol.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from grounder.args import ArgsError, SceneArgs, VLAArgs, arg, check_out_dir

PROG = "python -m probing.run"


@dataclass
class ProbeRunConfig(SceneArgs, VLAArgs):
    """Arguments of ``probing.run``: the episodes (:class:`grounder.args.SceneArgs`; seeds
    ``seed .. seed + episodes - 1``), the VLA (:class:`grounder.args.VLAArgs`, a white-box
    one: minivla, openvla, pi0) and the probes."""

    label: str = arg("position", "ground-truth label to probe: target, position or colour")
    rewrite_source: str = arg("oracle", "where the rewritten command comes from: oracle, "
                              "prior or grounder")
    policy: str | None = arg(None, "command-policy VLM for prior / grounder (hub id, folder; "
                             "tiny = random-init tiny Qwen-VL; default: the policy's own)")
    adapter: str | None = arg(None, "the trained grounder's LoRA folder (--rewrite-source "
                              "grounder; default: the shipped adapter)")
    layers: str = arg("all", "comma-separated stable layer names (projector,llm.layer.3), "
                      "llm for every LLM layer, or all")
    position: str = arg("last_prompt", "reduction probed: last_prompt, instruction, patches "
                        "(comma list) or all")
    episodes: int = arg(120, "number of episodes (seeds seed .. seed+episodes-1)")
    frames: str = arg("0", "frame steps per episode: 0 = the first frame; 0,10,20 adds "
                      "frames along the scripted expert's trajectory")
    folds: int = arg(5, "outer cross-validation folds (by episode)")
    batch_size: int = arg(16, "rows per forward")
    random_init: bool = arg(True, "also probe the same architecture with random weights "
                            "(--no-random-init skips it)")
    bootstrap: int = arg(1000, "bootstrap resamples for the intervals")
    threads: int = arg(1, "torch CPU threads")
    out: str = arg("outputs/probing", "output folder")

    def check(self) -> None:
        """Everything checkable before the VLA loads (raises :class:`ArgsError`)."""
        from probing.data import ProbeDataError, check_label, check_rewrite_source
        from probing.hooks import LayerError, resolve_positions

        self.check_scene()
        self.check_vla()
        for name, value, low in (("--episodes", self.episodes, 1), ("--folds", self.folds, 2),
                                 ("--batch-size", self.batch_size, 1),
                                 ("--bootstrap", self.bootstrap, 1),
                                 ("--threads", self.threads, 1)):
            if value < low:
                raise ArgsError(f"{name} must be >= {low}, got {value}")
        self.frame_steps()
        try:
            check_label(self.specs(), self.label, self.folds)
            check_rewrite_source(self.rewrite_source)
            resolve_positions(self.position)
        except (ProbeDataError, LayerError) as err:
            raise ArgsError(str(err)) from None
        if self.adapter is not None and not Path(self.adapter).is_dir():
            raise ArgsError(f"no policy adapter at {self.adapter}")
        if self.policy is not None and self.policy.startswith((".", "/", "~")) and not Path(
                self.policy).expanduser().exists():
            raise ArgsError(f"no policy model at {self.policy}")
        check_out_dir(self.out)

    def frame_steps(self) -> list[int]:
        """``--frames`` as sorted distinct steps (raises :class:`ArgsError`)."""
        try:
            steps = sorted({int(s) for s in self.frames.split(",") if s.strip()})
        except ValueError:
            raise ArgsError(f"--frames must be comma-separated step numbers, got "
                            f"{self.frames!r}") from None
        if not steps or steps[0] < 0:
            raise ArgsError(f"--frames must be steps >= 0, got {self.frames!r}")
        return steps

    def specs(self) -> list[Any]:
        """The probed episodes (no simulator)."""
        return [self.scene_spec(i) for i in range(self.episodes)]


Config = ProbeRunConfig


def load_vla(cfg: ProbeRunConfig) -> Any:
    """The VLA of ``cfg`` (kept for benchmarks/probing_memory.py: :meth:`VLAArgs.build_vla`)."""
    return cfg.build_vla()


def _peak_rss_mb() -> float:
    """Peak resident memory of this process so far (MB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def current_rss_mb() -> float:
    """Resident memory of this process now (MB; Linux ``/proc``, else the peak)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return _peak_rss_mb()


def best_layer(layers_df: Any) -> tuple[str, str]:
    """(layer, position) of the probed model's LLM layer with the best accuracy averaged
    over the prompts — one layer for both prompts, so they are compared like with like."""
    df = layers_df[(layers_df.model == "vla") & layers_df.layer.str.startswith("llm.")]
    if df.empty:
        df = layers_df[layers_df.model == "vla"]
    mean = df.groupby(["layer", "position"], sort=False).accuracy.mean()
    layer, position = mean.idxmax()
    return str(layer), str(position)


def summary_table(layers_df: Any, prompts: list[str]) -> tuple[Any, str, str]:
    """The paper-style table at the best layer, with its baselines underneath."""
    import pandas as pd

    layer, position = best_layer(layers_df)
    vla = layers_df[layers_df.model == "vla"]
    rows = []

    def add(label: str, r: Any, kind: str) -> None:
        rows.append({"prompt": label, "kind": kind, "layer": r.layer, "position": r.position,
                     "accuracy": r.accuracy, "ci_low": r.ci_low, "ci_high": r.ci_high,
                     "selectivity": r.selectivity, "control_accuracy": r.control_accuracy,
                     "mdl_bits": r.get("mdl_bits", float("nan")),
                     "compression": r.get("compression", float("nan"))})

    for prompt in prompts:
        r = vla[(vla.prompt == prompt) & (vla.layer == layer) & (vla.position == position)]
        add(prompt, r.iloc[0], "probe")
    first = vla.iloc[0]
    rows.append({"prompt": "majority class", "kind": "baseline", "layer": "", "position": "",
                 "accuracy": first.majority})
    for name in ("projector", "vision"):
        r = vla[(vla.layer == name) & (vla.prompt == prompts[0])]
        if len(r):
            add(f"image features ({name})", r.iloc[0], "baseline")
            break
    rand = layers_df[(layers_df.model == "random-init") & (layers_df.layer == layer)
                     & (layers_df.position == position)]
    for prompt in prompts:
        r = rand[rand.prompt == prompt]
        if len(r):
            add(f"random-init model, {prompt}", r.iloc[0], "baseline")
    return pd.DataFrame(rows), layer, position


def format_summary(summary: Any, title: str) -> str:
    """The table as printed: prompt | accuracy [CI] | selectivity."""
    import math

    lines = [title, f"{'prompt':<42} {'accuracy [95% CI]':<22} {'selectivity':>11}"]
    for r in summary.itertuples():
        if r.prompt == "majority class":
            lines.append("-" * 77)
        acc = f"{100 * r.accuracy:5.1f}"
        if not math.isnan(getattr(r, "ci_low", float("nan"))):
            acc += f" [{100 * r.ci_low:.1f}, {100 * r.ci_high:.1f}]"
        sel = getattr(r, "selectivity", float("nan"))
        sel_s = "" if math.isnan(sel) else f"{100 * sel:+.1f}"
        lines.append(f"{r.prompt:<42} {acc:<22} {sel_s:>11}")
    return "\n".join(lines)


def plot_layers(layers_df: Any, path: Path, title: str) -> None:
    """Per-layer accuracy (with 95 % CIs) and selectivity, one line per prompt and model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    df = layers_df.copy()
    df["series"] = df.prompt + (" · " + df.model).where(df.model != "vla", "")
    if df.position.nunique() > 1:
        df["series"] += " @ " + df.position
    order = list(dict.fromkeys(df.layer))
    df["x"] = df.layer.map({n: i for i, n in enumerate(order)})
    series = list(dict.fromkeys(df.series))
    palette = dict(zip(series, sns.color_palette("tab10", len(series))))
    style = {"hue": "series", "style": "model", "markers": True, "palette": palette,
             "dashes": {"vla": "", "random-init": (3, 2)}}
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.4))
    sns.lineplot(data=df, x="x", y="accuracy", ax=axes[0], legend=False, **style)
    for name, g in df.groupby("series"):
        axes[0].fill_between(g.x, g.ci_low, g.ci_high, alpha=0.15, color=palette[name])
    axes[0].axhline(df.majority.iloc[0], color="grey", ls=":")
    axes[0].set(ylabel="probe accuracy (95% CI)", ylim=(0, 1.02), title=title)
    sns.lineplot(data=df, x="x", y="selectivity", ax=axes[1], **style)
    axes[1].axhline(0, color="grey", lw=0.8)
    axes[1].set(ylabel="selectivity (accuracy - control)",
                title="selectivity vs control task (Hewitt & Liang)")
    for ax in axes:
        ax.set_xticks(range(len(order)), order, rotation=30, ha="right")
        ax.set_xlabel("layer")
    axes[1].plot([], [], color="grey", ls=":", label="majority class (left)")
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


class ProbeRunError(ValueError):
    """What only shows once the models load (a layer the VLA lacks, a backend without
    hookable layers, a policy that does not load, no renderer): one line, exit 2."""


def _bar(total: int, desc: str, unit: str) -> Any:
    """A tqdm bar that a log file gets too, every 30 s (every 0.5 s on a terminal)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit,
                mininterval=0.5 if sys.stderr.isatty() else 30)


def run(cfg: ProbeRunConfig) -> dict[str, Any]:
    """Probe ``cfg``'s episodes and write the outputs under ``cfg.out``.

    Returns:
        the ``probe_results.json`` document (config, best layer, summary and per-layer
        rows, the printed ``table``, timings, memory).

    Raises:
        ArgsError: bad config (one line), before any work.
        ProbeRunError: one line, before anything is written.
    """
    import pandas as pd
    import torch

    from grounder.envs import RenderBackendError, task_info
    from grounder.vla.base import VLAError, WhiteBoxVLA
    from probing.data import ProbeDataError, load_probe_data, make_command_source
    from probing.hooks import (
        FeatureWriter,
        LayerError,
        extract_features,
        random_init_like,
        resolve_layers,
        resolve_positions,
    )
    from probing.probes import probe_features

    cfg.check()
    t_start = time.perf_counter()
    torch.set_num_threads(cfg.threads)
    task = cfg.task_name()
    specs = cfg.specs()
    # ---- everything that can fail once the models load, before anything is written ----
    try:
        source = make_command_source(cfg.rewrite_source, policy=cfg.policy,
                                     adapter=cfg.adapter, vla_name=cfg.vla, seed=cfg.seed)
        vla = cfg.build_vla()
        if not isinstance(vla, WhiteBoxVLA):
            raise ProbeRunError(f"backend {cfg.vla!r} is not white-box (no hookable layers); "
                                "probing needs its hidden states: use minivla, openvla or pi0")
        layers = resolve_layers(vla, cfg.layers)
    except (VLAError, LayerError, ProbeDataError, TypeError) as err:
        raise ProbeRunError(str(err).splitlines()[0]) from None
    positions = resolve_positions(cfg.position)
    t_model = time.perf_counter()
    rss_model = current_rss_mb()

    # ---- frames and prompts ----
    try:
        with _bar(len(specs), f"render {task}", "ep") as bar:
            data = load_probe_data(task, cfg.episodes, rewrite_source=source,
                                   frame_steps=cfg.frame_steps(), progress=bar, specs=specs)
    except (RenderBackendError, ProbeDataError) as err:
        raise ProbeRunError(str(err).splitlines()[0]) from None
    t_render = time.perf_counter()
    prompts = {"default": "default instruction",
               cfg.rewrite_source: f"rewritten ({cfg.rewrite_source})"}
    commands = {"default": data.meta.instruction.tolist(),
                cfg.rewrite_source: data.meta.rewritten.tolist()}

    # ---- features: one forward per (frame, prompt) captures every layer ----
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    models = {"vla": vla}
    feats: dict[tuple[str, str], dict] = {}
    n_rows = len(data.meta)
    total = n_rows * len(prompts) * (2 if cfg.random_init else 1)
    extract_s = 0.0
    with FeatureWriter(out / "features") as writer, \
            _bar(total, "extract features", "ex") as bar:
        for model_name in ("vla", "random-init") if cfg.random_init else ("vla",):
            if model_name == "random-init":
                try:
                    models[model_name] = random_init_like(vla, seed=cfg.seed + 7919)
                except VLAError as err:
                    print(f"note: {err}; skipping the random-init baseline", file=sys.stderr)
                    break
            for prompt, cmds in commands.items():
                meta = [{"model": model_name, "prompt": prompt, "command": c, **m}
                        for c, m in zip(cmds, data.meta.to_dict("records"))]
                t0 = time.perf_counter()
                feats[(model_name, prompt)] = extract_features(
                    models[model_name], data.images, cmds, layers=layers, positions=positions,
                    batch_size=cfg.batch_size, writer=writer, meta=meta, progress=bar)
                extract_s += time.perf_counter() - t0
    models.pop("random-init", None)
    t_extract = time.perf_counter()

    # ---- probes ----
    y = data.labels(cfg.label)
    groups = data.groups
    types = data.labels("target")  # the control task's concept types
    rows = []
    n_sets = sum(len(f) for f in feats.values())
    with _bar(n_sets, f"probe {cfg.label}", "probe") as bar:
        for (model_name, prompt), fset in feats.items():
            # image-only layers do not depend on the prompt: probe them once per model
            if prompt != "default":
                fset = {k: v for k, v in fset.items() if k[0] not in ("vision", "projector")}
                bar.update(len(feats[(model_name, prompt)]) - len(fset))
            for r in probe_features(fset, y, groups, types, n_splits=cfg.folds, seed=cfg.seed,
                                    n_boot=cfg.bootstrap, progress=bar):
                layer, position = r.pop("key")
                rows.append({"model": model_name, "prompt": prompt, "layer": layer,
                             "position": position, **r})
    layers_df = pd.DataFrame(rows)
    # copy the image-only rows to every prompt so each per-layer curve is complete
    img = layers_df[layers_df.layer.isin(["vision", "projector"])]
    for prompt in prompts:
        if prompt != "default":
            layers_df = pd.concat([layers_df, img.assign(prompt=prompt)], ignore_index=True)
    order = {n: i for i, n in enumerate(layers)}
    layers_df = layers_df.assign(_o=layers_df.layer.map(order)).sort_values(
        ["model", "prompt", "position", "_o"], ascending=[False, True, True, True]).drop(
        columns="_o").reset_index(drop=True)
    layers_df["prompt"] = layers_df.prompt.map(prompts)
    summary, layer, position = summary_table(layers_df, list(prompts.values()))
    t_probe = time.perf_counter()

    # ---- outputs ----
    name = task_info(task).name
    desc = vla.describe()
    model_label = f"{cfg.vla} ({desc.get('checkpoint')})"
    title = (f"{name} · label {cfg.label} · {model_label} · best layer {layer} @ {position} "
             f"· {cfg.episodes} episodes, {cfg.folds}-fold by episode")
    text = format_summary(summary, title)
    summary.to_csv(out / "probe_summary.csv", index=False)
    layers_df.to_csv(out / "probe_layers.csv", index=False)
    plot_layers(layers_df, out / "probe_layers.png", f"{name}: probing '{cfg.label}'")
    wall = time.perf_counter() - t_start
    result = {
        "config": asdict(cfg), "episode_start": str(data.meta.start.iloc[0]), "vla": desc,
        "best_layer": layer, "best_position": position,
        "labels": sorted(set(y.tolist())), "n_examples": n_rows,
        "summary": summary.to_dict("records"), "layers": layers_df.to_dict("records"),
        "table": text,
        "timing_s": {"load_model": t_model - t_start, "render": t_render - t_model,
                     "extract": t_extract - t_render, "probe": t_probe - t_extract,
                     "total": wall},
        "extraction_examples_per_s": total / extract_s if extract_s > 0 else None,
        "peak_rss_mb": _peak_rss_mb(), "rss_after_model_mb": rss_model,
    }
    (out / "probe_results.json").write_text(json.dumps(result, indent=2, default=_json))
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2, nothing written)."""
    from grounder.args import parse_config

    cfg = parse_config(ProbeRunConfig, argv, PROG, __doc__)
    try:
        result = run(cfg)
    except ProbeRunError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    import pandas as pd

    print(result["table"])
    pd.set_option("display.width", 200)
    show = pd.DataFrame(result["layers"])[[
        "model", "prompt", "layer", "position", "accuracy", "ci_low", "ci_high",
        "control_accuracy", "selectivity", "mdl_bits", "compression"]]
    print("\nper layer:")
    print(show.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(f"\nwall {result['timing_s']['total']:.0f} s · peak RSS "
          f"{result['peak_rss_mb']:.0f} MB · extraction "
          f"{result['extraction_examples_per_s'] or 0:.0f} examples/s · outputs in {cfg.out}/")
    return 0


def _json(v: Any) -> Any:
    """JSON fallback for numpy scalars and tuples."""
    if hasattr(v, "item"):
        return v.item()
    return str(v)


if __name__ == "__main__":
    sys.exit(main())
