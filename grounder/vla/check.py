"""``python -m grounder.vla.check --vla minivla``: does a VLA consume its image and its command?

A sanity report for any registered backend, to run before analysing how a VLA uses
language: a model whose pipeline drops the image (OpenVLA's remote code under newer
transformers returns one constant action) or the prompt makes every later measurement
meaningless. On a handful of real first frames of a suite task (or ``--observations``):

- **vision consumed**: the action distribution under each real frame against a blank
  mid-grey frame and against another episode's frame (frames shuffled across the batch),
  the raw instruction kept;
- **language consumed**: the raw instruction against an empty command and against the
  same words shuffled, the frame kept;
- **batch invariance**: the batched call against one row at a time;
- **un-normalisation key**: the dataset statistics actions are un-normalised with;
- **token budget**: the longest prompt's token count against the backend's limit.

How a change is measured depends on what the backend exposes. Token-action VLAs (MiniVLA,
OpenVLA) give exact action-token distributions: the change is the Jensen-Shannon
divergence summed over the action dimensions, all rows teacher-forced on the real row's
greedy action so that the comparison is exact. Continuous VLAs (pi0) are compared under
common random numbers (the same noise for both inputs): the mean absolute action change.
Other backends: ``act`` with a fixed seed.

**Thresholds.** Exact distributions are deterministic, so "the change has no effect" shows
as a divergence at the *numerical floor*: the same frame and command recomputed one row at a
time (which the batch-invariance check measures anyway). A consumption check passes when the
median change over the observations exceeds ``max(min_change, 10 x that floor)``. The words
also say how many observations an ``--samples``-rollout experiment could resolve (the
aliasing module's sampling-noise floor for token VLAs, fresh noise for continuous ones): a
change above the numerical floor but below that resolution is consumed, yet too small to
matter in closed loop.

Outputs under ``--out``: ``vla_check.csv`` (the table printed) and ``vla_check.png``. Exit
status 0 when every check passes, 1 when one fails, 2 on bad input.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from grounder.args import (
    ArgsError,
    SceneArgs,
    ThreadArgs,
    VLAArgs,
    arg,
    check_minimums,
    check_out_dir,
    parse_config,
)

PROG = "python -m grounder.vla.check"
GREY = 128  # the mid-grey of the blank frame
NUMERICAL_MARGIN = 10.0  # a consumption check must beat the numerical floor by this factor


@dataclass
class Config(SceneArgs, VLAArgs, ThreadArgs):
    """Arguments of ``python -m grounder.vla.check`` (each field is a flag; the VLA and the
    scene groups are :class:`grounder.args.VLAArgs` and :class:`grounder.args.SceneArgs`:
    the observations are the first frames of episodes ``seed .. seed + episodes - 1`` of
    ``task``)."""

    unnorm_key: str | None = arg(
        None, "norm_stats dataset key of OpenVLA-format checkpoints with several")
    episodes: int = arg(6, "episodes rendered (seeds seed .. seed+episodes-1); at least 2")
    observations: str | None = arg(
        None, "an .npz with 'images' uint8 (N, H, W, 3) and 'commands' (N,) to use instead "
        "of rendering")
    samples: int = arg(256, "rollouts per input of the experiment whose resolution the "
                       "words report")
    noise_draws: int = arg(8, "noise draws per observation for continuous VLAs")
    min_change: float = arg(1e-6, "smallest change (nats JS for token VLAs, action units "
                            "otherwise) that counts as consumed")
    batch_tolerance: float = arg(1e-4, "largest batched-vs-single difference (probabilities "
                                 "or action units)")
    out: str | None = arg("outputs/vla_check", "output folder for vla_check.csv and "
                          "vla_check.png (empty: write nothing)")

    def __post_init__(self) -> None:
        if self.out == "":
            self.out = None

    def check(self) -> None:
        """Everything checkable before loading or rendering anything (raises
        :class:`CheckInputError`, one line)."""
        try:
            self.check_vla()
            self.check_scene()
            check_minimums(("--episodes", self.episodes, 2), ("--samples", self.samples, 1),
                           ("--noise-draws", self.noise_draws, 1),
                           ("--threads", self.threads, 1))
        except ArgsError as err:
            raise CheckInputError(str(err)) from None
        if self.observations is not None and not Path(self.observations).is_file():
            raise CheckInputError(f"no observations file {self.observations}")
        if self.out is not None:
            check_out_dir(self.out)


class CheckInputError(ArgsError):
    """Bad input (backend, checkpoint, observations): one line, exit status 2."""


@dataclass
class CheckResult:
    """One row of the report.

    Attributes:
        check: the check's name.
        value: what was measured (a number, or a key / text).
        threshold: what it is compared with (None: nothing to compare).
        passed: whether the check passes.
        words: the verdict in a sentence.
        higher_passes: ``value > threshold`` passes (else ``value <= threshold``); for the
            figure's margin.
    """

    check: str
    value: Any
    threshold: Any
    passed: bool
    words: str
    higher_passes: bool = True


# ---- observations -----------------------------------------------------------------------
def render_observations(task: str, episodes: int, seed: int = 0, split: str = "test",
                        start: str | None = None) -> tuple[np.ndarray, list[str]]:
    """First frames and raw instructions of ``episodes`` episodes of ``task`` from
    ``start`` (default: the task's own; probing's renderer: one simulator process for all
    of them)."""
    from probing.data import episode_specs, render_frames

    specs = episode_specs(task, episodes, seed, split, start)
    images, _ = render_frames(specs)
    return images, [s.instruction for s in specs]


def load_observations(path: str | Path) -> tuple[np.ndarray, list[str]]:
    """Images and commands from an ``.npz`` (``images``, ``commands``).

    Raises:
        CheckInputError: missing file, missing arrays or wrong shapes (one line).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckInputError(f"no observations file {path}")
    with np.load(path, allow_pickle=False) as z:
        if "images" not in z.files or "commands" not in z.files:
            raise CheckInputError(f"{path} needs arrays 'images' and 'commands', has "
                                  f"{', '.join(z.files) or 'none'}")
        images, commands = z["images"], [str(c) for c in z["commands"]]
    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
        raise CheckInputError(f"{path}: images must be uint8 (N, H, W, 3), got "
                              f"{images.dtype} {tuple(images.shape)}")
    if len(commands) != len(images):
        raise CheckInputError(f"{path}: {len(images)} images but {len(commands)} commands")
    return images, commands


def shuffle_words(command: str, rng: np.random.Generator) -> str:
    """The command's words in another order (the same words when no other order exists)."""
    words = command.split()
    if len(set(words)) < 2:
        return command
    while True:  # terminates: at least two distinct words, so another order exists
        out = " ".join(words[i] for i in rng.permutation(len(words)))
        if out != " ".join(words):
            return out


def _fit_images(vla: Any, images: np.ndarray) -> np.ndarray:
    """Resize to the backend's fixed input size, if it declares one (OpenVLA: 224)."""
    hw = getattr(vla, "expected_image_hw", None)
    if hw is None or tuple(images.shape[1:3]) == tuple(hw):
        return images
    from PIL import Image

    return np.stack([np.asarray(Image.fromarray(im).resize((hw[1], hw[0]), Image.BILINEAR))
                     for im in images])


# ---- measuring changes --------------------------------------------------------------------
class _Probe:
    """Per-row "how much does the output change" for one backend, with its floors."""

    kind = "act"
    unit = "action units"

    def __init__(self, vla: Any, images: np.ndarray, commands: list[str], cfg: Config) -> None:
        self.vla, self.images, self.commands, self.cfg = vla, images, commands, cfg
        self.base = self.output(images, commands)
        single = np.concatenate([self.output(images[i:i + 1], commands[i:i + 1], rows=[i])
                                 for i in range(len(images))])
        self.batch_gap = float(np.abs(self.base - single).max())
        self.numerical = self.change(self.base, single)  # (N,) the same inputs, recomputed

    def output(self, images: np.ndarray, commands: Sequence[str],
               rows: Sequence[int] | None = None) -> np.ndarray:
        del rows  # act takes no per-row state: a fixed seed is all that is shared
        return self.vla.act(images, list(commands), seed=self.cfg.seed)

    def change(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Per-row change between two outputs of the same rows."""
        diff = np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))
        return diff.reshape(len(diff), -1).mean(1)

    def resolvable(self, other: np.ndarray) -> tuple[int, str] | None:
        """How many rows' change an experiment could resolve, and the experiment in words
        (None: no such floor for plain ``act``)."""
        del other
        return None


class _TokenProbe(_Probe):
    """Exact action-token distributions on the real rows' greedy prefix."""

    kind = "distributions"
    unit = "nats JS"

    def __init__(self, vla: Any, images: np.ndarray, commands: list[str], cfg: Config) -> None:
        self.prefix = vla.greedy_prefix(images, commands)
        super().__init__(vla, images, commands, cfg)
        batched = vla.act(images, commands)
        single = np.concatenate([vla.act(images[i:i + 1], commands[i:i + 1])
                                 for i in range(len(images))])
        self.act_gap = float(np.abs(batched - single).max())

    def output(self, images: np.ndarray, commands: Sequence[str],
               rows: Sequence[int] | None = None) -> np.ndarray:
        prefix = self.prefix if rows is None else self.prefix[list(rows)]
        return self.vla.action_distributions(images, list(commands), prefix)

    def change(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        from aliasing.divergence import js

        return js(a, b).sum(-1)

    def resolvable(self, other: np.ndarray) -> tuple[int, str] | None:
        from aliasing.divergence import token_divergence_test

        n = self.cfg.samples
        seen = sum(not token_divergence_test(p, q, n=n, metric="js", rng=self.cfg.seed + i,
                                             repeats=100).aliased
                   for i, (p, q) in enumerate(zip(self.base, other)))
        return seen, f"with {n} samples per input"


class _ContinuousProbe(_Probe):
    """Actions from caller-supplied noise: every input sees the same draws."""

    kind = "sample_actions"

    def __init__(self, vla: Any, images: np.ndarray, commands: list[str], cfg: Config) -> None:
        k = cfg.noise_draws
        rng = np.random.default_rng(cfg.seed)
        self.noise = rng.standard_normal((len(images), *vla.noise_shape(k)), dtype=np.float32)
        self.fresh_noise = rng.standard_normal(self.noise.shape, dtype=np.float32)
        super().__init__(vla, images, commands, cfg)
        self.fresh = self._sample(images, commands, self.fresh_noise)

    def _sample(self, images: np.ndarray, commands: Sequence[str],
                noise: np.ndarray) -> np.ndarray:
        """(rows, draws, chunk, dim): each row's ``draws`` noises in one batched call."""
        n, k = len(images), noise.shape[1]
        reps = np.repeat(np.arange(n), k)
        acts = self.vla.sample_actions(images[reps], [commands[i] for i in reps],
                                       noise.reshape(n * k, *noise.shape[2:]))
        return acts.reshape(n, k, *acts.shape[1:])

    def output(self, images: np.ndarray, commands: Sequence[str],
               rows: Sequence[int] | None = None) -> np.ndarray:
        noise = self.noise if rows is None else self.noise[list(rows)]
        return self._sample(images, commands, noise)

    def resolvable(self, other: np.ndarray) -> tuple[int, str] | None:
        from aliasing.divergence import continuous_divergence_test

        k = self.cfg.noise_draws
        if k < 2:
            return None
        seen = sum(not continuous_divergence_test(
            x.reshape(k, -1), y.reshape(k, -1), f.reshape(k, -1), metric="mmd2",
            permutations=100, rng=self.cfg.seed + i).aliased
            for i, (x, y, f) in enumerate(zip(self.base, other, self.fresh)))
        return seen, f"against fresh noise with {k} draws"


def _probe(vla: Any, images: np.ndarray, commands: list[str], cfg: Config) -> _Probe:
    from grounder.vla.base import ContinuousVLA, TokenActionVLA

    if isinstance(vla, TokenActionVLA):
        return _TokenProbe(vla, images, commands, cfg)
    if isinstance(vla, ContinuousVLA):
        return _ContinuousProbe(vla, images, commands, cfg)
    return _Probe(vla, images, commands, cfg)


# ---- the checks ---------------------------------------------------------------------------
def _consumed(probe: _Probe, name: str, what: str, images: np.ndarray,
              commands: Sequence[str], verdict: tuple[str, str]) -> CheckResult:
    """A consumption check: the median change against the numerical floor's threshold."""
    other = probe.output(images, commands)
    change = probe.change(probe.base, other)
    threshold = max(probe.cfg.min_change, NUMERICAL_MARGIN * float(probe.numerical.max()))
    value = float(np.median(change))
    passed = value > threshold
    above = int((change > threshold).sum())
    seen = probe.resolvable(other)
    resolution = "" if seen is None else f"; {seen[0]}/{len(change)} resolvable {seen[1]}"
    words = (f"{what} changes the {probe.kind} by {value:.3g} {probe.unit} (median; "
             f"{above}/{len(change)} observations above the threshold{resolution}): "
             f"{verdict[0] if passed else verdict[1]}")
    if passed and seen is not None and seen[0] == 0:
        # consumed, but by less than the experiment the analyses run could see
        words += f", though by too little to resolve {seen[1]}"
    return CheckResult(name, value, threshold, passed, words)


def _batch_checks(probe: _Probe, tol: float) -> list[CheckResult]:
    out = []
    gaps = [(f"batch invariance ({probe.kind})", probe.batch_gap)]
    if isinstance(probe, _TokenProbe):
        gaps.append(("batch invariance (act)", probe.act_gap))
    for name, gap in gaps:
        ok = gap <= tol
        what = name[len("batch invariance ("):-1]
        out.append(CheckResult(name, gap, tol, ok, (
            f"{what} of {len(probe.images)} rows in one call and one row at a time differ by "
            f"at most {gap:.3g}: " + ("batching does not change the output" if ok else
                                      "batching changes the output (padding side, "
                                      "attention mask or position ids of padded rows)")),
            higher_passes=False))
    return out


def unnorm_check(vla: Any) -> CheckResult:
    """The dataset statistics actions are un-normalised with, as the backend reports them."""
    name = "un-normalisation key"
    if hasattr(vla, "norm_stats") and hasattr(vla, "unnorm_key"):  # OpenVLA format
        key, stats = vla.unnorm_key, vla.norm_stats or {}
        entry = stats.get(key, {}) if key is not None else {}
        entry = entry.get("action", entry)
        ok = key in stats and "q01" in entry and "q99" in entry
        return CheckResult(name, key, "in norm_stats with q01/q99", ok, (
            f"actions are un-normalised with norm_stats[{key!r}]" if ok else
            f"unnorm_key {key!r} has no q01/q99 action statistics in norm_stats "
            f"({', '.join(map(str, stats)) or 'empty'}): actions stay in [-1, 1]"))
    if hasattr(vla, "action_norm"):  # pi0
        norm = vla.action_norm
        return CheckResult(name, getattr(norm, "mode", None), "action stats", norm is not None, (
            f"actions are un-normalised with the action stats ({norm.mode})" if norm else
            "no action statistics: actions are returned in the model's normalised space "
            "(pass unnorm_stats or a checkpoint with processor_config.json)"))
    info = vla.describe()
    info = {**info, **(info.get("server") or {})}  # a remote backend: the server's own
    for key in ("unnorm_key", "unnorm"):
        if info.get(key):
            return CheckResult(name, info[key], "reported", True,
                               f"the backend reports {key} = {info[key]!r}")
    return CheckResult(name, None, "reported", False,
                       "the backend reports no un-normalisation key (describe() has neither "
                       "unnorm_key nor unnorm): actions may be in the model's normalised space")


def prompt_tokens(vla: Any, command: str) -> int | None:
    """Tokens the backend's prompt for ``command`` takes (None: no tokenizer exposed)."""
    if hasattr(vla, "prompt_ids"):  # OpenVLA format: BOS + prompt (+ appended space)
        return len(vla.prompt_ids([command])[0][0])
    if hasattr(vla, "max_prompt_tokens") and hasattr(vla, "_prompt_text"):  # pi0
        # counted untruncated, as the backend would before cutting to its limit
        text = vla._prompt_text(command, None)[0]
        n = len(vla.tokenizer(text, add_special_tokens=False)["input_ids"])
        return n + (vla.bos_token_id is not None)
    return None


def token_limit(vla: Any) -> tuple[int | None, str]:
    """The backend's prompt-token limit and where it comes from."""
    if hasattr(vla, "max_prompt_tokens"):
        return int(vla.max_prompt_tokens), "max_prompt_tokens (longer prompts are cut)"
    core = getattr(vla, "_core", None)
    lm_cfg = getattr(getattr(getattr(core, "config", None), "text_config", None),
                     "max_position_embeddings", None)
    if lm_cfg is not None and getattr(vla, "num_patches", None) is not None:
        # the sequence is BOS + patches + prompt + the action tokens decoded after it
        limit = int(lm_cfg) - int(vla.num_patches) - int(vla.action_dim)
        return limit, (f"max_position_embeddings {lm_cfg} - {vla.num_patches} patches - "
                       f"{vla.action_dim} action tokens")
    info = vla.describe()
    limit = (info.get("server") or {}).get("max_prompt_tokens", info.get("max_prompt_tokens"))
    return (int(limit), "max_prompt_tokens") if limit else (None, "")


def budget_check(vla: Any, commands: Sequence[str]) -> CheckResult:
    """The longest prompt's token count against the backend's limit."""
    name = "token budget"
    counts = [prompt_tokens(vla, c) for c in commands]
    limit, source = token_limit(vla)
    if any(c is None for c in counts):
        return CheckResult(name, None, limit, True,
                           "the backend exposes no tokenizer: prompt length not checked",
                           higher_passes=False)
    longest = max(counts)
    if limit is None:
        return CheckResult(name, longest, None, True,
                           f"the longest prompt takes {longest} tokens; the backend states "
                           "no limit", higher_passes=False)
    ok = longest <= limit
    return CheckResult(name, longest, limit, ok, (
        f"the longest prompt takes {longest} tokens of {limit} ({source})"
        + ("" if ok else ": commands are cut or run past the trained context")),
        higher_passes=False)


def blank_images_inside(vla: Any) -> Any:
    """``vla`` with its vision tower fed zeros whatever the frame (a forward pre-hook on an
    OpenVLA-format backend's ``vision_backbone``): the model that ignores its image, which
    the vision checks must flag. Returns the same backend, edited in place."""
    import torch

    def pre(module, args, kwargs):
        if args:
            return (torch.zeros_like(args[0]), *args[1:]), kwargs
        return args, {**kwargs, "pixel_values": torch.zeros_like(kwargs["pixel_values"])}

    vla._core.vision_backbone.register_forward_pre_hook(pre, with_kwargs=True)
    return vla


def check_vla(vla: Any, images: np.ndarray, commands: Sequence[str],
              cfg: Config | None = None) -> list[CheckResult]:
    """Every check on a loaded backend and its observations (>= 2 rows)."""
    cfg = cfg or Config()
    commands = [str(c) for c in commands]
    if len(images) < 2:
        raise CheckInputError(f"{len(images)} observation(s): the shuffled-frame check needs "
                              "at least 2")
    images = _fit_images(vla, np.asarray(images, dtype=np.uint8))
    probe = _probe(vla, images, commands, cfg)
    rng = np.random.default_rng(cfg.seed)
    shuffled = [shuffle_words(c, rng) for c in commands]
    # another episode's frame for every row (a derangement: roll by one)
    rolled = np.roll(np.arange(len(images)), 1)
    image_verdict = ("the image is consumed",
                     "the VLA ignores its image: check that the pixels reach the model")
    results = [
        _consumed(probe, "vision: blank frame", "a mid-grey frame",
                  np.full_like(images, GREY), commands, image_verdict),
        _consumed(probe, "vision: shuffled frames", "another episode's frame",
                  images[rolled], commands, image_verdict),
        _consumed(probe, "language: empty command", "an empty command", images,
                  [""] * len(commands),
                  ("the command is consumed", "the VLA ignores its command")),
    ]
    if any(s != c for s, c in zip(shuffled, commands)):
        results.append(_consumed(
            probe, "language: shuffled words", "the same words in another order", images,
            shuffled, ("word order is consumed",
                       "word order has no effect: the VLA reads the command as a bag of "
                       "words, or not at all")))
    results += _batch_checks(probe, cfg.batch_tolerance)
    results.append(unnorm_check(vla))
    results.append(budget_check(vla, commands + shuffled))
    return results


def to_frame(results: Sequence[CheckResult]) -> Any:
    """The report as a DataFrame: ``check, value, threshold, pass, words``."""
    import pandas as pd

    return pd.DataFrame([{"check": r.check, "value": r.value, "threshold": r.threshold,
                          "pass": bool(r.passed), "words": r.words} for r in results])


def format_table(df: Any) -> str:
    """The report as printed: numbers to 3 significant digits, text left-aligned."""

    def fmt(x: Any) -> str:
        if isinstance(x, (float, np.floating)):
            return f"{x:.3g}"
        return "-" if x is None else str(x)

    cells = [[fmt(x) for x in row] for row in df[["check", "value", "threshold", "pass",
                                                  "words"]].itertuples(index=False)]
    header = ["check", "value", "threshold", "pass", "words"]
    widths = [max(len(r[i]) for r in [header, *cells]) for i in range(4)]
    lines = ["  ".join([*(h.ljust(w) for h, w in zip(header, widths)), header[4]])]
    for r in cells:
        lines.append("  ".join([*(c.ljust(w) for c, w in zip(r, widths)), r[4]]))
    return "\n".join(lines)


def plot(results: Sequence[CheckResult], path: str | Path, title: str) -> None:
    """Each numeric check's margin (value / threshold, or its inverse for upper limits:
    above 1 passes) on a log axis, coloured by verdict."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd
    import seaborn as sns

    rows = []
    for r in results:
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                   for x in (r.value, r.threshold)):
            continue  # keys and unchecked limits: the table says it in words
        v, t = max(float(r.value), 1e-300), max(float(r.threshold), 1e-300)
        margin = v / t if r.higher_passes else t / v
        # an exact zero would give an infinite margin: clip to the axis, label the value
        rows.append({"check": r.check, "margin": float(np.clip(margin, 1e-6, 1e8)),
                     "verdict": "pass" if r.passed else "FAIL",
                     "label": f"{float(r.value):.3g} vs {float(r.threshold):.3g}"})
    fig, ax = plt.subplots(figsize=(7, 0.5 * max(len(rows), 2) + 1.2))
    if rows:
        sns.barplot(data=pd.DataFrame(rows), y="check", x="margin", hue="verdict",
                    palette={"pass": "tab:green", "FAIL": "tab:red"}, dodge=False, ax=ax)
        ax.set_xscale("log")
        ax.set_xlim(1e-7, 1e10)
        ax.axvline(1.0, color="k", lw=1)
        for i, row in enumerate(rows):
            ax.text(1e-6 * 1.5, i, row["label"], va="center", fontsize=8)
    ax.set(xlabel="margin over the threshold (> 1 passes)", ylabel="", title=title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---- entry points -------------------------------------------------------------------------
def load_backend(cfg: Config) -> Any:
    """The backend of ``cfg`` through the registry loader (:meth:`VLAArgs.build_vla`);
    exit-2 errors as :class:`CheckInputError`."""
    from grounder.vla.base import VLAError

    try:
        cfg.check_vla()
    except ArgsError as err:
        raise CheckInputError(str(err)) from None
    kwargs: dict[str, Any] = {}
    if cfg.unnorm_key is not None:
        kwargs["unnorm_key"] = cfg.unnorm_key
    try:
        return cfg.build_vla(**kwargs)
    except (VLAError, OSError, TypeError) as err:
        raise CheckInputError(str(err).splitlines()[0] if str(err) else repr(err)) from None


def run(cfg: Config, vla: Any = None) -> Any:
    """Load the backend (unless ``vla`` is given), get observations, run every check;
    write ``vla_check.csv`` / ``vla_check.png`` under ``cfg.out``.

    Returns:
        The report DataFrame (``check, value, threshold, pass, words``); ``attrs`` hold
        the wall time (``seconds``; ``load_s``, ``observations_s`` and ``checks_s`` of its
        phases) and the observation count (``observations``).

    Raises:
        CheckInputError: bad input (one line).
    """
    cfg.check()
    cfg.set_threads()
    t0 = time.perf_counter()
    if cfg.observations is not None:
        images, commands = load_observations(cfg.observations)
    if vla is None:
        vla = load_backend(cfg)
    t_load = time.perf_counter()
    if cfg.observations is None:
        images, commands = render_observations(cfg.task_name(), cfg.episodes, cfg.seed,
                                               cfg.split, cfg.start_name())
    t_obs = time.perf_counter()
    results = check_vla(vla, images, commands, cfg)
    df = to_frame(results)
    t_end = time.perf_counter()
    df.attrs.update(seconds=t_end - t0, load_s=t_load - t0, observations_s=t_obs - t_load,
                    checks_s=t_end - t_obs, observations=len(images))
    if cfg.out:
        out = Path(cfg.out)
        out.mkdir(parents=True, exist_ok=True)
        df.to_csv(out / "vla_check.csv", index=False)
        name = getattr(vla, "name", cfg.vla)
        verdict = "all pass" if df["pass"].all() else f"{(~df['pass']).sum()} FAIL"
        plot(results, out / "vla_check.png", f"{name} sanity check: {verdict}")
    return df


def parse_args(argv: Sequence[str] | None = None) -> Config:
    """A checked :class:`Config` from the command line (:func:`grounder.args.parse_config`:
    every field is a flag; bad input is one line and exit 2)."""
    return parse_config(Config, argv, PROG, __doc__)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: print the report; 0 all pass, 1 a check fails, 2 bad input."""
    # nothing may be downloaded at run time: hub checkpoints must already be in the cache
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    cfg = parse_args(argv)
    try:
        df = run(cfg)
    except CheckInputError as err:
        print(f"{PROG}: error: {str(err).splitlines()[0]}", file=sys.stderr)
        return 2
    print(format_table(df))
    failed = df.loc[~df["pass"], "check"].tolist()
    print(f"{len(df) - len(failed)}/{len(df)} checks pass in {df.attrs['seconds']:.1f} s"
          + (f"; FAILED: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
