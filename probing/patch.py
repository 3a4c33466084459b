"""Activation patching on a token-action VLA: which layer and positions carry the command?

Run command A and command B on the same frame. At layer ``l``, replace the hidden states of
A's run at one position group with B's states there, and measure how much of the action
distribution's divergence ``KL(A || B)`` the patch recovers::

    from probing.patch import patch_sweep, recovered_table
    rows = patch_sweep(vla, images, commands_a, commands_b)     # one row per (layer, group, obs)
    recovered_table(rows)                                       # layer x group heat-map values

Everything is exact: the action-token distributions come from one teacher-forced forward
(:func:`sweep_distributions`: bit for bit
:meth:`~grounder.vla.base.TokenActionVLA.action_distributions`, with the head applied at the
action positions only), every run of an observation on the same prefix (A's greedy
action), so ``KL`` is the chain rule's joint KL at that prefix (:func:`aliasing.divergence.joint_kl`), with no sampling.
``recovered = 1 - KL(A patched || B) / KL(A || B)``: 0 when the patch changes nothing, 1
when it turns A's distribution into B's.

**Position groups** (the OpenVLA-format sequence is ``BOS, patches, prompt, action
tokens``):

- ``instruction``: the command's own tokens. Positions are aligned one to one in order, so
  A and B must tokenise to the same number of instruction tokens (commands that differ in
  words of one token each: "the red board" vs "the blue board"); otherwise the sweep
  refuses in one line, naming the observation;
- ``suffix``: the prompt template's tokens after the command (``?``, ``Out:``), through the
  last prompt position: where the command's content is gathered before the action tokens
  read it. The template is the same for every command, so these align whatever the
  command's length;
- ``last_prompt``: the last prompt position of each (the one that predicts the first action
  token), whatever the lengths;
- ``patches``: the image patches (the same positions in both runs). Patches precede the
  prompt, so in a causal model they do not see the command: B's states there equal A's
  and patching them recovers nothing; the group is the control;
- ``all``: every position of the teacher-forced sequence (A and B of equal token length);
  patching it at any layer reproduces B's distribution, the upper bound.

Cost: the sweep takes the observations in chunks of ``batch_size // groups``; per chunk,
one forward each for A and B and one batched forward per layer that covers every group
(rows = groups x observations). It keeps B's states at the patched positions only (not
whole layer outputs) and computes the logits at the 7 action positions only (not at every
position of the sequence), so its peak memory is one chunk's forward, whatever the number
of observations.

**The CLI**, ``python -m probing.patch --task public_info``: on the first frames of
``--episodes`` episodes, command B names the target board and command A a distractor board,
both the same way (``--dims``: ``oracle`` = colour + place, or ``truth:`` dimensions), so
they differ in the words naming the board and align token for token (A is the first
distractor, left to right, whose command aligns; episodes without one are dropped and
counted). It writes the layer x position-group heat-map of recovered KL
(``patch_recovered.csv``, ``patch_heatmap.png``, per observation ``patch_rows.csv``), then
runs ``--rollouts`` held-out episodes closed loop (:func:`grounder.rollout.run_episode`,
one simulator): A alone, B alone, and A with the best patch (the layer x group that
recovers most, ``all`` excluded) applied at every step (:func:`patched_vla`), success with
95 % bootstrap intervals and paired differences (``patch_closed_loop.csv``,
``patch_success.csv``; ``patch_results.json`` holds everything). Bad input (unknown layer,
module path, position group, dims; commands that do not align): one line listing the
valid ones, exit 2.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch

from grounder.args import ArgsError, SceneVLAArgs, arg, check_out_dir
from grounder.envs import RenderBackendError
from grounder.vla.base import ACTION_DIM, VLAError, check_batch, check_images
from probing.hooks import (
    EditedVLA,
    LayerError,
    _lean_forward,
    edit_outputs,
    is_decode_step,
    is_image_only,
    release_freed_memory,
    resolve_layers,
    resolve_module,
)

PROG = "python -m probing.patch"

GROUPS: tuple[str, ...] = ("instruction", "suffix", "last_prompt", "patches")
ALL_POSITIONS = "all"
Index = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]
"""``(dst_rows, dst_pos, src_rows, src_pos)``: ``h[dst_rows, dst_pos] = src[src_rows, src_pos]``."""


class PatchError(VLAError, ValueError):
    """Patching input that cannot be aligned or is not supported (one line)."""


def _check_backend(vla: Any) -> None:
    from grounder.vla.token_backend import OpenVLAFormatVLA

    if not isinstance(vla, OpenVLAFormatVLA):
        raise PatchError(f"activation patching needs an OpenVLA-format token-action VLA "
                         f"(minivla, openvla); {getattr(vla, 'name', type(vla).__name__)!r} "
                         "is not one")


def resolve_groups(groups: str | Sequence[str]) -> list[str]:
    """Position groups from a comma list; unknown ones are one line listing the valid."""
    items = [g.strip() for g in (groups.split(",") if isinstance(groups, str) else groups)]
    valid = (*GROUPS, ALL_POSITIONS)
    bad = [g for g in items if g not in valid]
    if bad or not items:
        raise PatchError(f"unknown position group {bad[0] if bad else ''!r}; choose from "
                         f"{', '.join(valid)}")
    return list(dict.fromkeys(items))


def teacher_forced_lengths(vla: Any, commands: Sequence[str], n_patches: int) -> list[int]:
    """Sequence length of each row's teacher-forced forward: BOS and prompt ids, the
    patches, and the ``ACTION_DIM - 1`` prefix tokens that follow the prompt."""
    rows, _ = vla.prompt_ids(list(commands))
    return [len(r) + n_patches + ACTION_DIM - 1 for r in rows]


def _suffix(positions: dict[str, torch.Tensor], i: int) -> np.ndarray:
    """Row ``i``'s positions after its instruction, through its last prompt position."""
    last = int(positions["last_prompt"][i])
    ins = np.flatnonzero(positions["instruction"][i].numpy())
    return np.arange(int(ins.max()) + 1 if len(ins) else last, last + 1)


def group_positions(vla: Any, images: np.ndarray, commands_a: Sequence[str],
                    commands_b: Sequence[str], group: str
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per observation, the aligned positions of ``group`` in A's and B's sequences.

    Raises:
        PatchError: A and B do not align on ``group`` (see the module docstring).
    """
    pa = vla.prepare_inputs(images, list(commands_a))["positions"]
    pb = vla.prepare_inputs(images, list(commands_b))["positions"]
    # patches, then the state token of a model that reads one (missing here)
    n_patches = int(pa["patches"][0].sum()) + getattr(vla, "n_state_tokens", 0)
    out = []
    for i, (a, b) in enumerate(zip(commands_a, commands_b)):
        if group == "last_prompt":
            src, dst = np.array([int(pb["last_prompt"][i])]), np.array([int(pa["last_prompt"][i])])
        elif group == "suffix":
            dst, src = _suffix(pa, i), _suffix(pb, i)
            if len(dst) != len(src):
                raise PatchError(f"observation {i}: {a!r} and {b!r} are followed by {len(dst)} "
                                 f"and {len(src)} prompt tokens; suffix positions are aligned "
                                 "one to one")
        elif group == ALL_POSITIONS:
            la, lb = (teacher_forced_lengths(vla, [c], n_patches)[0] for c in (a, b))
            if la != lb:
                raise PatchError(f"observation {i}: {a!r} and {b!r} give sequences of {la} "
                                 f"and {lb} tokens; patching all positions needs equal lengths")
            src = dst = np.arange(la)
        else:
            dst = np.flatnonzero(pa[group][i].numpy())
            src = np.flatnonzero(pb[group][i].numpy())
            if len(dst) != len(src):
                raise PatchError(f"observation {i}: {a!r} and {b!r} tokenise to {len(dst)} and "
                                 f"{len(src)} {group} tokens; {group} positions are aligned "
                                 "one to one, so they must be equal (or drop the group)")
        out.append((dst, src))
    return out


def capture_states(vla: Any, images: np.ndarray, commands: Sequence[str], prefix: np.ndarray,
                   layers: Sequence[str]) -> tuple[np.ndarray, dict[str, torch.Tensor]]:
    """The action distributions of one teacher-forced forward and every ``layers`` output
    of it, whole: ``(probs (N, 7, bins), {layer: (N, T, d)})``."""
    store: dict[str, torch.Tensor] = {}

    def keep(name: str):
        def fn(h: torch.Tensor) -> torch.Tensor:
            store[name] = h.detach().clone()
            return h  # unchanged: this forward is the reference

        return fn

    with edit_outputs(vla, {name: keep(name) for name in layers}):
        probs = vla.action_distributions(images, list(commands), prefix)
    missing = [n for n in layers if n not in store]
    if missing:
        raise PatchError(f"layers {', '.join(missing)} did not run in the forward")
    return probs, store


def patched_distributions(vla: Any, images: np.ndarray, commands: Sequence[str],
                          prefix: np.ndarray,
                          patches: dict[str, tuple[torch.Tensor, Index]]) -> np.ndarray:
    """Action distributions of one forward with layer outputs overwritten.

    ``patches`` maps a layer to ``(source states (M, T', d), index)``: in that layer's
    output ``h``, ``h[dst_rows, dst_pos] = source[src_rows, src_pos]``; every other state is
    the forward's own. The edit hooks are removed when it returns.
    """
    def make(source: torch.Tensor, index: Index):
        dst_rows, dst_pos, src_rows, src_pos = index

        def fn(h: torch.Tensor) -> torch.Tensor:
            if dst_pos.numel() and int(dst_pos.max()) >= h.shape[1]:
                raise PatchError(f"a patch position {int(dst_pos.max())} is outside the "
                                 f"layer's {h.shape[1]} positions (not a sequence layer?)")
            out = h.clone()
            out[dst_rows, dst_pos] = source[src_rows, src_pos].to(h.dtype)
            return out

        return fn

    with edit_outputs(vla, {name: make(*spec) for name, spec in patches.items()}):
        return vla.action_distributions(images, list(commands), prefix)


def _index(positions: Sequence[tuple[np.ndarray, np.ndarray]], row_offset: int = 0) -> Index:
    dst_rows, dst_pos, src_rows, src_pos = [], [], [], []
    for i, (dst, src) in enumerate(positions):
        dst_rows.append(np.full(len(dst), row_offset + i))
        src_rows.append(np.full(len(src), i))
        dst_pos.append(dst)
        src_pos.append(src)
    return tuple(torch.from_numpy(np.concatenate(x).astype(np.int64))  # type: ignore[return-value]
                 for x in (dst_rows, dst_pos, src_rows, src_pos))


def joint_kl(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Chain-rule KL(p || q) at the shared prefix, summed over action dimensions."""
    from aliasing.divergence import joint_kl as _joint_kl

    return _joint_kl(p, q)


@contextlib.contextmanager
def _logits_at_actions(vla: Any, lengths: Sequence[int]) -> Iterator[None]:
    """Inside the block, the language model's head sees only the ``ACTION_DIM`` positions
    whose logits give the action distributions (row ``i``: text positions
    ``lengths[i] - 1 ..``, after the patches), so a forward returns logits ``(B, 7, V)``
    instead of ``(B, T, V)`` (the same hidden states, the same head)."""
    head = vla._core.language_model.get_output_embeddings()
    steps = torch.arange(ACTION_DIM)
    start = torch.as_tensor([n - 1 for n in lengths])

    def gather(module: Any, args: tuple[Any, ...]) -> tuple[Any, ...]:
        hidden = args[0]
        if hidden.ndim != 3 or hidden.shape[0] != len(start):
            return args
        n_patches = hidden.shape[1] - int(max(lengths)) - (ACTION_DIM - 1)
        idx = (start[:, None] + steps + n_patches).to(hidden.device)
        taken = torch.gather(hidden, 1, idx[..., None].expand(-1, -1, hidden.shape[-1]))
        return (taken, *args[1:])

    handle = head.register_forward_pre_hook(gather)
    try:
        yield
    finally:
        handle.remove()


def sweep_distributions(vla: Any, images: np.ndarray, commands: Sequence[str],
                        prefix: np.ndarray, edits: dict[str, Callable] | None = None
                        ) -> np.ndarray:
    """Action distributions (N, 7, bins) of one teacher-forced forward at ``prefix``, with
    ``edits`` (:func:`probing.hooks.edit_outputs`) active: what
    :meth:`~grounder.vla.base.TokenActionVLA.action_distributions` returns, with the head
    applied at the 7 action positions only. Every distribution of :func:`patch_sweep`
    comes from here, so its runs compare like with like, bit for bit."""
    images = check_images(images, vla.expected_image_hw)
    commands = check_batch(images, commands)
    prefix = np.asarray(prefix)
    if prefix.shape != (len(images), ACTION_DIM):
        raise PatchError(f"prefix must be ({len(images)}, {ACTION_DIM}), got {prefix.shape}")
    rows, _ = vla.prompt_ids(commands)
    lengths = [len(r) for r in rows]
    seqs = [r + prefix[i, : ACTION_DIM - 1].tolist() for i, r in enumerate(rows)]
    ids, mask = vla._pad(seqs)
    pixel_values = vla.image_transform(images).to(vla.device)
    with edit_outputs(vla, edits or {}), _logits_at_actions(vla, lengths), torch.no_grad():
        logits = vla.model(input_ids=ids, attention_mask=mask,
                           pixel_values=pixel_values).logits
    if logits.shape[1] != ACTION_DIM:
        raise PatchError(f"the head saw {logits.shape[1]} positions, not the {ACTION_DIM} "
                         "action positions")
    return vla._centre_probs(logits).double().cpu().numpy()


def _keep_at(store: dict[str, torch.Tensor], name: str, rows: torch.Tensor,
             pos: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
    """An edit that keeps ``h[rows, pos]`` (M, d) of a layer output and changes nothing."""
    def fn(h: torch.Tensor) -> torch.Tensor:
        store[name] = h[rows, pos].detach().clone()
        return h

    return fn


def _put_at(source: torch.Tensor, dst_rows: torch.Tensor,
            dst_pos: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
    """An edit that writes ``source`` (M, d) at ``h[dst_rows, dst_pos]``."""
    def fn(h: torch.Tensor) -> torch.Tensor:
        if dst_pos.numel() and int(dst_pos.max()) >= h.shape[1]:
            raise PatchError(f"a patch position {int(dst_pos.max())} is outside the "
                             f"layer's {h.shape[1]} positions (not a sequence layer?)")
        out = h.clone()
        out[dst_rows, dst_pos] = source.to(h.dtype)
        return out

    return fn


def patch_sweep(vla: Any, images: np.ndarray, commands_a: Sequence[str],
                commands_b: Sequence[str], *, layers: str | Sequence[str] | None = None,
                groups: str | Sequence[str] = GROUPS, batch_size: int = 32) -> Any:
    """Patch B's states into A's run at every layer x position group.

    Args:
        vla: an OpenVLA-format backend (MiniVLA, OpenVLA).
        images: uint8 (N, H, W, 3), one frame per observation (both commands see it).
        commands_a, commands_b: one command each per observation.
        layers: sequence layers (default: every ``llm.layer.{i}``); short names or
            ``named_modules()`` paths of modules whose output spans the whole sequence.
        groups: position groups (:data:`GROUPS`, or ``all``).
        batch_size: rows of one patched forward (groups x observations): the observations
            go in chunks of ``max(1, batch_size // len(groups))``, which bounds the peak
            memory. The values do not depend on it (bit for bit where the commands
            tokenise to one length; otherwise up to float32 rounding, as each chunk pads
            to its own width).

    Returns:
        DataFrame, one row per (layer, group, observation): ``kl_ab`` = KL(A || B),
        ``kl_patched`` = KL(A patched || B), ``recovered`` = 1 - their ratio (NaN where
        ``kl_ab`` is 0: the commands act alike, nothing to recover).

    Raises:
        PatchError / LayerError: one line (backend, group, alignment, layer).
    """
    import pandas as pd

    _check_backend(vla)
    commands_a, commands_b = list(commands_a), list(commands_b)
    if not len(images) == len(commands_a) == len(commands_b):
        raise PatchError(f"{len(images)} frames, {len(commands_a)} A and {len(commands_b)} B "
                         "commands: one of each per observation")
    if batch_size < 1:
        raise PatchError(f"batch_size must be >= 1, got {batch_size}")
    groups = resolve_groups(groups)
    if layers is None:
        layers = "llm"
    layers = resolve_layers(vla, layers)
    for name in layers:
        resolve_module(vla, name)
    # every group's alignment is checked before any forward: a refusal costs nothing
    positions = {g: group_positions(vla, images, commands_a, commands_b, g) for g in groups}
    n = len(images)
    chunk = max(1, batch_size // len(groups))
    kl_ab = np.zeros(n)
    kl_p = {(layer, g): np.zeros(n) for layer in layers for g in groups}
    for lo in range(0, n, chunk):
        hi = min(n, lo + chunk)
        c = hi - lo
        imgs, cmd_a, cmd_b = images[lo:hi], commands_a[lo:hi], commands_b[lo:hi]
        prefix = vla.greedy_prefix(imgs, cmd_a)
        p_a = sweep_distributions(vla, imgs, cmd_a, prefix)
        parts = [_index(positions[g][lo:hi], row_offset=k * c) for k, g in enumerate(groups)]
        dst_rows, dst_pos, src_rows, src_pos = (torch.cat([ix[j] for ix in parts])
                                                for j in range(4))
        # B's states at the positions patched, every group's in order: (M, d) per layer
        kept: dict[str, torch.Tensor] = {}
        p_b = sweep_distributions(vla, imgs, cmd_b, prefix,
                                  {name: _keep_at(kept, name, src_rows, src_pos)
                                   for name in layers})
        missing = [name for name in layers if name not in kept]
        if missing:
            raise PatchError(f"layers {', '.join(missing)} did not run in the forward")
        kl_ab[lo:hi] = joint_kl(p_a, p_b)
        tiled_images = np.concatenate([imgs] * len(groups))
        tiled_prefix = np.concatenate([prefix] * len(groups))
        for layer in layers:  # one forward per layer: rows = groups x observations
            probs = sweep_distributions(vla, tiled_images, cmd_a * len(groups), tiled_prefix,
                                        {layer: _put_at(kept.pop(layer), dst_rows, dst_pos)})
            release_freed_memory()  # glibc keeps the forward's freed buffers otherwise
            for k, g in enumerate(groups):
                kl_p[layer, g][lo:hi] = joint_kl(probs[k * c:(k + 1) * c], p_b)
        del kept, p_a, p_b
        release_freed_memory()
    rows = []
    for layer in layers:
        for g in groups:
            for i in range(n):
                kp = kl_p[layer, g][i]
                rec = 1.0 - kp / kl_ab[i] if kl_ab[i] > 0 else float("nan")
                rows.append({"layer": layer, "group": g, "observation": i,
                             "command_a": commands_a[i], "command_b": commands_b[i],
                             "kl_ab": float(kl_ab[i]), "kl_patched": float(kp),
                             "recovered": float(rec)})
    return pd.DataFrame(rows)


def recovered_table(rows: Any) -> Any:
    """Layer x group table of the KL fraction recovered over all observations:
    ``1 - sum kl_patched / sum kl_ab`` (observations weighted by their own divergence)."""
    sums = rows.groupby(["layer", "group"], sort=False)[["kl_ab", "kl_patched"]].sum()
    table = (1.0 - sums["kl_patched"] / sums["kl_ab"]).unstack("group")
    return table.loc[list(dict.fromkeys(rows["layer"])), list(dict.fromkeys(rows["group"]))]


# ---- closed loop ----------------------------------------------------------------------------
def prompt_states(vla: Any, images: np.ndarray, commands: Sequence[str],
                  layers: Sequence[str]) -> dict[str, torch.Tensor]:
    """Every ``layers`` output, whole (N, T, d), of one forward over the prompts (no action
    tokens: in a causal model the prompt's states do not depend on them)."""
    store: dict[str, torch.Tensor] = {}

    def keep(name: str):
        def fn(h: torch.Tensor) -> torch.Tensor:
            store.setdefault(name, h.detach().clone())
            return h

        return fn

    inputs = vla.prepare_inputs(images, list(commands))
    with edit_outputs(vla, {name: keep(name) for name in layers}):
        _lean_forward(vla, inputs)
    missing = [n for n in layers if n not in store]
    if missing:
        raise PatchError(f"layers {', '.join(missing)} did not run in the forward")
    return store


def patched_vla(vla: Any, layer: str, group: str, command_b: str) -> EditedVLA:
    """``vla`` with B's states patched into every call, for closed-loop rollouts of A.

    Each call runs B (``command_b``) on the call's own frames, then the call's commands
    (A) with layer ``layer``'s output at ``group`` overwritten by B's there. The patch
    applies to the forward over the prompt; KV-cached decode steps pass through (the patched
    states reach them through the cache, see :func:`probing.hooks.is_decode_step`).
    """
    _check_backend(vla)
    if resolve_groups(group) == [ALL_POSITIONS]:
        raise PatchError(f"closed-loop patching takes a prompt group ({', '.join(GROUPS)}), "
                         "not all: the action tokens change each step")

    def edits_for(images: np.ndarray, commands: list[str]) -> dict[str, Callable]:
        commands_b = [command_b] * len(commands)
        states = prompt_states(vla, images, commands_b, [layer])[layer]
        dst_rows, dst_pos, src_rows, src_pos = _index(
            group_positions(vla, images, commands, commands_b, group))

        def fn(h: torch.Tensor) -> torch.Tensor:
            if is_decode_step(h):
                return h
            out = h.clone()
            out[dst_rows, dst_pos] = states[src_rows, src_pos].to(h.dtype)
            return out

        return {layer: fn}

    return EditedVLA(vla, edits_for, f"patch {layer} @ {group} from {command_b!r}")


Job = tuple[str, Any, Any, str]
"""``(variant, episode spec, vla, command)``: one closed-loop rollout."""


def closed_loop(jobs: Sequence[Job], *, max_steps: int | None = None,
                progress: Any = None) -> Any:
    """Run every job with :func:`grounder.rollout.run_episode` in one simulator (an env
    per task / split / start, reused across jobs).

    Returns:
        DataFrame, one row per job: ``variant, seed, command, success, success_any,
        steps``.
    """
    import pandas as pd

    from grounder.envs import make_env
    from grounder.rollout import run_episode

    rows = []
    envs: dict[tuple, Any] = {}
    try:
        for variant, spec, vla, command in jobs:
            key = (spec.task, spec.split, spec.start)
            if key not in envs:
                envs[key] = make_env(spec.task, split=spec.split, start=spec.start)
            res = run_episode(envs[key], vla, spec, command, max_steps=max_steps)
            rows.append({"variant": variant, "task": spec.task, "seed": spec.seed,
                         "command": command, "success": bool(res.success),
                         "success_any": bool(res.success_any), "steps": res.steps})
            if progress is not None:
                progress.update(1)
    finally:
        for env in envs.values():
            env.close()
    return pd.DataFrame(rows)


def success_table(rollouts: Any, pairs: Sequence[tuple[str, str]] = (), *,
                  n_boot: int = 2000, seed: int = 0) -> Any:
    """Success rate per variant with a 95 % bootstrap interval over episodes, then the
    paired differences ``a - b`` for each ``(a, b)`` in ``pairs`` (same episodes)."""
    import pandas as pd

    from probing.probes import bootstrap_ci, paired_diff_ci

    rows = []
    for variant, g in rollouts.groupby("variant", sort=False):
        ok = g.success.to_numpy(dtype=float)
        lo, hi = bootstrap_ci(ok, g.seed.to_numpy(), n_boot=n_boot, seed=seed)
        rows.append({"row": variant, "success": ok.mean(), "ci_low": lo, "ci_high": hi,
                     "episodes": len(g)})
    for a, b in pairs:
        ga = rollouts[rollouts.variant == a].set_index("seed").success
        gb = rollouts[rollouts.variant == b].set_index("seed").success
        common = ga.index.intersection(gb.index)
        d, lo, hi = paired_diff_ci(ga[common].to_numpy(float), gb[common].to_numpy(float),
                                   n_boot=n_boot, seed=seed)
        rows.append({"row": f"{a} - {b}", "success": d, "ci_low": lo, "ci_high": hi,
                     "episodes": len(common)})
    return pd.DataFrame(rows)


# ---- command pairs --------------------------------------------------------------------------
def name_board(spec: Any, item: Any, dims: str) -> str | None:
    """The command putting the source on ``item`` (the target or another board of its kind)
    named by ``dims``: ``oracle`` (colour + place, :func:`~grounder.envs.language.oracle_command`)
    or ``truth:<dims>`` / ``<dims>`` (:func:`~grounder.envs.language.truth_command`); None
    where those dimensions do not single ``item`` out."""
    from grounder.envs.language import oracle_command, truth_command

    as_target = dataclasses.replace(spec, target=item)
    if dims == "oracle":
        return oracle_command(as_target)
    return truth_command(as_target, dims.removeprefix("truth:"))


def check_dims(dims: str) -> None:
    """Fail (one line, :class:`PatchError`) for ``--dims`` that are neither ``oracle`` nor
    truth dimensions."""
    from grounder.envs.language import UnknownDimensionError, parse_dimensions

    if dims == "oracle":
        return
    try:
        parse_dimensions(dims.removeprefix("truth:"))
    except UnknownDimensionError as err:
        raise PatchError(f"--dims: {err}, or oracle") from None


def command_pairs(vla: Any, specs: Sequence[Any], dims: str = "oracle"
                  ) -> tuple[list[Any], list[str], list[str]]:
    """Per episode, B naming the target and A naming a distractor board of its kind, both
    by ``dims``, A the first distractor (left to right) whose command aligns with B's on
    every position group (same instruction token count). Episodes without one are dropped.

    Returns:
        ``(kept specs, commands A, commands B)``.
    """
    order = {"left": 0, "center": 1, "right": 2}
    kept, cmd_a, cmd_b = [], [], []
    for spec in specs:
        b = name_board(spec, spec.target, dims)
        if b is None:
            continue
        others = sorted((i for i in spec.items if i.kind == spec.target.kind
                         and i is not spec.target and i.role != "target"),
                        key=lambda i: order.get(i.position, 3))
        for item in others:
            a = name_board(spec, item, dims)
            if a is None or a == b:
                continue
            # aligned as group_positions requires: equal prompt and instruction lengths
            rows, spans = vla.prompt_ids([a, b])
            (lo_a, hi_a), (lo_b, hi_b) = spans
            if len(rows[0]) != len(rows[1]) or hi_a - lo_a != hi_b - lo_b:
                continue
            kept.append(spec)
            cmd_a.append(a)
            cmd_b.append(b)
            break
    return kept, cmd_a, cmd_b


def best_patch(table: Any) -> tuple[str, str, float]:
    """``(layer, group, recovered)`` of the heat-map's largest recovered KL over the prompt
    groups (``all``, the upper bound, excluded); ties go to the earliest layer."""
    groups = [g for g in table.columns if g != ALL_POSITIONS]
    if not groups:
        raise PatchError("no prompt group to choose the best patch from")
    sub = table[groups]
    values = sub.to_numpy(dtype=float)
    if np.isnan(values).all():
        raise PatchError("no pair of commands acts differently (KL(A || B) = 0 everywhere)")
    flat = int(np.nanargmax(values))
    i, j = divmod(flat, values.shape[1])
    return str(sub.index[i]), str(groups[j]), float(values[i, j])


def plot_heatmap(table: Any, path: Path, title: str) -> None:
    """The layer x position-group heat-map of recovered KL (seaborn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    fig, ax = plt.subplots(figsize=(1.6 * len(table.columns) + 2.5,
                                    0.55 * len(table.index) + 1.8))
    sns.heatmap(table.astype(float), annot=True, fmt=".2f", vmin=0, vmax=1, cmap="viridis",
                cbar_kws={"label": "recovered = 1 - KL(A patched || B) / KL(A || B)"}, ax=ax)
    ax.set(xlabel="position group patched with B's states", ylabel="layer", title=title)
    ax.tick_params(axis="y", rotation=0)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


# ---- CLI ------------------------------------------------------------------------------------
T = TypeVar("T")


@dataclass
class ClosedLoopArgs:
    """The closed loop of a probing run (:mod:`probing.patch`, :mod:`probing.erase`): up to
    ``rollouts`` held-out episodes, from the seeds after the fitting ones, each variant run
    for at most ``max_steps`` control steps (:func:`closed_loop`)."""

    rollouts: int = arg(12, "held-out episodes run closed loop under each variant compared "
                        "(0 skips the closed loop)")
    max_steps: int | None = arg(None, "cap on control steps per rollout (default: the "
                                "task's limit)")

    def held_out(self, first: int, named: Callable[[int], list[T]]) -> list[T]:
        """Up to ``rollouts`` items of ``named(offset)`` (an episode offset's items: none
        where its command source names no target) for the offsets from ``first`` on,
        trying at most ``4 * rollouts + 8`` of them."""
        out: list[T] = []
        offset = first
        while len(out) < self.rollouts and offset < first + 4 * self.rollouts + 8:
            out += named(offset)
            offset += 1
        return out


class PatchRunError(ValueError):
    """What only shows once the VLA loads (a layer it lacks, a backend that cannot be
    patched, commands that do not align): one line, exit 2."""


@dataclass
class PatchConfig(SceneVLAArgs, ClosedLoopArgs):
    """Arguments of ``probing.patch``: the episodes (:class:`grounder.args.SceneArgs`), the
    VLA (:class:`grounder.args.VLAArgs`, OpenVLA-format: minivla, openvla), the sweep and its
    closed loop (:class:`ClosedLoopArgs`: variants A, B and A + best patch)."""

    episodes: int = arg(24, "episodes whose first frames the sweep patches (seeds seed ..)")
    dims: str = arg("oracle", "how A and B name their board: oracle (colour + place) or "
                    "truth dimensions (colour, place, colour+place, ...); B names the target, "
                    "A a distractor")
    command_a: str | None = arg(None, "one fixed command A for every frame (with "
                                "--command-b; replaces --dims and skips the closed loop)")
    command_b: str | None = arg(None, "one fixed command B for every frame (with --command-a)")
    layers: str = arg("llm", "layers to patch: llm (every llm.layer.{i}), comma-separated "
                      "short names or named_modules() paths of sequence modules")
    groups: str = arg(",".join(GROUPS), "position groups, comma list of instruction, "
                      "suffix, last_prompt, patches, all (every position: the upper bound)")
    batch_size: int = arg(32, "rows of one patched forward (position groups x frames): "
                          "bounds the sweep's peak memory, not its values")
    out: str = arg("outputs/patching", "output folder")

    def check(self) -> None:
        """Everything checkable before the VLA loads (raises :class:`ArgsError`)."""
        self.check_scene_vla(("--episodes", self.episodes, 1), ("--rollouts", self.rollouts, 0),
                             ("--batch-size", self.batch_size, 1))
        if self.max_steps is not None and self.max_steps < 1:
            raise ArgsError(f"--max-steps must be >= 1, got {self.max_steps}")
        if (self.command_a is None) != (self.command_b is None):
            raise ArgsError("--command-a and --command-b go together")
        try:
            resolve_groups(self.groups)
            check_dims(self.dims)
        except PatchError as err:
            raise ArgsError(str(err)) from None
        check_out_dir(self.out)


Config = PatchConfig


def run(cfg: PatchConfig) -> dict[str, Any]:
    """The sweep, its heat-map and the closed loop of ``cfg``, written under ``cfg.out``.

    Returns:
        the ``patch_results.json`` document.

    Raises:
        ArgsError: bad config (one line), before any work.
        PatchRunError: one line, before anything is written.
    """
    import pandas as pd

    from grounder.memory import peak_rss_mb, rss_mb
    from probing.data import render_frames
    from probing.run import _bar

    t0 = cfg.start_run()
    groups = resolve_groups(cfg.groups)
    try:
        vla = cfg.build_vla()
        _check_backend(vla)
        layers = resolve_layers(vla, cfg.layers)
        flat = [n for n in layers if is_image_only(vla, n)]
        if flat:
            raise PatchError(f"layer {flat[0]!r} sees only the image (its output is the patch "
                             "sequence, not the prompt's); patch llm.layer.{i} or a submodule "
                             "of one")
    except (VLAError, LayerError, PatchError) as err:
        raise PatchRunError(str(err).splitlines()[0]) from None
    rss_model = rss_mb()
    specs = [cfg.scene_spec(i) for i in range(cfg.episodes)]
    if cfg.command_a is not None:
        kept, cmd_a, cmd_b = specs, [cfg.command_a] * len(specs), [cfg.command_b] * len(specs)
    else:
        kept, cmd_a, cmd_b = command_pairs(vla, specs, cfg.dims)
        if not kept:
            raise PatchRunError(f"--dims {cfg.dims}: no episode of the {len(specs)} has a "
                                "distractor command that aligns with the target's")
    try:
        with _bar(len(kept), "render", "ep") as bar:
            images, _ = render_frames(kept, (0,), bar)
        t_render = time.perf_counter()
        # the simulator's renderer dominates this process's memory: the sweep's own cost is
        # the resident memory it adds
        rss_sweep = rss_mb()
        rows = patch_sweep(vla, images, cmd_a, cmd_b, layers=layers, groups=groups,
                          batch_size=cfg.batch_size)
        rss_sweep_after = rss_mb()
    except (PatchError, RenderBackendError) as err:
        raise PatchRunError(str(err).splitlines()[0]) from None
    t_sweep = time.perf_counter()
    table = recovered_table(rows)
    layer, group, recovered = best_patch(table)

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    rows.to_csv(out / "patch_rows.csv", index=False)
    table.to_csv(out / "patch_recovered.csv", index_label="layer")
    desc = vla.describe()
    name = f"{kept[0].task} · {cfg.vla} ({Path(str(desc.get('checkpoint'))).name})"
    plot_heatmap(table, out / "patch_heatmap.png",
                 f"{name}: KL(A || B) recovered, {len(kept)} frames\n"
                 f"A names a distractor, B the target ({cfg.dims})")
    dropped = len(specs) - len(kept)

    # ---- closed loop on held-out episodes ----
    rollouts = pd.DataFrame()
    success = pd.DataFrame()
    note = ""
    if cfg.rollouts and cfg.command_a is not None:
        note = "closed loop skipped: a fixed --command-a/--command-b pair names no episode's target"
    elif cfg.rollouts:
        held = cfg.held_out(cfg.episodes, lambda k: list(zip(
            *command_pairs(vla, [cfg.scene_spec(k)], cfg.dims))))
        jobs: list[Job] = []
        for spec, a, b in held:
            jobs += [("A", spec, vla, a), ("B", spec, vla, b),
                     ("A + best patch", spec, patched_vla(vla, layer, group, b), a)]
        try:
            with _bar(len(jobs), "closed loop", "ep") as bar:
                rollouts = closed_loop(jobs, max_steps=cfg.max_steps, progress=bar)
        except RenderBackendError as err:
            raise PatchRunError(str(err).splitlines()[0]) from None
        success = success_table(rollouts, [("A + best patch", "B"), ("A + best patch", "A")],
                                seed=cfg.seed)
        rollouts.to_csv(out / "patch_closed_loop.csv", index=False)
        success.to_csv(out / "patch_success.csv", index=False)
    t_loop = time.perf_counter()
    text = format_report(table, (layer, group, recovered), success, len(kept), dropped, note)
    result = {
        "config": dataclasses.asdict(cfg), "vla": desc, "n_frames": len(kept),
        "dropped_episodes": dropped, "layers": layers, "groups": groups,
        "recovered": json.loads(table.to_json(orient="index")),
        "best": {"layer": layer, "group": group, "recovered": recovered},
        "success": success.to_dict("records"), "note": note, "table": text,
        "timing_s": {"render": t_render - t0, "sweep": t_sweep - t_render,
                     "closed_loop": t_loop - t_sweep, "total": t_loop - t0},
        "peak_rss_mb": peak_rss_mb(), "rss_after_model_mb": rss_model,
        "rss_before_sweep_mb": rss_sweep, "rss_after_sweep_mb": rss_sweep_after,
    }
    (out / "patch_results.json").write_text(json.dumps(result, indent=2, default=str))
    return result


def format_report(table: Any, best: tuple[str, str, float], success: Any, n: int,
                  dropped: int, note: str = "") -> str:
    """The printed report: the heat-map values, the best patch, closed-loop success."""
    lines = [f"recovered KL (1 - KL(A patched || B) / KL(A || B)), {n} frames"
             + (f" ({dropped} episodes dropped: no aligned distractor command)" if dropped
                else ""),
             table.to_string(float_format=lambda v: f"{v:.3f}"),
             f"best patch: {best[0]} @ {best[1]} recovers {100 * best[2]:.1f} %"]
    if len(success):
        lines.append("closed-loop success (95 % bootstrap CI over episodes):")
        for r in success.itertuples():
            lines.append(f"  {r.row:<24} {100 * r.success:+6.1f} % "
                         f"[{100 * r.ci_low:.1f}, {100 * r.ci_high:.1f}]  ({r.episodes} ep)"
                         if " - " in r.row else
                         f"  {r.row:<24} {100 * r.success:6.1f} % "
                         f"[{100 * r.ci_low:.1f}, {100 * r.ci_high:.1f}]  ({r.episodes} ep)")
    if note:
        lines.append(note)
    return "\n".join(lines)


def print_report(cfg: Any, result: dict[str, Any]) -> None:
    """What ``probing.patch`` and ``probing.erase`` print after a run: the result's
    ``table``, then wall time, peak RSS and the output folder."""
    print(result["table"])
    print(f"wall {result['timing_s']['total']:.0f} s · peak RSS {result['peak_rss_mb']:.0f} "
          f"MB · outputs in {cfg.out}/")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2, nothing written)."""
    from grounder.args import cli_main

    return cli_main(PatchConfig, run, argv, PROG, __doc__, (PatchRunError,), print_report)


if __name__ == "__main__":
    sys.exit(main())
