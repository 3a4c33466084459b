"""Concept erasure: remove a label (the target's position) from one layer of the frozen VLA
and measure what it does, ``python -m probing.erase --task public_info``.

An eraser is an affine map ``x -> x - ((x - bias) @ right.T) @ left.T`` of the layer's
hidden states fitted so that no linear classifier recovers the label from them:

- ``leace``: LEACE (Belrose et al. 2023, the ``concept-erasure`` package): the least-squares
  closest such map, a rank ``k - 1`` change of the identity for ``k`` classes;
- ``mean``: mean-projection, written here: project out the span of the class-mean
  differences (orthogonal, not whitened); erases every class-mean difference, weaker
  against a probe than LEACE when the classes' covariances differ.

A :class:`PositionalEraser` holds one eraser per position **offset** from the last prompt
position (0; -k: k tokens before it, back to the command's first token; +d: the d-th
action token), each fitted on the states at that offset. Why not one eraser for all
positions: fitted on the pooled tokens it equalises the pooled class means only, and the
label stays readable at the last prompt position (measured on MiniVLA: 97 % -> 88 %). It
acts through a removable edit hook (:func:`erased_vla`, on
:func:`probing.hooks.edit_outputs`): inside a call the layer's output is erased at

- ``text`` (default): every position from the command's first token on — the command, the
  prompt's tail and every action token decoded after it (fitted on a teacher-forced
  forward at the greedy action). The image patches are left alone: in a causal model they
  precede the command and do not know which board it names;
- ``last_prompt``: the last prompt position only (what ``probing.run`` probes).

Outside a call the model is untouched, bit for bit.

Fit on enough states: an eraser fitted on a few states (a covariance far from full rank)
removes more than the label. Measured on the shipped MiniVLA under ``truth:place``
commands (LEACE at ``llm.layer.0``, 12 held-out first frames): fitted on 16 first frames,
the action KL to the unerased run is 1.5 nats and 5 of 12 lateral moves flip; fitted on 48
or 72 frames (16 or 24 episodes x ``--frames 0,10,20``), 0.13-0.15 nats and 0-1 flips,
with the held-out probe at the majority class either way. Hence the default frames.

The CLI captures layer outputs under ``--source``'s command (``oracle`` by default: a
command the shipped MiniVLA follows, so a change of success is measurable; ``default`` is
the raw instruction, ``truth:<dims>`` as in ``probing.run``) on ``--frames`` of
``--episodes`` episodes, picks the LLM layer whose cross-validated probe reads the label
best (``--layer best``) and reports

1. **probe accuracy after erasure on held-out features**: per outer fold (by episode) the
   eraser is fitted on the training folds only, the probe retrained on erased training
   features and scored on erased held-out ones, beside the same probe before erasure and
   the majority class (bootstrap 95 % intervals over episodes);
2. **action KL to the unerased run** on the first frames of held-out episodes: the exact
   joint KL of the 7 action-token distributions at the unerased greedy prefix, and how
   often the greedy action changes;
3. **closed-loop success** of ``--rollouts`` held-out episodes unerased vs erased (one
   simulator, :func:`grounder.rollout.run_episode`), with the paired difference and its
   bootstrap interval.

Outputs in ``--out``: ``erase_probe.csv`` (per layer and position, before / after),
``erase_kl.csv``, ``erase_closed_loop.csv``, ``erase_success.csv``, ``erase_effect.png``
and ``erase_results.json``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from grounder.args import ArgsError, SceneVLAArgs, arg, check_out_dir
from grounder.envs import RenderBackendError
from grounder.memory import peak_rss_mb
from grounder.vla.base import ACTION_DIM, VLAError
from probing.hooks import (
    EditedVLA,
    LayerError,
    default_layers,
    is_decode_step,
    is_image_only,
    resolve_layers,
)
from probing.patch import (
    ClosedLoopArgs,
    PatchError,
    _check_backend,
    capture_states,
    closed_loop,
    joint_kl,
    success_table,
)
from probing.run import _bar, parse_frames

PROG = "python -m probing.erase"
METHODS: tuple[str, ...] = ("leace", "mean")
ERASE_AT: tuple[str, ...] = ("text", "last_prompt")


class EraseError(ValueError):
    """Bad erasure input (method, positions, too few classes): one line."""


@dataclass(frozen=True)
class Eraser:
    """``x -> x - ((x - bias) @ right.T) @ left.T`` (float32 tensors: ``bias`` (d,),
    ``left`` (d, r), ``right`` (r, d)); a no-op on the states the fit saw as one class."""

    bias: torch.Tensor
    left: torch.Tensor
    right: torch.Tensor
    method: str

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Erase ``x`` (..., d); the result has ``x``'s dtype (a new tensor)."""
        x32 = x.float()
        delta = x32 - self.bias.to(x.device)
        out = x32 - (delta @ self.right.to(x.device).T) @ self.left.to(x.device).T
        return out.to(x.dtype)

    def numpy(self, x: np.ndarray) -> np.ndarray:
        """:meth:`__call__` on a numpy array (float32 result)."""
        return self(torch.from_numpy(np.asarray(x, dtype=np.float32))).numpy()


def fit_eraser(X: np.ndarray, y: Sequence[Any], method: str = "leace") -> Eraser:
    """Fit an eraser of label ``y`` on states ``X`` (n, d).

    Raises:
        EraseError: unknown method, fewer than two classes, or ``leace`` without the
            ``concept-erasure`` package.
    """
    if method not in METHODS:
        raise EraseError(f"unknown erasure method {method!r}; choose one of "
                         f"{', '.join(METHODS)}")
    y = np.asarray(y)
    classes = np.unique(y)
    if len(classes) < 2:
        raise EraseError("erasure needs at least two classes of the label")
    X64 = torch.from_numpy(np.asarray(X, dtype=np.float64))
    if method == "leace":
        try:
            with warnings.catch_warnings():  # its torch.jit.script use warns on torch 2.13
                warnings.simplefilter("ignore", DeprecationWarning)
                from concept_erasure import LeaceEraser
        except ImportError:
            raise EraseError("--method leace needs the concept-erasure package (pip install "
                             "concept-erasure), or use --method mean") from None
        onehot = torch.from_numpy((y[:, None] == classes[None]).astype(np.float64))
        e = LeaceEraser.fit(X64, onehot)
        bias = e.bias if e.bias is not None else torch.zeros(X64.shape[1], dtype=X64.dtype)
        return Eraser(bias.float(), e.proj_left.float(), e.proj_right.float(), method)
    mu = X64.mean(0)
    diffs = torch.stack([X64[torch.from_numpy(y == c)].mean(0) - mu for c in classes])
    # an orthonormal basis of the class-mean differences (rank <= k - 1)
    u, s, _ = torch.linalg.svd(diffs.T, full_matrices=False)
    basis = u[:, s > s.max() * 1e-6]
    return Eraser(mu.float(), basis.float(), basis.T.float(), method)


EraseRows = Callable[[np.ndarray], np.ndarray]
"""``erase(rows) -> erased features of those rows``."""


def erased_probe_accuracy(X: np.ndarray, y: np.ndarray, groups: np.ndarray,
                          folds: list[tuple[np.ndarray, np.ndarray]], *,
                          method: str = "leace",
                          fit: Callable[[np.ndarray], EraseRows] | None = None,
                          n_boot: int = 1000, seed: int = 0) -> dict[str, Any]:
    """Held-out probe accuracy before and after erasure, on the same outer folds.

    Per fold the eraser is fitted on the training folds only — on ``X[train]`` itself, or
    by ``fit(train) -> erase`` (e.g. per-offset erasers of whole layer outputs, whose
    ``erase(rows)`` gives those rows' erased features) — then a probe is trained on erased
    training features and scored on erased held-out ones.

    Returns:
        ``{"before", "before_ci", "after", "after_ci", "majority", "n"}``.
    """
    from probing.probes import LinearProbe, bootstrap_ci, majority_accuracy

    y, groups = np.asarray(y), np.asarray(groups)
    if fit is None:
        def fit(train: np.ndarray) -> EraseRows:
            eraser = fit_eraser(X[train], y[train], method)
            return lambda rows: eraser.numpy(X[rows])

    before = np.empty(len(y), dtype=y.dtype)
    after = np.empty(len(y), dtype=y.dtype)
    for train, test in folds:
        erase = fit(train)
        probe = LinearProbe().fit(X[train], y[train], groups[train])
        before[test] = probe.predict(X[test])
        erased = LinearProbe().fit(erase(train), y[train], groups[train])
        after[test] = erased.predict(erase(test))
    ok_b, ok_a = before == y, after == y
    return {"before": float(ok_b.mean()),
            "before_ci": bootstrap_ci(ok_b, groups, n_boot=n_boot, seed=seed),
            "after": float(ok_a.mean()),
            "after_ci": bootstrap_ci(ok_a, groups, n_boot=n_boot, seed=seed),
            "majority": majority_accuracy(y, folds), "n": len(y)}


@dataclass(frozen=True)
class PositionalEraser:
    """One :class:`Eraser` per position offset from each row's last prompt position.

    ``erasers[0]`` acts at the last prompt position, ``erasers[-k]`` k tokens before it,
    ``erasers[d]`` (d >= 1) at the d-th action token; offsets without an eraser (too few
    states or one class there) are left as they are.
    """

    erasers: dict[int, Eraser]
    method: str

    @classmethod
    def fit(cls, states: Sequence[torch.Tensor], y: np.ndarray, start: np.ndarray,
            last: np.ndarray, offsets: Sequence[int], method: str = "leace",
            rows: np.ndarray | None = None, min_states: int = 4) -> PositionalEraser:
        """Fit on ``rows`` (default: all) of per-row layer outputs ``states[i]`` (T_i, d):
        at offset ``o`` the states ``states[i][last[i] + o]`` of the rows where that
        position exists and is not before the command (``>= start[i]``)."""
        rows = np.arange(len(states)) if rows is None else np.asarray(rows)
        erasers = {}
        for o in offsets:
            ok = [i for i in rows if start[i] <= last[i] + o < states[i].shape[0]]
            if len(ok) < min_states or len(np.unique(y[ok])) < 2:
                continue
            X = np.stack([states[i][last[i] + o].float().numpy() for i in ok])
            erasers[int(o)] = fit_eraser(X, y[ok], method)
        if not erasers:
            raise EraseError("no position had states of two classes to fit an eraser on")
        return cls(erasers, method)

    def erase_row(self, state: torch.Tensor, last: int, positions: Sequence[int]
                  ) -> np.ndarray:
        """Row states at ``positions`` (of one row's output (T, d)), erased by offset."""
        out = []
        for p in positions:
            e = self.erasers.get(int(p) - int(last))
            out.append(e(state[p]).float().numpy() if e is not None
                       else state[p].float().numpy())
        return np.stack(out)

    def edit(self, h: torch.Tensor, start: torch.Tensor, last: torch.Tensor) -> torch.Tensor:
        """A layer output (B, T, d) of a forward over whole sequences, erased at every
        offset with an eraser (from each row's ``start`` on)."""
        out = h.clone()
        rows = torch.arange(h.shape[0])
        for o, e in self.erasers.items():
            pos = last + o
            ok = (pos >= start) & (pos < h.shape[1]) & (pos >= 0)
            if ok.any():
                r, p = rows[ok], pos[ok]
                out[r, p] = e(h[r, p])
        return out


def positions_of(vla: Any, images: np.ndarray, commands: Sequence[str]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row: the command's first token, one past its last, and the last prompt position
    (sequence indices)."""
    pos = vla.prepare_inputs(images, list(commands))["positions"]
    start, end, last = [], [], []
    for ins, lp in zip(pos["instruction"].numpy(), pos["last_prompt"].numpy()):
        tok = np.flatnonzero(ins)
        start.append(int(tok[0]) if len(tok) else int(lp))
        end.append(int(tok[-1]) + 1 if len(tok) else int(lp))
        last.append(int(lp))
    return np.array(start), np.array(end), np.array(last)


def erase_offsets(at: str, start: np.ndarray, last: np.ndarray) -> list[int]:
    """The offsets erased at ``at``: ``last_prompt`` -> [0]; ``text`` -> from the longest
    command's first token to the last action token."""
    if at not in ERASE_AT:
        raise EraseError(f"unknown erasure positions {at!r}; choose one of "
                         f"{', '.join(ERASE_AT)}")
    if at == "last_prompt":
        return [0]
    return list(range(-int((last - start).max()), ACTION_DIM))


def erased_vla(vla: Any, layer: str, eraser: PositionalEraser) -> EditedVLA:
    """``vla`` with ``layer``'s output erased by ``eraser`` in every call (the prompt's
    forward by offset; each KV-cached decode step by its action-token offset); the model
    itself is untouched between calls."""

    def edits_for(images: np.ndarray, commands: list[str]) -> dict[str, Any]:
        start, _, last = (torch.as_tensor(a) for a in positions_of(vla, images, commands))
        step = [0]  # decode steps seen in this call: step d feeds the d-th action token

        def fn(h: torch.Tensor) -> torch.Tensor:
            if is_decode_step(h):
                step[0] += 1
                e = eraser.erasers.get(step[0])
                return e(h) if e is not None else h
            return eraser.edit(h, start, last)

        return {layer: fn}

    return EditedVLA(vla, edits_for, f"erase ({eraser.method}) {layer} at offsets "
                                     f"{min(eraser.erasers)}..{max(eraser.erasers)}")


def plot_effect(probe: Any, success: Any, kl: Any, path: Path, title: str) -> None:
    """Probe accuracy before / after erasure (with the majority class), the action KL to
    the unerased run, closed-loop success unerased / erased (95 % intervals)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = 3 if len(success) else 2
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n, 4))
    ax = axes[0]
    x = np.arange(len(probe))
    for k, (col, lo, hi, lab) in enumerate((("before", "before_low", "before_high",
                                              "before erasure"),
                                             ("after", "after_low", "after_high",
                                              "after erasure"))):
        v = probe[col].to_numpy()
        err = np.vstack([v - probe[lo].to_numpy(), probe[hi].to_numpy() - v])
        ax.bar(x + (k - 0.5) * 0.38, v, 0.38, yerr=err, capsize=3, label=lab)
    ax.plot(x, probe.majority, "k_", ms=30, label="majority class")
    ax.set_xticks(x, probe.position)
    ax.set(ylim=(0, 1.05), ylabel="held-out probe accuracy (95% CI)", title=title)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3)
    axes[1].hist(kl.kl, bins=20, color="tab:purple")
    axes[1].set(xlabel="joint KL(unerased || erased), nats", ylabel="held-out frames",
                title=f"action KL: mean {kl.kl.mean():.3f}")
    if len(success):
        s = success[~success.row.str.contains(" - ")]
        v = s.success.to_numpy()
        err = np.vstack([v - s.ci_low.to_numpy(), s.ci_high.to_numpy() - v])
        axes[2].bar(s.row, v, yerr=err, capsize=4, color=["tab:blue", "tab:red"][:len(s)])
        d = success[success.row.str.contains(" - ")].iloc[0]
        axes[2].set(ylim=(0, 1.05), ylabel="closed-loop success (95% CI)",
                    title=f"erased - unerased: {100 * d.success:+.0f} pts "
                          f"[{100 * d.ci_low:+.0f}, {100 * d.ci_high:+.0f}]")
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")  # the legend sits under the axes
    plt.close(fig)


# ---- CLI ------------------------------------------------------------------------------------
class EraseRunError(ValueError):
    """What only shows once the VLA loads: one line, exit 2."""


@dataclass
class EraseConfig(SceneVLAArgs, ClosedLoopArgs):
    """Arguments of ``probing.erase``: the episodes (:class:`grounder.args.SceneArgs`), the
    VLA (:class:`grounder.args.VLAArgs`, OpenVLA-format), the erasure and its closed loop
    (:class:`probing.patch.ClosedLoopArgs`: unerased and erased)."""

    source: str = arg("oracle", "the command the VLA runs: oracle, default (the raw "
                      "instruction) or truth:<dims> (episodes it cannot name the target in "
                      "are dropped)")
    label: str = arg("position", "ground-truth label to erase: position, target, colour or "
                     "shape")
    layer: str = arg("best", "layer to erase: best (the LLM layer whose probe reads the "
                     "label best), a short name (llm.layer.2) or a named_modules() path")
    erase_at: str = arg("text", "positions erased: text (the command and everything after "
                        "it) or last_prompt")
    method: str = arg("leace", "eraser: leace (concept-erasure package) or mean "
                      "(mean-projection)")
    episodes: int = arg(24, "episodes the eraser and the probes are fitted on")
    frames: str = arg("0,10,20", "frame steps per fitting episode along the scripted "
                      "expert's trajectory (the closed loop sees later frames too)")
    folds: int = arg(4, "outer cross-validation folds (by episode)")
    bootstrap: int = arg(1000, "bootstrap resamples for the intervals")
    out: str = arg("outputs/erasure", "output folder")

    def check(self) -> None:
        """Everything checkable before the VLA loads (raises :class:`ArgsError`)."""
        from probing.data import LABELS, ProbeDataError, check_label, check_rewrite_source

        self.check_scene_vla(("--episodes", self.episodes, 1), ("--folds", self.folds, 2),
                             ("--rollouts", self.rollouts, 0), ("--bootstrap", self.bootstrap, 1))
        if self.label not in LABELS:
            raise ArgsError(f"unknown label {self.label!r}; choose one of {', '.join(LABELS)}")
        if self.method not in METHODS:
            raise ArgsError(f"unknown erasure method {self.method!r}; choose one of "
                            f"{', '.join(METHODS)}")
        if self.erase_at not in ERASE_AT:
            raise ArgsError(f"unknown erasure positions {self.erase_at!r}; choose one of "
                            f"{', '.join(ERASE_AT)}")
        if self.source not in ("default", "oracle") and not self.source.startswith("truth:"):
            raise ArgsError(f"--source {self.source!r}: erasure runs default (the raw "
                            "instruction), oracle or truth:<dims> commands")
        try:
            if self.source != "default":
                check_rewrite_source(self.source)
            check_label(self.fit_specs(), self.label, self.folds)
        except ProbeDataError as err:
            raise ArgsError(str(err)) from None
        parse_frames(self.frames)
        check_out_dir(self.out)

    def _named(self, offsets: Sequence[int]) -> list[Any]:
        from probing.data import named_episodes

        specs = [self.scene_spec(i) for i in offsets]
        return specs if self.source == "default" else named_episodes(specs, self.source)[0]

    def fit_specs(self) -> list[Any]:
        """The fitting episodes the command source names the target in."""
        return self._named(range(self.episodes))

    def rollout_specs(self) -> list[Any]:
        """``--rollouts`` held-out episodes (seeds after the fitting ones) the source names
        the target in."""
        return self.held_out(self.episodes, lambda k: self._named([k]))

    def commands(self, specs: Sequence[Any]) -> list[str]:
        """The command of each episode under ``--source``."""
        from probing.data import make_command_source

        if self.source == "default":
            return [s.instruction for s in specs]
        return list(make_command_source(self.source)(specs, np.zeros((len(specs), 1, 1, 3),
                                                                     np.uint8)))


Config = EraseConfig


def run(cfg: EraseConfig) -> dict[str, Any]:
    """Fit, erase and measure (see the module docstring); outputs under ``cfg.out``.

    Raises:
        ArgsError: bad config (one line), before any work.
        EraseRunError: one line, before anything is written.
    """
    # pandas and the data and probe modules load here, when a run starts (the rest is
    # imported with this module)
    import pandas as pd

    from probing.data import label_of, render_frames
    from probing.probes import bootstrap_ci, outer_folds, probe_features

    t0 = cfg.start_run()
    try:
        vla = cfg.build_vla()
        _check_backend(vla)
        candidates = [n for n in default_layers(vla) if n.startswith("llm.")] \
            if cfg.layer == "best" else resolve_layers(vla, cfg.layer)
        if any(is_image_only(vla, n) for n in candidates):
            raise EraseError(f"layer {cfg.layer!r} sees only the image; erase an "
                             "llm.layer.{i} or a submodule of one")
    except (VLAError, LayerError, PatchError, EraseError) as err:
        raise EraseRunError(str(err).splitlines()[0]) from None

    # ---- states under the command ----
    specs = cfg.fit_specs()
    steps = parse_frames(cfg.frames)
    try:
        with _bar(len(specs), "render", "ep") as bar:
            images, index = render_frames(specs, steps, bar)
    except RenderBackendError as err:
        raise EraseRunError(str(err).splitlines()[0]) from None
    ep_cmds = cfg.commands(specs)
    cmds = [ep_cmds[i] for i, _ in index]
    y = np.array([label_of(specs[i], cfg.label) for i, _ in index])
    groups = np.array([specs[i].seed for i, _ in index])
    folds = outer_folds(y, groups, cfg.folds, cfg.seed)
    # every candidate layer's whole output, per row, from one teacher-forced forward at
    # the greedy action (so the action tokens' states are there to fit on too); batches pad
    # rows to their own width, so rows are kept as separate tensors
    states: dict[str, list[torch.Tensor]] = {n: [] for n in candidates}
    for i in range(0, len(cmds), 16):
        prefix = vla.greedy_prefix(images[i:i + 16], cmds[i:i + 16])
        _, batch = capture_states(vla, images[i:i + 16], cmds[i:i + 16], prefix, candidates)
        for n in candidates:
            states[n] += list(batch[n])
    start, end, last = positions_of(vla, images, cmds)
    last_feats = {n: np.stack([s[j].float().numpy() for s, j in zip(states[n], last)])
                  for n in candidates}

    # ---- the layer: where the probe reads the label best ----
    layer_rows = probe_features({(n, "last_prompt"): last_feats[n] for n in candidates}, y,
                                groups, n_splits=cfg.folds, seed=cfg.seed, mdl=False,
                                n_boot=cfg.bootstrap)
    layer = max(layer_rows, key=lambda r: r["accuracy"])["key"][0] \
        if cfg.layer == "best" else candidates[0]

    # ---- 1. held-out probe accuracy after erasure (erasers fitted on training folds) ----
    rows_states = states[layer]
    offsets = erase_offsets(cfg.erase_at, start, last)
    reductions = {"last_prompt": [[int(j)] for j in last]}
    if cfg.erase_at == "text":
        reductions["instruction"] = [list(range(a, max(b, a + 1))) for a, b in zip(start, end)]
    probe_rows = []
    for name, where in reductions.items():
        X = np.stack([rows_states[i][w].float().numpy().mean(0) for i, w in enumerate(where)])

        def fit(train: np.ndarray, where: list = where) -> EraseRows:
            pe = PositionalEraser.fit(rows_states, y, start, last, offsets, cfg.method, train)
            return lambda rows: np.stack([pe.erase_row(rows_states[i], last[i], where[i])
                                          .mean(0) for i in rows])

        r = erased_probe_accuracy(X, y, groups, folds, fit=fit, n_boot=cfg.bootstrap,
                                  seed=cfg.seed)
        probe_rows.append({"layer": layer, "position": name, "before": r["before"],
                           "before_low": r["before_ci"][0], "before_high": r["before_ci"][1],
                           "after": r["after"], "after_low": r["after_ci"][0],
                           "after_high": r["after_ci"][1], "majority": r["majority"],
                           "n": r["n"]})
    probe = pd.DataFrame(probe_rows)
    # the model's eraser: fitted on every fitting row
    eraser = PositionalEraser.fit(rows_states, y, start, last, offsets, cfg.method)
    edited = erased_vla(vla, layer, eraser)

    # ---- 2. action KL to the unerased run, on held-out first frames ----
    held = cfg.rollout_specs() if cfg.rollouts else cfg._named(
        range(cfg.episodes, cfg.episodes + 12))
    try:
        held_images, _ = render_frames(held, (0,))
    except RenderBackendError as err:
        raise EraseRunError(str(err).splitlines()[0]) from None
    held_cmds = cfg.commands(held)
    prefix = vla.greedy_prefix(held_images, held_cmds)
    p_un = vla.action_distributions(held_images, held_cmds, prefix)
    p_er = edited.action_distributions(held_images, held_cmds, prefix)
    kl_v = joint_kl(p_un, p_er)
    changed = (edited.greedy_prefix(held_images, held_cmds) != prefix).any(1)
    kl = pd.DataFrame({"seed": [s.seed for s in held], "command": held_cmds, "kl": kl_v,
                       "greedy_changed": changed})
    kl_ci = bootstrap_ci(kl_v, np.arange(len(kl_v)), n_boot=cfg.bootstrap, seed=cfg.seed)

    # ---- 3. closed loop ----
    rollouts = pd.DataFrame()
    success = pd.DataFrame()
    if cfg.rollouts:
        jobs = []
        for spec, c in zip(held, held_cmds):
            jobs += [("unerased", spec, vla, c), ("erased", spec, edited, c)]
        try:
            with _bar(len(jobs), "closed loop", "ep") as bar:
                rollouts = closed_loop(jobs, max_steps=cfg.max_steps, progress=bar)
        except RenderBackendError as err:
            raise EraseRunError(str(err).splitlines()[0]) from None
        success = success_table(rollouts, [("erased", "unerased")], n_boot=cfg.bootstrap,
                                seed=cfg.seed)
    t_end = time.perf_counter()

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    layers_df = pd.DataFrame([{"layer": r["key"][0], "accuracy": r["accuracy"],
                               "ci_low": r["ci_low"], "ci_high": r["ci_high"],
                               "majority": r["majority"]} for r in layer_rows])
    pd.concat([layers_df.assign(stage="layer choice (before erasure)", position="last_prompt"),
               probe.assign(stage="erasure at the chosen layer")]).to_csv(
        out / "erase_probe.csv", index=False)
    kl.to_csv(out / "erase_kl.csv", index=False)
    if len(rollouts):
        rollouts.to_csv(out / "erase_closed_loop.csv", index=False)
        success.to_csv(out / "erase_success.csv", index=False)
    title = f"erase '{cfg.label}' ({cfg.method}) at {layer} @ {cfg.erase_at}"
    plot_effect(probe, success, kl, out / "erase_effect.png", title)
    text = format_report(cfg, layer, layers_df, probe, kl, kl_ci, success, len(specs))
    result = {
        "config": dataclasses.asdict(cfg), "vla": vla.describe(), "layer": layer,
        "n_fit_episodes": len(specs), "n_fit_rows": len(y),
        "erased_offsets": sorted(eraser.erasers),
        "layer_choice": layers_df.to_dict("records"), "probe": probe.to_dict("records"),
        "kl_mean": float(kl_v.mean()), "kl_ci": kl_ci,
        "greedy_changed": float(changed.mean()), "success": success.to_dict("records"),
        "table": text, "timing_s": {"total": t_end - t0}, "peak_rss_mb": peak_rss_mb(),
    }
    (out / "erase_results.json").write_text(json.dumps(result, indent=2, default=str))
    return result


def format_report(cfg: EraseConfig, layer: str, layers_df: Any, probe: Any, kl: Any,
                  kl_ci: tuple[float, float], success: Any, n_episodes: int) -> str:
    """The printed report."""
    lines = [f"erase '{cfg.label}' with {cfg.method} at {layer} @ {cfg.erase_at} · command "
             f"{cfg.source} · fitted on {n_episodes} episodes x frames {cfg.frames}",
             "layer choice (cross-validated probe on last_prompt, before erasure):"]
    for r in layers_df.itertuples():
        lines.append(f"  {r.layer:<14} {100 * r.accuracy:5.1f} % "
                     f"[{100 * r.ci_low:.1f}, {100 * r.ci_high:.1f}]")
    lines.append("held-out probe accuracy (eraser fitted on the training folds only):")
    for r in probe.itertuples():
        lines.append(f"  {r.position:<12} before {100 * r.before:5.1f} % "
                     f"[{100 * r.before_low:.1f}, {100 * r.before_high:.1f}] -> after "
                     f"{100 * r.after:5.1f} % [{100 * r.after_low:.1f}, "
                     f"{100 * r.after_high:.1f}] · majority class {100 * r.majority:.1f} %")
    lines.append(f"action KL(unerased || erased) on {len(kl)} held-out first frames: mean "
                 f"{kl.kl.mean():.4f} [{kl_ci[0]:.4f}, {kl_ci[1]:.4f}] nats · greedy action "
                 f"changed on {100 * kl.greedy_changed.mean():.0f} % of them")
    if len(success):
        lines.append("closed-loop success (95 % bootstrap CI over episodes):")
        for r in success.itertuples():
            sign = "+" if " - " in r.row else ""
            lines.append(f"  {r.row:<20} {100 * r.success:{sign}6.1f} % "
                         f"[{100 * r.ci_low:.1f}, {100 * r.ci_high:.1f}]  ({r.episodes} ep)")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2, nothing written)."""
    from grounder.args import cli_main
    from probing.patch import print_report

    return cli_main(EraseConfig, run, argv, PROG, __doc__, (EraseRunError,), print_report)


if __name__ == "__main__":
    sys.exit(main())
