"""Aliasing-aware candidate filter for GRPO (the plug-in point of issue 7, part 5).

In a GRPO group, a sampled command that makes the frozen VLA act like an earlier candidate
adds no learning signal but costs a full rollout. The filter spends **one batched forward**
per group on the episode's first frame, and marks each candidate aliased with an earlier one
(so the trainer can copy that candidate's rollout reward instead of running its own)::

    filt = AliasingCandidateFilter(vla)
    links = filt(first_frame, commands)       # e.g. [None, 0, None, 2, 0]
    # run rollouts only for i with links[i] is None; reward[i] = reward[links[i]] otherwise

On the first frame of a pick-and-place episode a VLA reaches for the source, so words
about the destination barely move its action and commands that differ only there look
aliased. ``starts=("pick", "grasped")`` (:func:`pick_place_filter`) asks the trainer for a
second frame, the same scene with the source already in the gripper, where the destination
drives the action; candidates are then aliased only if they are aliased on both.

The decision is the one :mod:`aliasing.measure` makes: the exact shared-prefix JS (summed
over action dimensions) does not exceed the ``1 - alpha`` quantile of the pair's
self-divergence floor at ``n`` samples. Continuous VLAs use the sample-based MMD test under
common random numbers instead (slower: a permutation test per pair).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from aliasing import divergence as dv
from aliasing.measure import (
    DEFAULT_N_EXACT,
    DEFAULT_N_SAMPLES,
    continuous_samples,
    token_distributions,
)
from grounder.vla.base import TokenActionVLA, check_images


class AliasingCandidateFilter:
    """Map each GRPO candidate to the earliest earlier candidate it is aliased with.

    Args:
        vla: a token-action VLA (exact) or a continuous VLA (samples).
        metric: decision metric (token: ``js``/``tv``/``w1``/``kl``; continuous: ``mmd2``...).
        n: samples per command the floor assumes (token, default 256) or draws (continuous,
            default 32).
        alpha: the floor quantile is ``1 - alpha``.
        repeats: null draws per command for the token floor.
        seed: seed of the floor simulation / the noise.
        starts: the episode starts whose first frames the trainer passes, in order (None:
            the training row's image only); e.g. ``("pick", "grasped")``.
    """

    def __init__(self, vla: Any, *, metric: str | None = None, n: int | None = None, alpha: float = 0.05,
                 repeats: int = 200, seed: int = 0,
                 starts: Sequence[str] | None = None) -> None:
        self.vla = vla
        self.token = isinstance(vla, TokenActionVLA)
        self.metric = metric or ("js" if self.token else "mmd2")
        self.n = n or (DEFAULT_N_EXACT if self.token else DEFAULT_N_SAMPLES)
        self.alpha, self.repeats, self.seed = alpha, repeats, seed
        self.starts = tuple(starts) if starts else None
        # (U, U) over the last call's distinct commands: the largest divergence over the
        # frames, and whether each pair was judged aliased (on every frame, both ways).
        self.last_values: np.ndarray | None = None
        self.last_aliased: np.ndarray | None = None

    def __call__(self, frames: np.ndarray, commands: list[str]) -> list[int | None]:
        """For each candidate, the index of an earlier candidate it is aliased with, or None.

        Links always point to a representative (a candidate whose own entry is None), the
        earliest one aliased with the candidate, so a trainer can share that rollout
        directly. Exact duplicates are linked without a forward.

        Args:
            frames: uint8 (H, W, 3) first observation of the episode, or (F, H, W, 3)
                frames of it (one per entry of ``starts``): two candidates are aliased only
                if they are aliased on every frame.
            commands: the group's candidate commands, in sampling order.
        """
        frames = check_images(frames)
        commands = list(commands)
        if not commands:
            return []
        uniq = list(dict.fromkeys(commands))  # one forward row per distinct text
        pos = {c: k for k, c in enumerate(uniq)}
        aliased = self._aliased(frames, uniq) if len(uniq) > 1 else np.ones((1, 1), bool)
        reps: list[int] = []  # indices into uniq of representatives
        link_u: list[int | None] = []
        for u in range(len(uniq)):
            hit = next((r for r in reps if aliased[r, u]), None)
            link_u.append(hit)
            if hit is None:
                reps.append(u)
        first_of = {}
        for k, c in enumerate(commands):
            first_of.setdefault(c, k)
        out: list[int | None] = []
        for k, c in enumerate(commands):
            u = pos[c]
            if first_of[c] != k:  # a duplicate: share with the first occurrence's rep
                rep_u = link_u[u] if link_u[u] is not None else u
            else:
                rep_u = link_u[u]
            out.append(None if rep_u is None else first_of[uniq[rep_u]])
        return out

    def _aliased(self, frames: np.ndarray, texts: list[str]) -> np.ndarray:
        c = len(texts)
        values = np.zeros((c, c))  # the largest divergence over the frames
        flags = np.ones((c, c), dtype=bool)
        if self.token:
            probs, _ = token_distributions(self.vla, frames, texts)
            centers = self.vla.bin_centers()
            for p in probs:
                # each frame's floors are drawn as a one-frame call draws them
                rng = np.random.default_rng(self.seed)
                nulls = [dv.token_floor(p[k], self.n, metric=self.metric, centers=centers,
                                        repeats=self.repeats, rng=rng) for k in range(c)]
                for i, j in _pairs(c):
                    t = dv.token_divergence_test(
                        p[i], p[j], n=self.n, metric=self.metric, centers=centers,
                        alpha=self.alpha, null=np.concatenate([nulls[i], nulls[j]]))
                    values[i, j] = max(values[i, j], t.value)
                    flags[i, j] &= t.aliased
        else:
            x, fresh = continuous_samples(self.vla, frames, texts, n=self.n, seed=self.seed)
            for f in range(len(frames)):
                for i, j in _pairs(c):
                    t = dv.continuous_divergence_test(x[f, i], x[f, j], fresh[f, i],
                                                      metric=self.metric, alpha=self.alpha,
                                                      rng=self.seed)
                    values[i, j] = max(values[i, j], t.value)
                    flags[i, j] &= t.aliased
        self.last_values = values
        # Aliased only if each is within the floor of the other (the pairwise decision is
        # symmetric for JS/TV/W1 but not for KL or the per-command floor of the samples).
        self.last_aliased = flags & flags.T
        return self.last_aliased

    @staticmethod
    def rollouts_saved(links: Sequence[int | None]) -> int:
        """How many rollouts the trainer skips for one group."""
        return sum(link is not None for link in links)


def _pairs(c: int) -> list[tuple[int, int]]:
    return [(i, j) for i in range(c) for j in range(c) if i != j]


def pick_place_filter(vla: Any) -> AliasingCandidateFilter:
    """The filter for pick-and-place training (``--candidate_filter
    aliasing.filter:pick_place_filter``): candidates are aliased only if they are aliased
    both on the episode's first frame and on its ``grasped`` start, where the destination
    words drive the action."""
    return AliasingCandidateFilter(vla, starts=("pick", "grasped"))
