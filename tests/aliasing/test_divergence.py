"""Closed forms, identities and estimator properties of :mod:`aliasing.divergence`."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from aliasing import divergence as dv

CENTERS = np.linspace(-1, 1, 9)


def _rand_dist(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    p = rng.gamma(0.5, size=shape)
    return p / p.sum(-1, keepdims=True)


def test_zero_for_identical_distributions():
    rng = np.random.default_rng(0)
    p = _rand_dist(rng, (7, 9))
    for name, value in dv.token_divergences(p, p, CENTERS).items():
        np.testing.assert_allclose(value, 0.0, atol=1e-12, err_msg=name)
    assert dv.joint_kl(p, p) == pytest.approx(0.0, abs=1e-12)
    x = rng.normal(size=(50, 3))
    assert dv.energy_distance(x, x) == pytest.approx(0.0, abs=1e-12)
    assert dv.sliced_wasserstein(x, x) == pytest.approx(0.0, abs=1e-12)


def test_symmetric_where_defined_and_kl_is_not():
    rng = np.random.default_rng(1)
    p, q = _rand_dist(rng, (7, 9)), _rand_dist(rng, (7, 9))
    for f in (dv.js, dv.tv, lambda a, b: dv.w1(a, b, CENTERS)):
        np.testing.assert_allclose(f(p, q), f(q, p), rtol=1e-12)
    assert not np.allclose(dv.kl(p, q), dv.kl(q, p))
    x, y = rng.normal(size=(40, 2)), rng.normal(1.0, size=(30, 2))
    assert dv.mmd2_unbiased(x, y) == pytest.approx(dv.mmd2_unbiased(y, x))
    assert dv.energy_distance(x, y) == pytest.approx(dv.energy_distance(y, x))
    assert dv.sliced_wasserstein(x, y, seed=3) == pytest.approx(
        dv.sliced_wasserstein(y, x, seed=3), rel=1e-9)


def test_categorical_closed_forms():
    p, q = np.array([0.5, 0.5, 0.0]), np.array([0.25, 0.25, 0.5])
    assert dv.kl(p, q) == pytest.approx(math.log(2))
    assert dv.tv(p, q) == pytest.approx(0.5)
    # Disjoint supports: JS = log 2, TV = 1; point masses: W1 = distance of the centres.
    a, b = np.eye(9)[1], np.eye(9)[7]
    assert dv.js(a, b) == pytest.approx(math.log(2))
    assert dv.tv(a, b) == pytest.approx(1.0)
    assert dv.w1(a, b, CENTERS) == pytest.approx(CENTERS[7] - CENTERS[1])
    # W1 is ordinal: a nearer wrong bin costs less; JS/TV cannot tell.
    near = np.eye(9)[2]
    assert dv.w1(a, near, CENTERS) < dv.w1(a, b, CENTERS)
    assert dv.js(a, near) == pytest.approx(dv.js(a, b))


def test_discretised_gaussian_kl_matches_closed_form():
    grid = np.linspace(-8, 8, 4001)
    mu, s = 0.7, 1.3

    def gauss(m: float, sd: float) -> np.ndarray:
        w = norm.pdf(grid, m, sd)
        return w / w.sum()

    expected = math.log(1.0 / s) + (s**2 + mu**2) / 2.0 - 0.5  # KL(N(mu,s²) || N(0,1))
    assert dv.kl(gauss(mu, s), gauss(0, 1)) == pytest.approx(expected, rel=1e-4)
    assert dv.w1(gauss(mu, 1), gauss(0, 1), grid) == pytest.approx(mu, rel=1e-3)


def test_joint_kl_chain_rule_with_sampled_prefixes():
    # Two autoregressive dims over 3 bins: p(a0) p(a1 | a0) vs q(a0) q(a1 | a0).
    rng = np.random.default_rng(2)
    p0, q0 = _rand_dist(rng, (3,)), _rand_dist(rng, (3,))
    p1, q1 = _rand_dist(rng, (3, 3)), _rand_dist(rng, (3, 3))
    pj, qj = p0[:, None] * p1, q0[:, None] * q1
    exact = float((pj * np.log(pj / qj)).sum())
    # Teacher-forced conditionals for every prefix a0, weighted by p(a0): exact chain rule.
    pc = np.stack([np.stack([p0, p1[a]]) for a in range(3)])
    qc = np.stack([np.stack([q0, q1[a]]) for a in range(3)])
    assert float(p0 @ dv.joint_kl(pc, qc)) == pytest.approx(exact, rel=1e-10)
    # Prefixes sampled from p: an unbiased Monte-Carlo estimate.
    draws = rng.choice(3, size=20000, p=p0)
    assert float(dv.joint_kl(pc[draws], qc[draws]).mean()) == pytest.approx(exact, rel=0.05)


def test_energy_distance_and_sliced_wasserstein_gaussian_closed_forms():
    rng = np.random.default_rng(3)
    mu, n = 1.0, 4000
    x, y = rng.normal(0, 1, (n, 1)), rng.normal(mu, 1, (n, 1))
    # 2E|X-Y| - E|X-X'| - E|Y-Y'| with X-Y ~ N(-mu, 2), X-X' ~ N(0, 2).
    s = math.sqrt(2)
    e_abs = s * math.sqrt(2 / math.pi) * math.exp(-mu**2 / 4) + mu * (1 - 2 * norm.cdf(-mu / s))
    expected = 2 * e_abs - 2 * (s * math.sqrt(2 / math.pi))
    assert dv.energy_distance(x, y) == pytest.approx(expected, abs=0.03)
    # In 1-D every projection is +-1, so sliced W2 = W2 = |mu| for equal variances.
    assert dv.sliced_wasserstein(x, y) == pytest.approx(mu, abs=0.05)


def test_mmd_gaussian_closed_form_with_fixed_bandwidth():
    rng = np.random.default_rng(4)
    mu, h, n = 1.0, 1.0, 1500
    x, y = rng.normal(0, 1, (n, 1)), rng.normal(mu, 1, (n, 1))
    c = h / math.sqrt(h * h + 2)  # E k(X, Y) for unit variances: c * exp(-d² / (2(h²+2)))
    expected = 2 * c * (1 - math.exp(-mu**2 / (2 * (h * h + 2))))
    assert dv.mmd2_unbiased(x, y, bandwidth=h) == pytest.approx(expected, abs=0.01)


def test_mmd_unbiased_under_the_null():
    rng = np.random.default_rng(5)
    vals = np.array([dv.mmd2_unbiased(rng.normal(size=(15, 2)), rng.normal(size=(15, 2)))
                     for _ in range(400)])
    se = vals.std(ddof=1) / math.sqrt(len(vals))
    assert abs(vals.mean()) < 3 * se
    assert (vals < 0).any(), "an unbiased estimator must go negative under the null"


def test_token_floor_shrinks_with_n_and_test_decisions():
    rng = np.random.default_rng(6)
    p = _rand_dist(rng, (7, 9))
    small = dv.token_floor(p, 16, repeats=300, rng=0).mean()
    large = dv.token_floor(p, 1024, repeats=300, rng=0).mean()
    assert large < small / 10
    same = dv.token_divergence_test(p, p, n=64)
    assert same.value == 0.0 and same.aliased and same.p_value > 0.05
    other = np.roll(p, 4, axis=-1)
    far = dv.token_divergence_test(p, other, n=64)
    assert not far.aliased and far.power > 0.9 and far.value > far.floor_q
    for metric in dv.TOKEN_METRICS:
        t = dv.token_divergence_test(p, other, n=64, metric=metric, centers=CENTERS, repeats=50)
        assert np.isfinite(t.value) and np.isfinite(t.floor_mean), metric


def test_permutation_test_paired_and_unpaired():
    rng = np.random.default_rng(7)
    z = rng.normal(size=(40, 2))
    _, p_null = dv.permutation_test(z, z + 0.01 * rng.normal(size=z.shape),
                                    dv.energy_distance, paired=True, permutations=99)
    _, p_alt = dv.permutation_test(z, z + 2.0, dv.energy_distance, paired=True, permutations=99)
    _, p_alt_u = dv.permutation_test(z, rng.normal(2.0, size=(30, 2)), dv.mmd2_unbiased,
                                     permutations=99)
    assert p_null > 0.05 and p_alt <= 0.02 and p_alt_u <= 0.02
    t = dv.continuous_divergence_test(z, z + 2.0, rng.normal(size=(40, 2)), metric="mmd2",
                                      permutations=50)
    assert not t.aliased and t.value > t.floor


def test_bootstrap_interval_covers_the_mean():
    v = np.random.default_rng(8).normal(3.0, 1.0, 50)
    lo, hi = dv.bootstrap_ci(v)
    assert lo < v.mean() < hi and lo > 2.0 and hi < 4.0


def test_bad_shapes_and_metrics():
    with pytest.raises(ValueError, match="same shape"):
        dv.js(np.ones(3) / 3, np.ones(4) / 4)
    with pytest.raises(ValueError, match="unknown metric"):
        dv.token_divergence_test(np.ones((1, 3)) / 3, np.ones((1, 3)) / 3, metric="nope")
