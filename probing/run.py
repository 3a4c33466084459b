"""``python -m probing.run --task public_info``: linear probes on the frozen VLA's hidden states,
default instruction vs rewritten command, with the controls that tell whether a probe reads
the scene or the words of the prompt.

For ``--episodes`` episodes of ``--task`` (VL-Think tasks from the ``grasped`` start the
embedded MiniVLA is trained on, RL4VLA tasks from ``pick``) it renders the first frame,
runs the VLA once per (frame, prompt) with forward hooks on every layer (``vision``,
``projector``, ``llm.layer.{i}``) and probes ``--label`` from each layer with standardised
logistic regression, cross-validated by episode.

**What the default measures.** ``--label position --rewrite-source truth:colour``: the
rewritten command names the target board by its colour only ("put the carrot on the blue
board"), never by its place, so a probe that decodes the board's image position from the
state under that command reads it from the scene — the VLA has found the named board in
the image — not from the words. (Episodes where the colour does not single the target out
are dropped and counted.) Under ``--rewrite-source oracle`` (colour + place) the position
is spelt in the prompt and the row measures that, which the controls below show.

**Labels** (``--label``):

- ``position``: the target's image position (left / center / right); ``target``: its
  concept; ``colour``, ``shape``: its colour and shape label. Which of them the prompt
  spells depends on ``--rewrite-source``: ``truth:colour`` / ``truth:shape`` name the target
  by that dimension only, ``oracle`` by colour + place, ``prior`` / ``grounder`` are the
  command policy's rewrite; the default-instruction row is always the raw instruction (it
  names the concept, so ``colour`` / ``shape`` under it are the concept's, readable from the
  words where the task ties them to the concept);
- ``action_lateral``: the sign of the VLA's own upcoming lateral move under the row's
  command (left / right / still), ``action_gripper``: its gripper bin (open / close) — does
  the state encode what the model is about to do. Labelled per prompt, from the VLA's
  greedy action on the same (frame, command).

**Rows of the table** (and curves of the figure), each saying in words whether it reads
the scene or the words:

- the probes (default instruction, rewritten), with a 95 % bootstrap interval (over
  episodes), the MDL online code length (Voita & Titov), and, beside the Hewitt & Liang
  control task's selectivity, the accuracy minus the same architecture's with random
  weights;
- *majority class*, *image features* (the projector: the image without the command) and
  the *random-init model* (same architecture, random weights);
- *text-only*: the same command with a mid-grey frame, probed on its own: what the words
  alone give;
- *prompt-swap*: each command paired with the frame of another held-out episode whose label
  differs; the probe trained on matched pairs predicts the **image's** label (it reads the
  scene) or the **command's** (it reads the words);
- *shuffled labels*: probes trained on labels permuted within each training split; the
  permutation null's mean and 95 % band (``--permutations``), at the best layer.

The control task (selectivity) draws one random label per target (concept, position) —
not per concept: the raw instruction names the concept, so a per-concept control was read
off the prompt; no prompt names both (see :func:`probing.data.control_types`). The table
reports trained-minus-random-init and the prompt-swap beside it as well.

Outputs in ``--out``: ``probe_summary.csv`` (the table at the best layer),
``probe_layers.csv`` (every layer, probe and control rows, column ``variant``),
``probe_results.json`` (both, plus the config, the model, the dropped episodes, the
permutation nulls, timings and peak memory), ``probe_layers.png`` (per-layer curves:
probes, controls, selectivity) and ``features/`` (the captured features as ``.npz`` shards
+ ``meta.csv``, one row per (model, prompt, variant, frame)).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from grounder.args import ArgsError, SceneVLAArgs, arg, check_out_dir
from grounder.memory import peak_rss_mb, rss_mb

PROG = "python -m probing.run"
GREY = 128
"""The text-only control's frame: every pixel mid-grey."""
PROBE, TEXT_ONLY = "probe", "text-only"
SWAP_IMAGE, SWAP_COMMAND = "prompt-swap: image label", "prompt-swap: command label"
VARIANTS: tuple[str, ...] = (PROBE, TEXT_ONLY, SWAP_IMAGE, SWAP_COMMAND)
"""``variant`` of a per-layer row: the probe itself or one of its controls."""
MARGIN = 0.15
"""How much more often the prompt-swap must follow one side to say it reads that side."""


@dataclass
class ProbeRunConfig(SceneVLAArgs):
    """Arguments of ``probing.run``: the episodes (:class:`grounder.args.SceneArgs`; seeds
    ``seed .. seed + episodes - 1``), the VLA (:class:`grounder.args.VLAArgs`, a white-box
    one: minivla, openvla, pi0) and the probes."""

    label: str = arg("position", "label to probe: position, target, colour, shape (the "
                     "target's ground truth) or action_lateral, action_gripper (the VLA's "
                     "own upcoming action under each prompt)")
    rewrite_source: str = arg("truth:colour", "where the rewritten command comes from: "
                              "truth:<dims> (truth:colour, truth:shape, ...: the target "
                              "named by those dimensions only; episodes they cannot single "
                              "it out in are dropped), oracle (colour + place), prior or "
                              "grounder")
    policy: str | None = arg(None, "command-policy VLM for prior / grounder (hub id, folder; "
                             "tiny = random-init tiny Qwen-VL; default: the policy's own)")
    adapter: str | None = arg(None, "the trained grounder's LoRA folder (--rewrite-source "
                              "grounder; default: the adapter shipped for the task's family)")
    layers: str = arg("all", "comma-separated stable layer names (projector,llm.layer.3), "
                      "llm for every LLM layer, or all")
    position: str = arg("last_prompt", "reduction probed: last_prompt, instruction, patches "
                        "(comma list) or all")
    episodes: int = arg(120, "number of episodes (seeds seed .. seed+episodes-1), before "
                        "those the rewrite source has no command for are dropped")
    frames: str = arg("0", "frame steps per episode: 0 = the first frame; 0,10,20 adds "
                      "frames along the scripted expert's trajectory")
    folds: int = arg(5, "outer cross-validation folds (by episode)")
    batch_size: int = arg(16, "rows per forward")
    random_init: bool = arg(True, "also probe the same architecture with random weights "
                            "(--no-random-init skips it)")
    controls: bool = arg(True, "the text-only, prompt-swap and shuffled-label controls "
                         "(--no-controls skips them)")
    permutations: int = arg(100, "label permutations of the shuffled-labels null (at the "
                            "best layer; 0 skips it)")
    bootstrap: int = arg(1000, "bootstrap resamples for the intervals")
    out: str = arg("outputs/probing", "output folder")

    def check(self) -> None:
        """Everything checkable before the VLA loads (raises :class:`ArgsError`)."""
        from probing.data import ProbeDataError, check_label, check_rewrite_source
        from probing.hooks import LayerError, resolve_positions

        self.check_scene_vla(("--episodes", self.episodes, 1), ("--folds", self.folds, 2),
                             ("--batch-size", self.batch_size, 1),
                             ("--bootstrap", self.bootstrap, 1),
                             ("--permutations", self.permutations, 0))
        self.frame_steps()
        try:
            check_rewrite_source(self.rewrite_source)
            kept, dropped = self.probe_specs()
            if not kept:
                raise ArgsError(f"--rewrite-source {self.rewrite_source} names the target in "
                                f"none of the {self.episodes} episodes")
            resolve_positions(self.position)
        except (ProbeDataError, LayerError) as err:
            raise ArgsError(str(err)) from None
        try:
            check_label(kept, self.label, self.folds)
        except ProbeDataError as err:
            note = (f" ({dropped} of the {self.episodes} dropped: {self.rewrite_source} "
                    "cannot single their target out)" if dropped else "")
            raise ArgsError(f"{err}{note}") from None
        if self.adapter is not None and not Path(self.adapter).is_dir():
            raise ArgsError(f"no policy adapter at {self.adapter}")
        if self.policy is not None and self.policy.startswith((".", "/", "~")) and not Path(
                self.policy).expanduser().exists():
            raise ArgsError(f"no policy model at {self.policy}")
        check_out_dir(self.out)

    def frame_steps(self) -> list[int]:
        """``--frames`` as sorted distinct steps (raises :class:`ArgsError`)."""
        return parse_frames(self.frames)

    def specs(self) -> list[Any]:
        """The requested episodes (no simulator)."""
        return [self.scene_spec(i) for i in range(self.episodes)]

    def probe_specs(self) -> tuple[list[Any], int]:
        """The probed episodes — those the rewrite source has a command for — and how many
        were dropped (:func:`probing.data.named_episodes`)."""
        from probing.data import named_episodes

        return named_episodes(self.specs(), self.rewrite_source)


Config = ProbeRunConfig


def parse_frames(text: str) -> list[int]:
    """``--frames`` (``0,10,20``) as sorted distinct steps >= 0 (raises :class:`ArgsError`)."""
    try:
        steps = sorted({int(s) for s in text.split(",") if s.strip()})
    except ValueError:
        raise ArgsError(f"--frames must be comma-separated step numbers, got {text!r}") from None
    if not steps or steps[0] < 0:
        raise ArgsError(f"--frames must be steps >= 0, got {text!r}")
    return steps


def _probes(layers_df: Any) -> Any:
    """The probe rows (no controls) of a per-layer table (older tables have no variant)."""
    if "variant" not in layers_df:
        return layers_df
    return layers_df[layers_df.variant == PROBE]


def best_layer(layers_df: Any) -> tuple[str, str]:
    """(layer, position) of the probed model's LLM layer with the best accuracy averaged
    over the prompts — one layer for both prompts, so they are compared like with like."""
    probes = _probes(layers_df)
    df = probes[(probes.model == "vla") & probes.layer.str.startswith("llm.")]
    if df.empty:
        df = probes[probes.model == "vla"]
    mean = df.groupby(["layer", "position"], sort=False).accuracy.mean()
    layer, position = mean.idxmax()
    return str(layer), str(position)


def reads(probe: Any, text: Any | None, swap_img: Any | None, swap_cmd: Any | None) -> str:
    """In words: does a probe row read the scene or the words of its prompt?

    - at chance (its interval reaches the majority class): nothing;
    - the words alone (text-only) at chance, the probe above: **the scene** — the label
      is not in the words, so the state got it from the image;
    - the prompt-swap follows the command ``MARGIN`` more often than the image: **the
      words**; the image more often: **the scene** (the words carry some as well);
    - otherwise both (or the controls did not run).
    """
    def pct(r: Any) -> str:
        return f"{100 * r.accuracy:.0f} %"

    notes = []
    if text is not None:
        notes.append(f"text-only {pct(text)}")
    if swap_img is not None and swap_cmd is not None:
        notes.append(f"swap: image {pct(swap_img)} / command {pct(swap_cmd)}")
    tail = f" ({'; '.join(notes)})" if notes else ""
    if probe.ci_low <= probe.majority:
        return "nothing above chance" + tail
    if text is None and swap_img is None:
        return "unknown: controls not run"
    text_chance = text is not None and text.ci_low <= text.majority
    if text_chance:
        return "the scene: the words alone are at chance" + tail
    if swap_img is not None and swap_cmd is not None:
        if swap_cmd.accuracy >= swap_img.accuracy + MARGIN:
            return "the words: the swap follows the command" + tail
        if swap_img.accuracy >= swap_cmd.accuracy + MARGIN:
            return "the scene, and the words carry some" + tail
    return "both the scene and the words" + tail


def summary_table(layers_df: Any, prompts: list[str],
                  nulls: dict[str, np.ndarray] | None = None) -> tuple[Any, str, str]:
    """The paper-style table at the best layer, with its baselines and controls underneath.

    ``nulls``: the shuffled-labels null accuracies per prompt (at this layer).
    """
    import pandas as pd

    layer, position = best_layer(layers_df)
    has_variant = "variant" in layers_df
    vla = layers_df[layers_df.model == "vla"]
    at = vla[(vla.layer == layer) & (vla.position == position)]
    rows = []

    def pick(df: Any, prompt: str, variant: str = PROBE) -> Any | None:
        r = df[df.prompt == prompt]
        if has_variant:
            r = r[r.variant == variant]
        return r.iloc[0] if len(r) else None

    def add(label: str, r: Any, kind: str, verdict: str = "", **extra: Any) -> None:
        rows.append({"prompt": label, "kind": kind, "layer": r.layer, "position": r.position,
                     "accuracy": r.accuracy, "ci_low": r.ci_low, "ci_high": r.ci_high,
                     "selectivity": r.get("selectivity", float("nan")),
                     "control_accuracy": r.get("control_accuracy", float("nan")),
                     "mdl_bits": r.get("mdl_bits", float("nan")),
                     "compression": r.get("compression", float("nan")),
                     "reads": verdict, **extra})

    rand = layers_df[(layers_df.model == "random-init") & (layers_df.layer == layer)
                     & (layers_df.position == position)]
    for prompt in prompts:
        r = pick(at, prompt)
        ri = pick(rand, prompt)
        verdict = reads(r, pick(at, prompt, TEXT_ONLY), pick(at, prompt, SWAP_IMAGE),
                        pick(at, prompt, SWAP_COMMAND)) if has_variant else ""
        add(prompt, r, "probe", verdict,
            vs_random_init=r.accuracy - ri.accuracy if ri is not None else float("nan"))
    first = vla.iloc[0]
    rows.append({"prompt": "majority class", "kind": "baseline", "layer": "", "position": "",
                 "accuracy": first.majority, "reads": "always the most frequent label"})
    for name in ("projector", "vision"):
        r = vla[vla.layer == name]
        if len(r):
            add(f"image features ({name})", pick(r, prompts[0]), "baseline",
                "the image without the command")
            break
    for prompt in prompts:
        r = pick(rand, prompt)
        if r is not None:
            add(f"random-init model, {prompt}", r, "baseline", "the architecture alone")
    for variant, label, meaning in (
            (TEXT_ONLY, "text-only (grey frame)", "the words alone"),
            (SWAP_IMAGE, "prompt-swap, image's label", "high if the probe reads the scene"),
            (SWAP_COMMAND, "prompt-swap, command's label",
             "high if the probe reads the words")):
        for prompt in prompts:
            r = pick(at, prompt, variant) if has_variant else None
            if r is not None:
                add(f"{label}, {prompt}", r, "control", meaning)
    for prompt, null in (nulls or {}).items():
        if len(null):
            lo, hi = np.quantile(null, [0.025, 0.975])
            r = pick(at, prompt)
            p = (1 + int((null >= r.accuracy).sum())) / (1 + len(null))
            rows.append({"prompt": f"shuffled labels, {prompt}", "kind": "control",
                         "layer": layer, "position": position, "accuracy": float(null.mean()),
                         "ci_low": float(lo), "ci_high": float(hi),
                         "reads": f"permutation null (mean, 95 % band; {len(null)} "
                                  f"permutations); the probe's p = {p:.3f}"})
    return pd.DataFrame(rows), layer, position


def format_summary(summary: Any, title: str) -> str:
    """The table as printed: prompt | accuracy [CI] | selectivity | vs random-init | reads."""
    def num(r: Any, name: str) -> float:
        v = getattr(r, name, float("nan"))
        return float("nan") if v is None or v == "" else float(v)

    lines = [title, f"{'row':<56} {'accuracy [95% CI]':<20} {'select.':>7} {'-random':>7}  "
                    "reads"]
    for r in summary.itertuples():
        if r.prompt == "majority class":
            lines.append("-" * 110)
        acc = f"{100 * r.accuracy:5.1f}"
        if not math.isnan(num(r, "ci_low")):
            acc += f" [{100 * r.ci_low:.1f}, {100 * r.ci_high:.1f}]"
        sel, vsr = num(r, "selectivity"), num(r, "vs_random_init")
        sel_s = "" if math.isnan(sel) else f"{100 * sel:+.1f}"
        vsr_s = "" if math.isnan(vsr) else f"{100 * vsr:+.1f}"
        verdict = getattr(r, "reads", "") or ""
        lines.append(f"{r.prompt:<56} {acc:<20} {sel_s:>7} {vsr_s:>7}  "
                     f"{verdict if isinstance(verdict, str) else ''}")
    return "\n".join(lines)


def plot_layers(layers_df: Any, path: Path, title: str) -> None:
    """Per-layer curves: the probes (with 95 % CIs) and the random-init model; the controls
    (text-only, prompt-swap image / command label) against the probe; selectivity."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    df = layers_df.copy()
    if "variant" not in df:
        df["variant"] = PROBE
    order = list(dict.fromkeys(df.layer))
    df["x"] = df.layer.map({n: i for i, n in enumerate(order)})
    df["position_tag"] = (" @ " + df.position) if df.position.nunique() > 1 else ""
    prompts = list(dict.fromkeys(df.prompt))
    colours = dict(zip(prompts, sns.color_palette("tab10", len(prompts))))
    styles = {PROBE: "-", TEXT_ONLY: ":", SWAP_IMAGE: "--", SWAP_COMMAND: "-."}
    markers = {PROBE: "o", TEXT_ONLY: "s", SWAP_IMAGE: "^", SWAP_COMMAND: "v"}
    has_controls = (df.variant != PROBE).any()
    n = 3 if has_controls else 2
    fig, axes = plt.subplots(1, n, figsize=(6.4 * n, 6.0))
    ax_acc, ax_sel = axes[0], axes[-1]
    majority = df.majority.dropna().iloc[0] if df.majority.notna().any() else None
    for (prompt, model, pos), g in df[df.variant == PROBE].groupby(
            ["prompt", "model", "position_tag"], sort=False):
        g = g.sort_values("x")
        ls = "-" if model == "vla" else (0, (3, 2))
        label = f"{prompt}{'' if model == 'vla' else ' · random-init'}{pos}"
        ax_acc.plot(g.x, g.accuracy, ls=ls, marker="o", color=colours[prompt], label=label)
        ax_acc.fill_between(g.x, g.ci_low, g.ci_high, alpha=0.12, color=colours[prompt])
        ax_sel.plot(g.x, g.selectivity, ls=ls, marker="o", color=colours[prompt], label=label)
    if has_controls:
        ax_ctl = axes[1]
        for (prompt, variant, pos), g in df[df.model == "vla"].groupby(
                ["prompt", "variant", "position_tag"], sort=False):
            g = g.sort_values("x")
            ax_ctl.plot(g.x, g.accuracy, ls=styles[variant], marker=markers[variant],
                        color=colours[prompt], label=f"{prompt} · {variant}{pos}")
        ax_ctl.set(ylabel="accuracy", ylim=(0, 1.02),
                   title="controls: scene (swap follows image, text-only at chance)\n"
                         "or words (swap follows command, text-only high)")
        if majority is not None:
            ax_ctl.axhline(majority, color="grey", ls=":")
        ax_ctl.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.42), ncol=2)
    if majority is not None:
        ax_acc.axhline(majority, color="grey", ls=":", label="majority class")
    ax_acc.set(ylabel="probe accuracy (95% CI)", ylim=(0, 1.02), title=title)
    ax_acc.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.42), ncol=2)
    ax_sel.axhline(0, color="grey", lw=0.8)
    ax_sel.set(ylabel="selectivity (accuracy - control task)",
               title="selectivity vs control task (concept x position)")
    for ax in axes:
        ax.set_xticks(range(len(order)), order, rotation=30, ha="right")
        ax.set_xlabel("layer")
    fig.tight_layout()
    # the legends sit under the axes, outside them: keep them in the saved figure
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


class ProbeRunError(ValueError):
    """What only shows once the models load (a layer the VLA lacks, a backend without
    hookable layers, a policy that does not load, no renderer): one line, exit 2."""


def _bar(total: int, desc: str, unit: str) -> Any:
    """A progress bar that a log file gets too (:func:`grounder.progress.progress_bar`)."""
    from grounder.progress import progress_bar

    return progress_bar(total=total, desc=desc, unit=unit)


def run(cfg: ProbeRunConfig) -> dict[str, Any]:
    """Probe ``cfg``'s episodes and write the outputs under ``cfg.out``.

    Returns:
        the ``probe_results.json`` document (config, best layer, summary and per-layer
        rows, the printed ``table``, dropped episodes, nulls, timings, memory).

    Raises:
        ArgsError: bad config (one line), before any work.
        ProbeRunError: one line, before anything is written.
    """
    import pandas as pd

    from grounder.envs import RenderBackendError, task_info
    from grounder.policy.vlm import shown_path
    from grounder.vla.base import VLAError, WhiteBoxVLA
    from probing.data import (
        ACTION_LABELS,
        ProbeDataError,
        action_labels,
        check_classes,
        grounder_adapter,
        load_probe_data,
        make_command_source,
    )
    from probing.hooks import (
        IMAGE_ONLY_LAYERS,
        FeatureWriter,
        LayerError,
        extract_features,
        random_init_like,
        resolve_layers,
        resolve_positions,
    )
    from probing.probes import (
        majority_accuracy,
        outer_folds,
        permutation_null,
        probe_features,
        swap_partners,
        transfer_accuracy,
    )

    t_start = cfg.start_run()
    task = cfg.task_name()
    specs, dropped = cfg.probe_specs()
    # ---- everything that can fail once the models load, before anything is written ----
    try:
        # the LoRA folder the grounder source loads, resolved once and recorded
        adapter = (grounder_adapter(cfg.adapter, task_info(task).family)
                   if cfg.rewrite_source == "grounder" else cfg.adapter)
        source = make_command_source(cfg.rewrite_source, policy=cfg.policy, adapter=adapter,
                                     vla_name=cfg.vla, seed=cfg.seed)
        rewrite_adapter = shown_path(adapter) if cfg.rewrite_source == "grounder" else None
        vla = cfg.build_vla()
        if not isinstance(vla, WhiteBoxVLA):
            raise ProbeRunError(f"backend {cfg.vla!r} is not white-box (no hookable layers); "
                                "probing needs its hidden states: use minivla, openvla or pi0")
        layers = resolve_layers(vla, cfg.layers)
    except (VLAError, LayerError, ProbeDataError, TypeError) as err:
        raise ProbeRunError(str(err).splitlines()[0]) from None
    positions = resolve_positions(cfg.position)
    t_model = time.perf_counter()
    rss_model = rss_mb()

    # ---- frames and prompts ----
    try:
        with _bar(len(specs), f"render {task}", "ep") as bar:
            data = load_probe_data(task, len(specs), rewrite_source=source,
                                   frame_steps=cfg.frame_steps(), progress=bar, specs=specs)
    except (RenderBackendError, ProbeDataError) as err:
        raise ProbeRunError(str(err).splitlines()[0]) from None
    dropped += data.dropped
    t_render = time.perf_counter()
    prompts = {"default": "default instruction",
               cfg.rewrite_source: f"rewritten ({cfg.rewrite_source})"}
    commands = {"default": data.meta.instruction.tolist(),
                cfg.rewrite_source: data.meta.rewritten.tolist()}

    # ---- labels (per prompt: an action label is the VLA's own action under it) ----
    groups = data.groups
    n_episodes = len(np.unique(groups))
    if cfg.label in ACTION_LABELS:
        ys = {p: action_labels(vla, data.images, c, cfg.label, cfg.batch_size)
              for p, c in commands.items()}
        try:
            for p, y in ys.items():
                check_classes(y.tolist(), cfg.label, cfg.folds,
                              f"{len(y)} frames under the {prompts[p]}")
        except ProbeDataError as err:
            raise ProbeRunError(f"{err} (more --frames give more actions)") from None
    else:
        ys = dict.fromkeys(prompts, data.labels(cfg.label))
    types = data.meta.control_type.to_numpy(dtype=str)
    # the outer folds probe_features will draw (same function, labels, groups and seed),
    # so that each prompt-swap partner comes from its row's own held-out fold
    folds = {p: outer_folds(y, groups, cfg.folds, cfg.seed) for p, y in ys.items()}
    partners = {p: swap_partners(ys[p], groups, folds[p], cfg.seed,
                                 steps=data.meta.frame.to_numpy())
                for p in prompts} if cfg.controls else {}

    # ---- features: one forward per (frame, prompt) captures every layer ----
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    models = {"vla": vla}
    feats: dict[tuple[str, str, str], dict] = {}
    n_rows = len(data.meta)
    variants = {"matched": data.images}
    if cfg.controls:
        variants["text-only"] = np.full_like(data.images, GREY)
    n_sets = len(prompts) * (len(variants) + (1 if cfg.controls else 0))
    total = n_rows * (n_sets + (len(prompts) if cfg.random_init else 0))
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
                sets = dict(variants) if model_name == "vla" else {"matched": data.images}
                if model_name == "vla" and cfg.controls:
                    part = partners[prompt]
                    frame_of = np.where(part >= 0, part, np.arange(n_rows))
                    sets["prompt-swap"] = data.images[frame_of]
                for variant, images in sets.items():
                    frame_seed = (data.meta.seed.to_numpy()[frame_of]
                                  if variant == "prompt-swap" else data.meta.seed.to_numpy())
                    meta = [{"model": model_name, "prompt": prompt, "variant": variant,
                             "command": c, "frame_of_seed": int(fs), **m}
                            for c, fs, m in zip(cmds, frame_seed, data.meta.to_dict("records"))]
                    t0 = time.perf_counter()
                    feats[(model_name, prompt, variant)] = extract_features(
                        models[model_name], images, cmds, layers=layers, positions=positions,
                        batch_size=cfg.batch_size, writer=writer, meta=meta, progress=bar)
                    extract_s += time.perf_counter() - t0
    models.pop("random-init", None)
    t_extract = time.perf_counter()

    # ---- probes and controls ----
    rows = []
    fold_cs: dict[tuple[str, str, Any], list[float]] = {}

    def text_layers(fset: dict) -> dict:
        # image-only layers do not depend on the prompt: probed once, under the default
        return {k: v for k, v in fset.items() if k[0] not in IMAGE_ONLY_LAYERS}

    jobs = [(m, p, v) for (m, p, v) in feats if v != "prompt-swap"]
    n_probe = sum(len(feats[j]) for j in jobs)
    with _bar(n_probe, f"probe {cfg.label}", "probe") as bar:
        for model_name, prompt, variant in jobs:
            fset = feats[(model_name, prompt, variant)]
            if prompt != "default" or variant == "text-only":
                kept = text_layers(fset)
                bar.update(len(fset) - len(kept))
                fset = kept
            name = PROBE if variant == "matched" else TEXT_ONLY
            for r in probe_features(fset, ys[prompt], groups, types, n_splits=cfg.folds,
                                    seed=cfg.seed, n_boot=cfg.bootstrap, progress=bar,
                                    mdl=name == PROBE):
                layer, position = r.pop("key")
                cs = r.pop("fold_C")
                if name == PROBE:
                    fold_cs[(model_name, prompt, (layer, position))] = cs
                rows.append({"model": model_name, "prompt": prompt, "variant": name,
                             "layer": layer, "position": position, **r})
    if cfg.controls:
        majority = {p: majority_accuracy(ys[p], folds[p]) for p in prompts}
        for prompt in prompts:
            matched, swapped = feats[("vla", prompt, "matched")], feats[("vla", prompt,
                                                                         "prompt-swap")]
            for key in text_layers(matched):
                t = transfer_accuracy(matched[key], ys[prompt], groups, folds[prompt],
                                      fold_cs[("vla", prompt, key)], swapped[key],
                                      partners[prompt], n_boot=cfg.bootstrap, seed=cfg.seed)
                base = {"model": "vla", "prompt": prompt, "layer": key[0], "position": key[1],
                        "n": t["n"], "majority": majority[prompt]}
                rows.append({**base, "variant": SWAP_IMAGE, "accuracy": t["image_accuracy"],
                             "ci_low": t["image_ci"][0], "ci_high": t["image_ci"][1]})
                rows.append({**base, "variant": SWAP_COMMAND,
                             "accuracy": t["command_accuracy"],
                             "ci_low": t["command_ci"][0], "ci_high": t["command_ci"][1]})
    layers_df = pd.DataFrame(rows)
    # copy the image-only rows to every prompt so each per-layer curve is complete
    img = layers_df[layers_df.layer.isin(IMAGE_ONLY_LAYERS) & (layers_df.variant == PROBE)]
    for prompt in prompts:
        if prompt != "default":
            layers_df = pd.concat([layers_df, img.assign(prompt=prompt)], ignore_index=True)
    order = {n: i for i, n in enumerate(layers)}
    layers_df = layers_df.assign(
        _o=layers_df.layer.map(order), _v=layers_df.variant.map(VARIANTS.index)).sort_values(
        ["model", "prompt", "_v", "position", "_o"],
        ascending=[False, True, True, True, True]).drop(
        columns=["_o", "_v"]).reset_index(drop=True)
    # the shuffled-labels null at the best layer (chosen on the probes alone)
    layer, position = best_layer(layers_df)
    nulls: dict[str, np.ndarray] = {}
    if cfg.controls and cfg.permutations:
        for prompt in prompts:
            key = (layer, position)
            nulls[prompts[prompt]] = permutation_null(
                feats[("vla", prompt, "matched")][key], ys[prompt], groups, folds[prompt],
                fold_cs[("vla", prompt, key)], n_perm=cfg.permutations, seed=cfg.seed)
    layers_df["prompt"] = layers_df.prompt.map(prompts)
    summary, layer, position = summary_table(layers_df, list(prompts.values()), nulls)
    t_probe = time.perf_counter()

    # ---- outputs ----
    name = task_info(task).name
    desc = vla.describe()
    model_label = f"{cfg.vla} ({desc.get('checkpoint')})"
    kept_note = (f"{n_episodes} episodes ({dropped} of {cfg.episodes} dropped: "
                 f"{cfg.rewrite_source} cannot single the target out)" if dropped
                 else f"{n_episodes} episodes")
    title = (f"{name} · label {cfg.label} · {model_label} · best layer {layer} @ {position} "
             f"· {kept_note}, {cfg.folds}-fold by episode")
    text = format_summary(summary, title)
    summary.to_csv(out / "probe_summary.csv", index=False)
    layers_df.to_csv(out / "probe_layers.csv", index=False)
    plot_layers(layers_df, out / "probe_layers.png", f"{name}: probing '{cfg.label}'")
    wall = time.perf_counter() - t_start
    result = {
        "config": asdict(cfg), "episode_start": str(data.meta.start.iloc[0]), "vla": desc,
        "rewrite_adapter": rewrite_adapter,
        "best_layer": layer, "best_position": position,
        "labels": sorted(set(np.concatenate(list(ys.values())).tolist())),
        "n_examples": n_rows, "n_episodes": n_episodes, "dropped_episodes": dropped,
        "summary": summary.to_dict("records"), "layers": layers_df.to_dict("records"),
        "permutation_nulls": {p: v.tolist() for p, v in nulls.items()},
        "table": text,
        "timing_s": {"load_model": t_model - t_start, "render": t_render - t_model,
                     "extract": t_extract - t_render, "probe": t_probe - t_extract,
                     "total": wall},
        "extraction_examples_per_s": total / extract_s if extract_s > 0 else None,
        "peak_rss_mb": peak_rss_mb(), "rss_after_model_mb": rss_model,
    }
    (out / "probe_results.json").write_text(json.dumps(result, indent=2, default=_json))
    return result


def _report(cfg: ProbeRunConfig, result: dict[str, Any]) -> None:
    import pandas as pd

    print(result["table"])
    pd.set_option("display.width", 200)
    show = pd.DataFrame(result["layers"])[[
        "model", "prompt", "variant", "layer", "position", "accuracy", "ci_low", "ci_high",
        "control_accuracy", "selectivity", "mdl_bits", "compression"]]
    print("\nper layer:")
    print(show.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(f"\nwall {result['timing_s']['total']:.0f} s · peak RSS "
          f"{result['peak_rss_mb']:.0f} MB · extraction "
          f"{result['extraction_examples_per_s'] or 0:.0f} examples/s · outputs in {cfg.out}/")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2, nothing written)."""
    from grounder.args import cli_main

    return cli_main(ProbeRunConfig, run, argv, PROG, __doc__, (ProbeRunError,), _report)


def _json(v: Any) -> Any:
    """JSON fallback for numpy scalars and tuples."""
    if hasattr(v, "item"):
        return v.item()
    return str(v)


if __name__ == "__main__":
    sys.exit(main())
