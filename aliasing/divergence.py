"""Divergences between the action distributions a VLA produces under two commands.

Two regimes, matching the two VLA capabilities of :mod:`grounder.vla.base`:

**Token-action VLAs** (MiniVLA, OpenVLA) expose exact per-dimension distributions over the
action bins (:meth:`~grounder.vla.base.TokenActionVLA.action_distributions`), so the
divergences are computed in closed form, with no sampling noise:

- :func:`kl` (either direction), :func:`js`, :func:`tv` per dimension, and the ordinal
  :func:`w1` over the bin centres (a bin-0 vs bin-1 disagreement costs less than bin-0 vs
  bin-255, which KL/JS/TV cannot see);
- :func:`joint_kl`: the chain rule ``KL(p(a) || q(a)) = sum_d E_{a<d~p} KL(p(a_d|a<d) ||
  q(a_d|a<d))``. With one shared teacher-forced prefix the sum is that identity evaluated at
  the prefix (``prefix_kl``); averaging it over prefixes *sampled from p* gives an unbiased
  Monte-Carlo estimate of the joint KL.

**The self-divergence floor for token VLAs.** An exact forward is deterministic, so "the
same command, fresh sampling" divergence of two exact distributions is exactly zero. The
floor this module uses instead is the *expected sampling-noise floor at N*: the divergence
between two independent N-sample empirical distributions of the same command, simulated
from its exact distribution (multinomial draws, no model calls; :func:`token_floor`). It is
the resolution of an N-sample (N-rollout) experiment. :func:`token_divergence_test`
simulates that experiment for a pair, again from the exact distributions: the plug-in
divergence between an N-sample batch of each command, ranked in the null of the pair's
pooled self-divergences (a parametric permutation test). Commands are *aliased* when a
typical N-sample experiment would not tell them apart (its p-value exceeds ``alpha``; the
``power`` column says how often it would). KL on empirical histograms is
infinite wherever a bin is empty, so KL floors are computed on distributions mixed with a
small uniform mass (``smoothing``); decisions default to the bounded JS.

**Continuous VLAs** (pi0) give samples only, generated from caller-supplied noise, so the
estimators are sample based: :func:`mmd2_unbiased` (RBF kernel, median-heuristic bandwidth),
:func:`energy_distance` (``dcor``) and :func:`sliced_wasserstein` (POT, seeded). With common
random numbers (the same noise for both commands) the samples are paired and
:func:`permutation_test` swaps within pairs; the floor is the same command under fresh noise
(:func:`continuous_divergence_test`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

EPS = 1e-12

# ---- discrete, exact ---------------------------------------------------------------------


def _check_pq(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if p.shape[-1:] != q.shape[-1:]:
        raise ValueError(f"distributions must have the same shape, got {p.shape} vs {q.shape}")
    try:  # leading axes broadcast, so (C, 1, V) vs (1, C, V) gives a pairwise matrix
        p, q = np.broadcast_arrays(p, q)
    except ValueError:
        raise ValueError(f"distributions must have the same shape, got {p.shape} vs "
                         f"{q.shape}") from None
    return p, q


def kl(p: np.ndarray, q: np.ndarray, eps: float = EPS) -> np.ndarray:
    """``KL(p || q)`` in nats over the last axis (``0 log 0 = 0``; ``q`` floored at ``eps``)."""
    p, q = _check_pq(p, q)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0, p * (np.log(np.maximum(p, eps)) - np.log(np.maximum(q, eps))),
                         0.0)
    return np.maximum(terms.sum(-1), 0.0)  # clip float round-off below 0


def js(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Jensen-Shannon divergence in nats (symmetric, bounded by ``log 2``)."""
    p, q = _check_pq(p, q)
    m = 0.5 * (p + q)
    return 0.5 * kl(p, m) + 0.5 * kl(q, m)


def tv(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Total variation distance ``0.5 * sum |p - q|`` (symmetric, in [0, 1])."""
    p, q = _check_pq(p, q)
    return 0.5 * np.abs(p - q).sum(-1)


def w1(p: np.ndarray, q: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Ordinal 1-Wasserstein distance over sorted bin ``centers``: ``sum |F_p - F_q| dx``."""
    p, q = _check_pq(p, q)
    centers = np.asarray(centers, dtype=np.float64)
    order = np.argsort(centers)
    if centers.shape[0] != p.shape[-1]:
        raise ValueError(f"{centers.shape[0]} bin centres for {p.shape[-1]} bins")
    gaps = np.diff(centers[order])
    cdf_gap = np.cumsum(p[..., order] - q[..., order], axis=-1)[..., :-1]
    return np.abs(cdf_gap) @ gaps


def joint_kl(p_cond: np.ndarray, q_cond: np.ndarray) -> np.ndarray:
    """Chain-rule joint KL: the sum over action dimensions (axis -2) of the per-dimension
    KLs of conditionals teacher-forced on the same prefix.

    ``p_cond``/``q_cond`` are (..., D, n_bins). With a single prefix this is the chain rule
    evaluated at that prefix; pass a leading axis of prefixes sampled from ``p`` and take the
    mean of the result for a Monte-Carlo estimate of ``KL(p(a) || q(a))``.
    """
    return kl(p_cond, q_cond).sum(-1)


def _metric_fn(metric: str, centers: np.ndarray | None) -> Callable[[np.ndarray, np.ndarray],
                                                                    np.ndarray]:
    if metric == "kl":
        return kl
    if metric == "kl_rev":
        return lambda p, q: kl(q, p)
    if metric == "js":
        return js
    if metric == "tv":
        return tv
    if metric == "w1":
        if centers is None:
            raise ValueError("w1 needs the bin centres")
        return lambda p, q: w1(p, q, centers)
    raise ValueError(f"unknown metric {metric!r}; choose one of {', '.join(TOKEN_METRICS)}")


TOKEN_METRICS = ("kl", "kl_rev", "js", "tv", "w1")
SYMMETRIC = frozenset({"js", "tv", "w1"})


def token_divergences(p: np.ndarray, q: np.ndarray, centers: np.ndarray) -> dict[str, np.ndarray]:
    """All token metrics per dimension: ``{metric: (..., D)}`` for (..., D, n_bins) inputs."""
    return {m: _metric_fn(m, centers)(p, q) for m in TOKEN_METRICS}


def _smooth(p: np.ndarray, smoothing: float) -> np.ndarray:
    return (1.0 - smoothing) * p + smoothing / p.shape[-1]


def _empirical(rng: np.random.Generator, p: np.ndarray, n: int, repeats: int) -> np.ndarray:
    """``repeats`` empirical distributions of ``n`` draws from each row of ``p`` (D, V):
    returns (repeats, D, V)."""
    p = p / p.sum(-1, keepdims=True)  # float32 softmax rounding would trip multinomial
    counts = np.stack([rng.multinomial(n, row, size=repeats) for row in p], axis=1)
    return counts / float(n)


def _summed(metric: str, p: np.ndarray, q: np.ndarray, centers: np.ndarray | None,
            smoothing: float) -> np.ndarray:
    # KL on histograms needs smoothing (empty bins); the bounded metrics do not.
    if metric in ("kl", "kl_rev"):
        p, q = _smooth(p, smoothing), _smooth(q, smoothing)
    return _metric_fn(metric, centers)(p, q).sum(-1)


def empirical_bank(p: np.ndarray, n: int, repeats: int = 200,
                   rng: np.random.Generator | int | None = 0) -> np.ndarray:
    """Two independent banks of ``repeats`` ``n``-sample empirical distributions of one
    command's (D, n_bins) distribution: (2, repeats, D, n_bins). Simulated once per command
    and reused by every pair it is in (that is what keeps a C x C table cheap)."""
    rng = np.random.default_rng(rng)
    p = np.asarray(p, dtype=np.float64)
    return np.stack([_empirical(rng, p, n, repeats), _empirical(rng, p, n, repeats)])


def token_floor(p: np.ndarray, n: int = 256, *, metric: str = "js", centers: np.ndarray | None = None,
                repeats: int = 200, smoothing: float = 1e-3,
                rng: np.random.Generator | int | None = 0,
                bank: np.ndarray | None = None) -> np.ndarray:
    """Null samples of the self-divergence of one command at ``n`` samples.

    ``p`` is one command's (D, n_bins) per-dimension distribution. Each of ``repeats``
    draws is ``sum_d metric(p1_d, p2_d)`` for two independent ``n``-sample empirical
    distributions ``p1``, ``p2`` of ``p`` (dimensions drawn independently from their
    shared-prefix conditionals). Returns (repeats,) values; their mean is the expected floor.
    """
    a, b = empirical_bank(p, n, repeats, rng) if bank is None else bank
    return _summed(metric, a, b, centers, smoothing)


class _Row:
    """A test result that is one DataFrame row."""

    def to_dict(self) -> dict:
        """A flat dict (for DataFrame rows)."""
        return asdict(self)


@dataclass
class DivergenceTest(_Row):
    """An exact divergence with its sampling-noise floor, power and p-value at ``n``.

    Attributes:
        metric: the metric (summed over action dimensions).
        value: the exact divergence ``sum_d metric(p_d, q_d)``.
        floor_mean / floor_q: mean and ``1 - alpha`` quantile of the pair's pooled
            self-divergence null (same command, two fresh ``n``-sample batches).
        sampled_mean: mean plug-in divergence between an ``n``-sample batch of each command
            (what an ``n``-sample experiment would measure: ``value`` plus sampling bias).
        power: share of those between-command draws above ``floor_q``: the probability that
            an ``n``-sample experiment tells the two commands apart at level ``alpha``.
        p_value: ``(1 + #null >= median between-command draw) / (1 + #null)``: the p-value a
            typical ``n``-sample experiment would report.
        aliased: ``p_value > alpha`` (equivalently ``power < 0.5``): within the floor.
        n: samples per command the floor assumes.
    """

    metric: str
    value: float
    floor_mean: float
    floor_q: float
    sampled_mean: float
    power: float
    p_value: float
    aliased: bool
    n: int

def token_divergence_test(p: np.ndarray, q: np.ndarray, *, n: int = 256, metric: str = "js",
                          centers: np.ndarray | None = None, alpha: float = 0.05,
                          repeats: int = 200, smoothing: float = 1e-3,
                          rng: np.random.Generator | int | None = 0,
                          banks: tuple[np.ndarray, np.ndarray] | None = None,
                          null: np.ndarray | None = None) -> DivergenceTest:
    """Exact ``sum_d metric(p_d, q_d)`` for two (D, n_bins) shared-prefix distributions,
    tested against the pooled self-divergence floors of ``p`` and ``q`` at ``n`` samples.

    The exact value itself has no noise, and the plug-in divergence of ``n``-sample
    histograms is biased upwards, so the exact value is not compared with the null directly:
    the between-command plug-in divergence at ``n`` is simulated too (``repeats`` draws) and
    ranked in the null. ``banks`` may pass both commands' :func:`empirical_bank` and
    ``null`` their concatenated :func:`token_floor` values, so that a table of pairs
    simulates each command once.
    """
    p, q = _check_pq(p, q)
    if banks is None:
        rng = np.random.default_rng(rng)
        banks = (empirical_bank(p, n, repeats, rng), empirical_bank(q, n, repeats, rng))
    bp, bq = banks
    if null is None:
        null = np.concatenate([token_floor(p, n, metric=metric, centers=centers,
                                           smoothing=smoothing, bank=bp),
                               token_floor(q, n, metric=metric, centers=centers,
                                           smoothing=smoothing, bank=bq)])
    # KL is smoothed exactly as its floor is, so value and null are on the same scale.
    value = float(_summed(metric, p, q, centers, smoothing))
    # Batch 0 of p against batch 1 of q: independent draws, as in a real experiment.
    alt = _summed(metric, bp[0], bq[1], centers, smoothing)
    q_hi = float(np.quantile(null, 1.0 - alpha))
    p_value = float((1 + np.sum(null >= np.median(alt))) / (1 + null.size))
    return DivergenceTest(metric=metric, value=value, floor_mean=float(null.mean()),
                          floor_q=q_hi, sampled_mean=float(alt.mean()),
                          power=float(np.mean(alt > q_hi)), p_value=p_value,
                          aliased=bool(p_value > alpha), n=n)


def bootstrap_ci(values: np.ndarray, *, level: float = 0.95, repeats: int = 2000,
                 rng: np.random.Generator | int | None = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values`` (e.g. over observations)."""
    values = np.asarray(values, dtype=np.float64).ravel()
    if values.size == 1:
        return float(values[0]), float(values[0])
    rng = np.random.default_rng(rng)
    means = rng.choice(values, size=(repeats, values.size), replace=True).mean(1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


# ---- continuous, from samples ------------------------------------------------------------


def _flat(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return x.reshape(len(x), -1)


def median_bandwidth(x: np.ndarray, y: np.ndarray) -> float:
    """Median heuristic: the median pairwise Euclidean distance of the pooled samples."""
    z = np.concatenate([_flat(x), _flat(y)])
    d2 = ((z[:, None, :] - z[None, :, :]) ** 2).sum(-1)
    med = float(np.sqrt(np.median(d2[np.triu_indices(len(z), k=1)])))
    return med if med > 0 else 1.0


def mmd2_unbiased(x: np.ndarray, y: np.ndarray, bandwidth: float | None = None) -> float:
    """Unbiased MMD² (Gretton et al. 2012, eq. 3) with the RBF kernel
    ``exp(-|a-b|² / (2 h²))``; ``h`` defaults to the median heuristic. Can be negative."""
    x, y = _flat(x), _flat(y)
    m, n = len(x), len(y)
    if m < 2 or n < 2:
        raise ValueError("unbiased MMD needs at least 2 samples per side")
    h = bandwidth if bandwidth is not None else median_bandwidth(x, y)

    def k(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.exp(-((a[:, None, :] - b[None, :, :]) ** 2).sum(-1) / (2 * h * h))

    kxx, kyy, kxy = k(x, x), k(y, y), k(x, y)
    # Drop the diagonals of the within-sample terms: that is what makes it unbiased.
    return float((kxx.sum() - np.trace(kxx)) / (m * (m - 1))
                 + (kyy.sum() - np.trace(kyy)) / (n * (n - 1)) - 2 * kxy.mean())


def energy_distance(x: np.ndarray, y: np.ndarray) -> float:
    """Energy distance ``2E|X-Y| - E|X-X'| - E|Y-Y'|`` (``dcor.energy_distance``)."""
    import dcor

    return float(dcor.energy_distance(_flat(x), _flat(y)))


def sliced_wasserstein(x: np.ndarray, y: np.ndarray, n_projections: int = 128,
                       seed: int = 0) -> float:
    """Sliced 2-Wasserstein distance (POT's ``sliced_wasserstein_distance``, ``p=2``),
    seeded so that repeated calls agree."""
    import ot

    return float(ot.sliced_wasserstein_distance(_flat(x), _flat(y), n_projections=n_projections,
                                                p=2, seed=seed))


CONTINUOUS_METRICS: dict[str, Callable[[np.ndarray, np.ndarray], float]] = {
    "mmd2": mmd2_unbiased,
    "energy": energy_distance,
    "sliced_w2": sliced_wasserstein,
}


def permutation_test(x: np.ndarray, y: np.ndarray, stat: Callable[[np.ndarray, np.ndarray],
                                                                   float],
                     *, paired: bool = False, permutations: int = 200,
                     rng: np.random.Generator | int | None = 0) -> tuple[float, float]:
    """``(statistic, p_value)`` of ``stat(x, y)`` under label permutations.

    ``paired=True`` (samples generated under common random numbers, row ``i`` of both from
    the same noise) swaps within pairs, which keeps the pairing the null must respect;
    otherwise the pooled samples are shuffled.
    """
    x, y = np.asarray(x), np.asarray(y)
    rng = np.random.default_rng(rng)
    observed = stat(x, y)
    if paired and len(x) != len(y):
        raise ValueError("paired permutations need equal sample counts")
    hits = 0
    pooled = np.concatenate([x, y])
    for _ in range(permutations):
        if paired:
            swap = rng.random(len(x)) < 0.5
            sel = swap.reshape((-1,) + (1,) * (x.ndim - 1))
            a, b = np.where(sel, y, x), np.where(sel, x, y)
        else:
            idx = rng.permutation(len(pooled))
            a, b = pooled[idx[: len(x)]], pooled[idx[len(x):]]
        hits += stat(a, b) >= observed
    return float(observed), float((1 + hits) / (1 + permutations))


@dataclass
class ContinuousTest(_Row):
    """A sample-based divergence between two commands with its floor and p-value.

    Attributes:
        metric: ``mmd2``, ``energy`` or ``sliced_w2``.
        value: the statistic between the two commands (common random numbers).
        floor: the same statistic between the first command under two fresh noise batches.
        p_value: permutation p-value of ``value``.
        aliased: ``p_value >= alpha`` or ``value <= floor``.
        n: samples per command.
    """

    metric: str
    value: float
    floor: float
    p_value: float
    aliased: bool
    n: int

def continuous_divergence_test(x: np.ndarray, y: np.ndarray, x_fresh: np.ndarray, *,
                               metric: str = "mmd2", paired: bool = True, alpha: float = 0.05,
                               permutations: int = 200,
                               rng: np.random.Generator | int | None = 0) -> ContinuousTest:
    """Divergence of samples ``x`` (command A) and ``y`` (command B, same noise when
    ``paired``) with the floor ``metric(x, x_fresh)`` (A under fresh noise)."""
    if metric not in CONTINUOUS_METRICS:
        raise ValueError(f"unknown metric {metric!r}; choose one of "
                         f"{', '.join(CONTINUOUS_METRICS)}")
    stat = CONTINUOUS_METRICS[metric]
    value, p_value = permutation_test(x, y, stat, paired=paired, permutations=permutations,
                                      rng=rng)
    floor = stat(np.asarray(x), np.asarray(x_fresh))
    return ContinuousTest(metric=metric, value=value, floor=float(floor), p_value=p_value,
                          aliased=bool(p_value >= alpha or value <= floor), n=len(x))
