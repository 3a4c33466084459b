"""OpenVLA's action format, shared by every token-action backend (OpenVLA, MiniVLA).

- Prompt: ``In: What action should the robot take to {instruction.lower()}?\\nOut:``.
- Discretisation: ``bins = linspace(-1, 1, n_bins)``; a normalised value ``x`` maps to
  ``digitize(x, bins)`` in ``1..n_bins`` and to the token id ``vocab_size - digitized``,
  so actions live on the last ``n_bins`` ids in reverse order. Decoding inverts it:
  ``d = vocab_size - id``, ``index = clip(d - 1, 0, n_bins - 2)`` selects one of the
  ``n_bins - 1`` bin centres (the midpoints of consecutive bins).
- Normalisation: per dimension, ``[q01, q99] -> [-1, 1]`` on the dimensions whose
  ``mask`` is true (the gripper is not normalised), and the inverse
  ``0.5 * (x + 1) * (q99 - q01) + q01`` to un-normalise, with ``norm_stats[unnorm_key]``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

OPENVLA_PROMPT = "In: What action should the robot take to {instruction}?\nOut:"


def openvla_prompt(instruction: str) -> str:
    """The OpenVLA prompt for ``instruction`` (lower-cased, as OpenVLA does)."""
    return OPENVLA_PROMPT.format(instruction=instruction.lower())


class ActionTokenizer:
    """Maps normalised continuous actions to the last ``n_bins`` token ids and back.

    Args:
        vocab_size: size of the text vocabulary whose tail holds the action tokens
            (32000 for OpenVLA's Llama-2 tokenizer).
        n_bins: number of bin edges (256 in OpenVLA), giving ``n_bins - 1`` centres.
    """

    def __init__(self, vocab_size: int, n_bins: int = 256) -> None:
        if vocab_size <= n_bins:
            raise ValueError(f"vocab_size {vocab_size} must exceed n_bins {n_bins}")
        self.vocab_size = int(vocab_size)
        self.n_bins = int(n_bins)
        self.bins = np.linspace(-1.0, 1.0, self.n_bins)
        self.bin_centers = (self.bins[:-1] + self.bins[1:]) / 2.0

    @property
    def first_id(self) -> int:
        """Smallest action token id (``vocab_size - n_bins``)."""
        return self.vocab_size - self.n_bins

    @property
    def n_values(self) -> int:
        """Distinct decoded values (``n_bins - 1`` bin centres)."""
        return self.n_bins - 1

    def encode(self, actions: np.ndarray) -> np.ndarray:
        """Token ids of normalised ``actions`` (any shape; values clipped to [-1, 1])."""
        x = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        return (self.vocab_size - np.digitize(x, self.bins)).astype(np.int64)

    def decode(self, token_ids: np.ndarray) -> np.ndarray:
        """Normalised actions (bin centres) of ``token_ids``."""
        d = self.vocab_size - np.asarray(token_ids, dtype=np.int64)
        idx = np.clip(d - 1, 0, self.n_values - 1)
        return self.bin_centers[idx]

    def token_to_bin(self, token_ids: np.ndarray) -> np.ndarray:
        """Bin-centre index (0 .. n_bins-2) of each token id."""
        return np.clip(self.vocab_size - np.asarray(token_ids, np.int64) - 1, 0, self.n_values - 1)

    def bin_to_token(self, bins: np.ndarray) -> np.ndarray:
        """Token id of each bin-centre index (inverse of :meth:`token_to_bin`)."""
        return self.vocab_size - 1 - np.asarray(bins, np.int64)

    def centre_token_ids(self) -> np.ndarray:
        """Token ids in bin-centre order: ``ids[k]`` decodes to ``bin_centers[k]``."""
        return self.bin_to_token(np.arange(self.n_values))


def _column_stats(a: np.ndarray) -> dict:
    return {"mean": a.mean(0).tolist(), "std": a.std(0).tolist(),
            "min": a.min(0).tolist(), "max": a.max(0).tolist(),
            "q01": np.quantile(a, 0.01, axis=0).tolist(),
            "q99": np.quantile(a, 0.99, axis=0).tolist()}


def compute_norm_stats(actions: np.ndarray, normalize_mask: np.ndarray | None = None) -> dict:
    """OpenVLA-style statistics of raw actions (N, D): mean, std, min, max, q01, q99, mask."""
    a = np.asarray(actions, dtype=np.float64)
    mask = np.ones(a.shape[1], bool) if normalize_mask is None else np.asarray(normalize_mask)
    return {
        "action": {**_column_stats(a), "mask": mask.astype(bool).tolist()},
        "num_transitions": int(a.shape[0]),
    }


def compute_state_stats(states: np.ndarray) -> dict:
    """Statistics of robot states (N, D) for ``norm_stats[key]["proprio"]`` (OpenVLA's
    field name); rows with a NaN (no state recorded) are left out."""
    s = np.asarray(states, dtype=np.float64)
    s = s[~np.isnan(s).any(1)]
    if not len(s):
        raise ValueError("no robot states to compute statistics from")
    return _column_stats(s)


def normalize_states(states: np.ndarray, norm_stats: Mapping,
                     unnorm_key: str | None = None) -> np.ndarray:
    """Raw robot states -> [-1, 1] between the dataset's min and max (clipped; NaN rows
    stay NaN, the model's missing state). Min and max, not q01 / q99: a rare state (the
    fingers shut on nothing) must not be clipped onto a common one (shut on an object)."""
    if unnorm_key is None:
        unnorm_key = next(iter(norm_stats))
    stats = norm_stats[unnorm_key].get("proprio")
    if stats is None:
        raise KeyError(f"norm_stats[{unnorm_key!r}] has no proprio statistics")
    lo, hi = np.asarray(stats["min"]), np.asarray(stats["max"])
    s = np.asarray(states, dtype=np.float64)
    return np.clip(2.0 * (s - lo) / np.maximum(hi - lo, 1e-8) - 1.0, -1.0, 1.0)


def _bounds(norm_stats: Mapping, unnorm_key: str | None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q01, q99, mask)`` of the dataset's action stats (mask: the normalised dims;
    every dim when the stats have none)."""
    if unnorm_key is None:
        if len(norm_stats) != 1:
            raise KeyError(
                f"several datasets in norm_stats; pass unnorm_key, one of {sorted(norm_stats)}"
            )
        unnorm_key = next(iter(norm_stats))
    if unnorm_key not in norm_stats:
        raise KeyError(f"unnorm_key {unnorm_key!r} not in norm_stats {sorted(norm_stats)}")
    s = norm_stats[unnorm_key]["action"]
    lo, hi = np.asarray(s["q01"]), np.asarray(s["q99"])
    return lo, hi, np.asarray(s.get("mask", np.ones_like(lo, bool)), bool)


def normalize_actions(actions: np.ndarray, norm_stats: Mapping,
                      unnorm_key: str | None = None) -> np.ndarray:
    """Raw actions -> [-1, 1] with q01/q99 on masked dims (clipped, as OpenVLA's data)."""
    lo, hi, mask = _bounds(norm_stats, unnorm_key)
    a = np.asarray(actions, dtype=np.float64)
    scaled = 2.0 * (a - lo) / np.maximum(hi - lo, 1e-8) - 1.0
    return np.clip(np.where(mask, scaled, a), -1.0, 1.0)


def unnormalize_actions(normalized: np.ndarray, norm_stats: Mapping,
                        unnorm_key: str | None = None) -> np.ndarray:
    """OpenVLA's ``predict_action`` un-normalisation of [-1, 1] actions."""
    lo, hi, mask = _bounds(norm_stats, unnorm_key)
    x = np.asarray(normalized, dtype=np.float64)
    return np.where(mask, 0.5 * (x + 1.0) * (hi - lo) + lo, x)
