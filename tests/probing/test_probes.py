"""Probes on synthetic features: an encoded label is found, controls and shuffles are not."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone

from probing.probes import (
    LinearProbe,
    bootstrap_ci,
    control_labels,
    majority_accuracy,
    online_codelength,
    outer_folds,
    paired_diff_ci,
    permutation_null,
    probe_features,
    swap_partners,
    transfer_accuracy,
)

N, D = 150, 32
LABELS = np.array(["left", "center", "right"])


@pytest.fixture(scope="module")
def synthetic():
    rng = np.random.default_rng(0)
    y = LABELS[rng.integers(0, 3, N)]
    types = np.array([f"concept{i}" for i in rng.integers(0, 10, N)])  # independent of y
    X = rng.normal(size=(N, D))
    X[:, :3] += 4.0 * (y[:, None] == LABELS[None])  # y is linearly encoded
    return X, y, types, np.arange(N)


def test_estimator_conventions(synthetic):
    X, y, _, groups = synthetic
    probe = LinearProbe(Cs=(0.1, 1.0), inner_folds=3)
    assert probe.get_params()["Cs"] == (0.1, 1.0)
    assert not hasattr(probe, "C_")
    fitted = probe.fit(X, y, groups)
    assert fitted is probe and probe.C_ in (0.1, 1.0) and set(probe.cv_scores_) == {0.1, 1.0}
    assert list(probe.classes_) == sorted(LABELS)
    assert probe.predict_proba(X).shape == (N, 3)
    assert not hasattr(clone(probe), "C_")
    with pytest.raises(ValueError, match="two classes"):
        LinearProbe().fit(X, np.zeros(N))


def test_encoded_label_near_perfect_and_control_near_chance(synthetic):
    X, y, types, groups = synthetic
    (row,) = probe_features({"enc": X}, y, groups, types, n_splits=5, seed=0, n_boot=200)
    assert row["accuracy"] > 0.95
    assert row["ci_low"] <= row["accuracy"] <= row["ci_high"]
    ctrl = control_labels(types, y, seed=0)
    chance = max(np.mean(ctrl == v) for v in np.unique(ctrl))
    assert row["control_accuracy"] < chance + 0.15
    assert row["selectivity"] > 0.4
    assert row["majority"] < 0.5


def test_shuffled_labels_give_chance(synthetic):
    X, y, types, groups = synthetic
    shuffled = np.random.default_rng(1).permutation(y)
    (row,) = probe_features({"enc": X}, shuffled, groups, types, n_splits=5, mdl=False,
                            n_boot=200)
    assert abs(row["accuracy"] - 1 / 3) < 0.15
    assert row["ci_low"] < 0.45


def test_folds_never_split_an_episode(synthetic):
    X, y, _, _ = synthetic
    groups = np.repeat(np.arange(N // 3), 3)  # three frames per episode
    for train, test in outer_folds(y, groups, 5, 0):
        assert not set(groups[train]) & set(groups[test])
    with pytest.raises(ValueError, match="fewer than the 5 folds"):
        outer_folds(y[:4], np.arange(4), 5, 0)


def test_control_task_is_fixed_per_type(synthetic):
    _, y, types, _ = synthetic
    ctrl = control_labels(types, y, seed=3)
    for t in np.unique(types):
        assert len(set(ctrl[types == t])) == 1
    assert set(ctrl) <= set(y) and len(set(ctrl)) > 1
    np.testing.assert_array_equal(ctrl, control_labels(types, y, seed=3))


def test_mdl_compresses_encoded_better_than_noise(synthetic):
    X, y, _, groups = synthetic
    enc = online_codelength(X, y, groups, C=1.0)
    noise = online_codelength(np.random.default_rng(2).normal(size=X.shape), y, groups, C=1.0)
    assert enc["uniform_bits"] == pytest.approx(N * np.log2(3))
    assert enc["mdl_bits"] < noise["mdl_bits"] and enc["compression"] > 1.5


def test_majority_and_bootstrap():
    y = np.array(["a"] * 30 + ["b"] * 10)
    folds = outer_folds(y, np.arange(40), 4, 0)
    assert majority_accuracy(y, folds) == pytest.approx(0.75)
    correct = np.r_[np.ones(30), np.zeros(10)]
    lo, hi = bootstrap_ci(correct, np.arange(40), n_boot=500)
    assert lo < 0.75 < hi and hi - lo < 0.35


def test_swap_partners_stay_in_the_test_fold_with_another_label(synthetic):
    _, y, _, groups = synthetic
    folds = outer_folds(y, groups, 5, 0)
    partner = swap_partners(y, groups, folds, seed=0)
    assert (partner >= 0).all()
    for _, test in folds:
        assert set(partner[test]) <= set(test)
    assert (y[partner] != y).all() and (groups[partner] != groups).all()
    one = np.array(["a"] * 10 + ["b"])  # a fold with one label has no partner to give
    part = swap_partners(one, np.arange(11), [(np.arange(5), np.arange(5, 10))])
    assert (part[5:10] == -1).all()


def test_prompt_swap_follows_the_side_the_features_come_from():
    # matched rows: the image's and the command's label agree. Swapped rows carry the label
    # of the side the representation reads: the partner's frame (image) or the own command.
    rng = np.random.default_rng(0)
    y = LABELS[rng.integers(0, 3, N)]
    groups = np.arange(N)
    folds = outer_folds(y, groups, 5, 0)
    partner = swap_partners(y, groups, folds, seed=1)

    def feats(label):
        X = rng.normal(size=(N, 8))
        X[:, :3] += 4.0 * (label[:, None] == LABELS[None])
        return X

    for side, swapped_label in (("image", y[partner]), ("command", y)):
        res = transfer_accuracy(feats(y), y, groups, folds, [1.0] * 5, feats(swapped_label),
                                partner, n_boot=100)
        other = "command" if side == "image" else "image"
        assert res["n"] == N
        assert res[f"{side}_accuracy"] > 0.9 and res[f"{other}_accuracy"] < 0.1, (side, res)


def test_permutation_null_sits_at_chance_below_an_encoded_label(synthetic):
    X, y, _, groups = synthetic
    folds = outer_folds(y, groups, 5, 0)
    null = permutation_null(X, y, groups, folds, [1.0] * 5, n_perm=30, seed=0)
    assert null.shape == (30,)
    assert abs(null.mean() - 1 / 3) < 0.08
    assert np.quantile(null, 0.975) < 0.6  # the encoded label's probe is > 0.95


def test_paired_difference_interval():
    a = np.r_[np.ones(18), np.zeros(2)]
    b = np.r_[np.ones(8), np.zeros(12)]
    d, lo, hi = paired_diff_ci(a, b, n_boot=500)
    assert d == pytest.approx(0.5) and lo < 0.5 < hi and lo > 0.2
    d, lo, hi = paired_diff_ci(a, a)
    assert d == lo == hi == 0.0
