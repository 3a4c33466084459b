"""Activation patching on a token-action VLA: which layer and positions carry the command?

Run command A and command B on the same frame. At layer ``l``, replace the hidden states of
A's run at one position group with B's states there, and measure how much of the action
distribution's divergence ``KL(A || B)`` the patch recovers::

    from probing.patch import patch_sweep, recovered_table
    rows = patch_sweep(vla, images, commands_a, commands_b)     # one row per (layer, group, obs)
    recovered_table(rows)                                       # layer x group heat-map values

Everything is exact: the action-token distributions come from one teacher-forced forward
(:meth:`~grounder.vla.base.TokenActionVLA.action_distributions`), every run of an
observation on the same prefix (A's greedy action), so ``KL`` is the chain rule's joint KL
at that prefix (:func:`aliasing.divergence.joint_kl`), with no sampling.
``recovered = 1 - KL(A patched || B) / KL(A || B)``: 0 when the patch changes nothing, 1
when it turns A's distribution into B's.

**Position groups** (the OpenVLA-format sequence is ``BOS, patches, prompt, action
tokens``):

- ``instruction``: the command's own tokens. Positions are aligned one to one in order, so
  A and B must tokenise to the same number of instruction tokens (commands that differ in
  words of one token each: "the red board" vs "the blue board"); otherwise the sweep
  refuses in one line, naming the observation;
- ``last_prompt``: the last prompt position of each (the one that predicts the first action
  token), whatever the lengths;
- ``patches``: the image patches (the same positions in both runs). Patches precede the
  prompt, so in a causal model they do not see the command: B's states there equal A's
  and patching them recovers nothing; the group is the control;
- ``all``: every position of the teacher-forced sequence (A and B of equal token length);
  patching it at any layer reproduces B's distribution, the upper bound.

Cost: one batched forward per layer covers every group (rows = groups x observations),
plus one forward each for A and B.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from grounder.vla.base import ACTION_DIM, VLAError
from probing.hooks import edit_outputs, resolve_layers, resolve_module

GROUPS: tuple[str, ...] = ("instruction", "last_prompt", "patches")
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


def group_positions(vla: Any, images: np.ndarray, commands_a: Sequence[str],
                    commands_b: Sequence[str], group: str
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per observation, the aligned positions of ``group`` in A's and B's sequences.

    Raises:
        PatchError: A and B do not align on ``group`` (see the module docstring).
    """
    pa = vla.prepare_inputs(images, list(commands_a))["positions"]
    pb = vla.prepare_inputs(images, list(commands_b))["positions"]
    n_patches = int(pa["patches"][0].sum())
    out = []
    for i, (a, b) in enumerate(zip(commands_a, commands_b)):
        if group == "last_prompt":
            src, dst = np.array([int(pb["last_prompt"][i])]), np.array([int(pa["last_prompt"][i])])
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


def patch_sweep(vla: Any, images: np.ndarray, commands_a: Sequence[str],
                commands_b: Sequence[str], *, layers: str | Sequence[str] | None = None,
                groups: str | Sequence[str] = GROUPS) -> Any:
    """Patch B's states into A's run at every layer x position group.

    Args:
        vla: an OpenVLA-format backend (MiniVLA, OpenVLA).
        images: uint8 (N, H, W, 3), one frame per observation (both commands see it).
        commands_a, commands_b: one command each per observation.
        layers: sequence layers (default: every ``llm.layer.{i}``); short names or
            ``named_modules()`` paths of modules whose output spans the whole sequence.
        groups: position groups (:data:`GROUPS`, or ``all``).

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
    groups = resolve_groups(groups)
    if layers is None:
        layers = "llm"
    layers = resolve_layers(vla, layers)
    for name in layers:
        resolve_module(vla, name)
    # every group's alignment is checked before any forward: a refusal costs nothing
    positions = {g: group_positions(vla, images, commands_a, commands_b, g) for g in groups}
    prefix = vla.greedy_prefix(images, commands_a)
    p_a = vla.action_distributions(images, commands_a, prefix)
    p_b, states_b = capture_states(vla, images, commands_b, prefix, layers)
    kl_ab = joint_kl(p_a, p_b)
    n = len(images)
    tiled_images = np.concatenate([images] * len(groups))
    tiled_commands = commands_a * len(groups)
    tiled_prefix = np.concatenate([prefix] * len(groups))
    index = [_index(positions[g], row_offset=k * n) for k, g in enumerate(groups)]
    index = tuple(torch.cat([ix[j] for ix in index]) for j in range(4))
    rows = []
    for layer in layers:  # one forward per layer: rows = groups x observations
        probs = patched_distributions(vla, tiled_images, tiled_commands, tiled_prefix,
                                      {layer: (states_b[layer], index)})
        for k, g in enumerate(groups):
            kl_p = joint_kl(probs[k * n:(k + 1) * n], p_b)
            for i in range(n):
                rec = 1.0 - kl_p[i] / kl_ab[i] if kl_ab[i] > 0 else float("nan")
                rows.append({"layer": layer, "group": g, "observation": i,
                             "command_a": commands_a[i], "command_b": commands_b[i],
                             "kl_ab": float(kl_ab[i]), "kl_patched": float(kl_p[i]),
                             "recovered": float(rec)})
    return pd.DataFrame(rows)


def recovered_table(rows: Any) -> Any:
    """Layer x group table of the KL fraction recovered over all observations:
    ``1 - sum kl_patched / sum kl_ab`` (observations weighted by their own divergence)."""
    sums = rows.groupby(["layer", "group"], sort=False)[["kl_ab", "kl_patched"]].sum()
    table = (1.0 - sums["kl_patched"] / sums["kl_ab"]).unstack("group")
    return table.loc[list(dict.fromkeys(rows["layer"])), list(dict.fromkeys(rows["group"]))]
