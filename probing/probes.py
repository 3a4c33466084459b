"""Linear probes with the controls that make their accuracies mean something.

- :class:`LinearProbe`: standardised multinomial logistic regression (scikit-learn
  estimator conventions); the scaler is fitted inside every fit, so on held-out folds it
  never sees test data; the inverse regularisation ``C`` is chosen by an inner
  group-aware cross-validation.
- :func:`cross_validate_probe`: outer :class:`~sklearn.model_selection.StratifiedGroupKFold`
  by episode (never by frame), out-of-fold predictions for the task and, on the same
  folds and the same per-fold ``C``, for its control task.
- :func:`control_labels`: Hewitt & Liang's control task: each type gets one fixed random
  label drawn from the task's empirical label distribution; **selectivity** = task
  accuracy - control accuracy. ``probing.run`` keys the types on the target's (concept,
  position) (:func:`probing.data.control_types`), which no prompt spells out whole.
- :func:`majority_accuracy`: the majority-class baseline on the same folds.
- :func:`online_codelength`: Voita & Titov's MDL online code (bits) and compression.
- :func:`bootstrap_ci`: percentile intervals, resampling episodes (groups).
- :func:`probe_features`: all of the above for every (layer, position) -> a per-layer table.

Controls that tell the scene from the words (``probing.run`` reports them as rows):

- :func:`swap_partners` + :func:`transfer_accuracy`: **prompt-swap**. Each command is paired
  with the frame of another episode of its test fold whose label differs; the probe trained
  on matched pairs then predicts the image's label (it reads the scene) or the command's
  (it reads the words);
- :func:`permutation_null`: **shuffled labels**, permuted within each training split; the
  null's mean and 95 % band;
- :func:`paired_diff_ci`: a paired bootstrap interval of a difference of rates (closed-loop
  success with and without an edit).
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.dummy import DummyClassifier
from sklearn.linear_model import LogisticRegression
from sklearn.model_selection import GridSearchCV, StratifiedGroupKFold
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

DEFAULT_CS: tuple[float, ...] = (0.001, 0.01, 0.1, 1.0, 10.0)
VOITA_FRACTIONS: tuple[float, ...] = (0.001, 0.002, 0.004, 0.008, 0.016, 0.032, 0.0625,
                                      0.125, 0.25, 0.5, 1.0)
"""Online-code block boundaries as fractions of the data (Voita & Titov 2020)."""


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence the warnings small probing sets trigger by design (classes rarer than the
    folds, lbfgs stopping at ``max_iter`` on separable data), and use one BLAS thread:
    probes are tiny matrices, where a multi-threaded BLAS is ~20x slower on a busy CPU."""
    from sklearn.exceptions import ConvergenceWarning
    from threadpoolctl import threadpool_limits

    with warnings.catch_warnings(), threadpool_limits(1):
        warnings.filterwarnings("ignore", category=UserWarning, module="sklearn")
        warnings.filterwarnings("ignore", category=ConvergenceWarning)
        yield


class LinearProbe(ClassifierMixin, BaseEstimator):
    """Standardised logistic regression whose ``C`` is chosen by inner cross-validation.

    Args:
        Cs: candidate inverse regularisation strengths.
        C: a fixed ``C`` (skips the inner search; used for controls and MDL so that the
            control probe has exactly the task probe's capacity).
        inner_folds: folds of the inner :class:`StratifiedGroupKFold` (by ``groups``).
        max_iter: lbfgs iterations.
        random_state: seed of the inner fold assignment.

    Attributes (after ``fit``):
        classes_: the labels seen in ``fit``.
        C_: the ``C`` used for the final fit.
        pipeline_: the fitted ``StandardScaler -> LogisticRegression`` pipeline.
        cv_scores_: ``{C: mean inner accuracy}`` (empty when ``C`` is fixed).
    """

    def __init__(self, Cs: Sequence[float] = DEFAULT_CS, C: float | None = None,
                 inner_folds: int = 3, max_iter: int = 300, random_state: int = 0) -> None:
        self.Cs = Cs
        self.C = C
        self.inner_folds = inner_folds
        self.max_iter = max_iter
        self.random_state = random_state

    def _pipeline(self, C: float):
        return make_pipeline(StandardScaler(),
                             LogisticRegression(C=C, max_iter=self.max_iter))

    def fit(self, X: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None
            ) -> LinearProbe:
        """Choose ``C`` on inner folds (unless fixed), then fit on all of ``X``."""
        X, y = np.asarray(X, dtype=np.float64), np.asarray(y)
        self.classes_ = np.unique(y)
        if len(self.classes_) < 2:
            raise ValueError("a probe needs at least two classes")
        groups = np.arange(len(y)) if groups is None else np.asarray(groups)
        self.cv_scores_: dict[float, float] = {}
        # StratifiedGroupKFold refuses more folds than the largest class has members
        n_inner = min(self.inner_folds, len(np.unique(groups)),
                      int(np.unique(y, return_counts=True)[1].max()))
        if self.C is not None or len(self.Cs) == 1 or n_inner < 2:
            C = float(self.C if self.C is not None else self.Cs[len(self.Cs) // 2])
        else:
            cv = StratifiedGroupKFold(n_splits=n_inner, shuffle=True,
                                      random_state=self.random_state)
            search = GridSearchCV(self._pipeline(1.0),
                                  {"logisticregression__C": list(self.Cs)}, cv=cv,
                                  error_score=np.nan, refit=False)
            with _quiet():
                search.fit(X, y, groups=groups)
            scores = np.nan_to_num(search.cv_results_["mean_test_score"], nan=-1.0)
            self.cv_scores_ = {float(c): float(s) for c, s in zip(self.Cs, scores)}
            # ties go to the strongest regularisation (the simplest probe)
            C = float(self.Cs[int(np.argmax(scores))])
        self.C_ = C
        with _quiet():
            self.pipeline_ = self._pipeline(C).fit(X, y)
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Class probabilities, columns in ``classes_`` order."""
        return self.pipeline_.predict_proba(np.asarray(X, dtype=np.float64))

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Most probable class."""
        return self.pipeline_.predict(np.asarray(X, dtype=np.float64))


def control_labels(types: Sequence[Any], y: Sequence[Any], seed: int = 0) -> np.ndarray:
    """Hewitt & Liang's control task: one fixed random label per type.

    Each distinct value of ``types`` (the target concept) is mapped to a label drawn from
    the empirical distribution of ``y``; a probe can only solve the control by memorising
    the type -> label map, so ``accuracy - control accuracy`` (selectivity) credits what the
    representation encodes about the task rather than the probe's capacity to memorise.
    """
    types, y = np.asarray(types), np.asarray(y)
    values, counts = np.unique(y, return_counts=True)
    uniq = np.unique(types)
    rng = np.random.default_rng(seed)
    for _ in range(100):  # a map onto a single class would be a one-class task
        drawn = rng.choice(values, size=len(uniq), p=counts / counts.sum())
        if len(np.unique(drawn)) > 1 or len(uniq) < 2:
            break
    mapping = dict(zip(uniq.tolist(), drawn.tolist()))
    return np.array([mapping[t] for t in types.tolist()])


def outer_folds(y: np.ndarray, groups: np.ndarray, n_splits: int = 5, seed: int = 0
                ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Outer ``StratifiedGroupKFold`` train/test indices (no group on both sides).

    Raises:
        ValueError: fewer groups than folds.
    """
    n_groups = len(np.unique(groups))
    if n_groups < n_splits:
        raise ValueError(f"{n_groups} episodes is fewer than the {n_splits} folds")
    if np.unique(y, return_counts=True)[1].max() < n_splits:
        raise ValueError(f"no class has {n_splits} examples: too few for {n_splits} folds")
    cv = StratifiedGroupKFold(n_splits=n_splits, shuffle=True, random_state=seed)
    with _quiet():
        return list(cv.split(np.zeros(len(y)), y, groups))


def cross_validate_probe(X: np.ndarray, y: np.ndarray, groups: np.ndarray,
                         folds: list[tuple[np.ndarray, np.ndarray]], *,
                         probe: LinearProbe | None = None,
                         control_y: np.ndarray | None = None) -> dict[str, Any]:
    """Out-of-fold predictions of the probe (and of its control on the same folds).

    Returns:
        ``{"pred": (N,), "correct": bool (N,), "C": [per-fold C], "control_pred",
        "control_correct"}`` (control entries only with ``control_y``).
    """
    probe = probe if probe is not None else LinearProbe()
    y = np.asarray(y)
    pred = np.empty(len(y), dtype=y.dtype)
    cpred = np.empty(len(y), dtype=control_y.dtype) if control_y is not None else None
    Cs = []
    for train, test in folds:
        est = clone(probe).fit(X[train], y[train], groups[train])
        pred[test] = est.predict(X[test])
        Cs.append(est.C_)
        if control_y is not None:
            if len(np.unique(control_y[train])) < 2:
                cpred[test] = control_y[train][0]
                continue
            # same capacity as the task probe of this fold (Hewitt & Liang)
            ctrl = clone(probe).set_params(C=est.C_).fit(X[train], control_y[train])
            cpred[test] = ctrl.predict(X[test])
    out: dict[str, Any] = {"pred": pred, "correct": pred == y, "C": Cs}
    if control_y is not None:
        out["control_pred"] = cpred
        out["control_correct"] = cpred == control_y
    return out


def majority_accuracy(y: np.ndarray, folds: list[tuple[np.ndarray, np.ndarray]]) -> float:
    """Accuracy of predicting each training fold's majority class on its test fold."""
    y = np.asarray(y)
    hits = 0
    for train, test in folds:
        dummy = DummyClassifier(strategy="most_frequent").fit(np.zeros((len(train), 1)),
                                                              y[train])
        hits += int((dummy.predict(np.zeros((len(test), 1))) == y[test]).sum())
    return hits / len(y)


def bootstrap_ci(correct: np.ndarray, groups: np.ndarray, n_boot: int = 1000,
                 level: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of an accuracy, resampling whole episodes."""
    correct = np.asarray(correct, dtype=np.float64)
    uniq, inv = np.unique(np.asarray(groups), return_inverse=True)
    hits = np.bincount(inv, weights=correct, minlength=len(uniq))
    sizes = np.bincount(inv, minlength=len(uniq)).astype(np.float64)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(uniq), size=(n_boot, len(uniq)))
    accs = hits[idx].sum(1) / sizes[idx].sum(1)
    a = (1 - level) / 2
    return float(np.quantile(accs, a)), float(np.quantile(accs, 1 - a))


def online_codelength(X: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None, *,
                      C: float = 1.0, fractions: Sequence[float] = VOITA_FRACTIONS,
                      min_first: int = 2, seed: int = 0, smoothing: float = 1e-3
                      ) -> dict[str, float]:
    """Voita & Titov's online (prequential) code length of ``y`` given ``X``.

    Examples are put in a random order of episodes; the first block is sent with the
    uniform code, every later block with a probe trained on all earlier blocks. A probe
    that has not seen a class yet gives it ``smoothing / K`` of the mass (mixture with the
    uniform code), so every label has a finite code length.

    Returns:
        ``{"mdl_bits", "uniform_bits", "compression"}`` (compression = uniform / MDL).
    """
    X, y = np.asarray(X, dtype=np.float64), np.asarray(y)
    n = len(y)
    groups = np.arange(n) if groups is None else np.asarray(groups)
    rng = np.random.default_rng(seed)
    uniq = np.unique(groups)
    rank = dict(zip(rng.permutation(uniq).tolist(), range(len(uniq))))
    order = np.argsort([rank[g] for g in groups.tolist()], kind="stable")
    X, y = X[order], y[order]
    classes = np.unique(y)
    k = len(classes)
    col = {c: i for i, c in enumerate(classes.tolist())}
    cuts = sorted({min(n, max(min_first, int(round(f * n)))) for f in fractions} | {n})
    bits = cuts[0] * np.log2(k)
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        seen = np.unique(y[:lo])
        p = np.zeros((hi - lo, k))
        if len(seen) == 1:
            p[:, col[seen[0]]] = 1.0
        else:
            est = LinearProbe(C=C).fit(X[:lo], y[:lo])
            p[:, [col[c] for c in est.classes_.tolist()]] = est.predict_proba(X[lo:hi])
        p = (1 - smoothing) * p + smoothing / k
        bits += float(-np.log2(p[np.arange(hi - lo), [col[c] for c in y[lo:hi].tolist()]]).sum())
    uniform = n * np.log2(k)
    return {"mdl_bits": float(bits), "uniform_bits": float(uniform),
            "compression": float(uniform / bits) if bits > 0 else float("inf")}


def probe_features(features: Mapping[Any, np.ndarray], y: np.ndarray, groups: np.ndarray,
                   types: np.ndarray | None = None, *, n_splits: int = 5, seed: int = 0,
                   probe: LinearProbe | None = None, mdl: bool = True, n_boot: int = 1000,
                   progress: Any = None) -> list[dict[str, Any]]:
    """Probe every feature set on the same outer folds.

    Args:
        features: ``{key: (N, d)}``; ``key`` is usually ``(layer, position)``.
        y: labels (N,); ``groups`` episode ids (N,); ``types`` the control task's concept
            types (N,) (default: ``y`` itself).

    Returns:
        One dict per key: ``key, n, accuracy, ci_low, ci_high, control_accuracy,
        selectivity, majority, C, fold_C`` (each outer fold's ``C``, for
        :func:`transfer_accuracy` and :func:`permutation_null`) ``, mdl_bits,
        uniform_bits, compression``.
    """
    y, groups = np.asarray(y), np.asarray(groups)
    types = y if types is None else np.asarray(types)
    folds = outer_folds(y, groups, n_splits, seed)
    ctrl_y = control_labels(types, y, seed)
    majority = majority_accuracy(y, folds)
    rows = []
    for key, X in features.items():
        res = cross_validate_probe(X, y, groups, folds, probe=probe, control_y=ctrl_y)
        acc = float(res["correct"].mean())
        lo, hi = bootstrap_ci(res["correct"], groups, n_boot=n_boot, seed=seed)
        cacc = float(res["control_correct"].mean())
        row: dict[str, Any] = {"key": key, "n": len(y), "accuracy": acc, "ci_low": lo,
                               "ci_high": hi, "control_accuracy": cacc,
                               "selectivity": acc - cacc, "majority": majority,
                               "C": float(np.median(res["C"])), "fold_C": list(res["C"])}
        if mdl:
            row.update(online_codelength(X, y, groups, C=row["C"], seed=seed))
        rows.append(row)
        if progress is not None:
            progress.update(1)
    return rows


# ---- controls that tell the scene from the words --------------------------------------------
def swap_partners(y: np.ndarray, groups: np.ndarray,
                  folds: list[tuple[np.ndarray, np.ndarray]], seed: int = 0,
                  steps: np.ndarray | None = None) -> np.ndarray:
    """For every row, the row whose frame its command is paired with in the prompt-swap
    control: another episode of the same **test fold** (so a probe trained on the other
    folds has seen neither) whose label differs, at the same frame step where one exists.

    Returns:
        int array (N,): the partner row, or -1 where the fold has no row with another label.
    """
    y, groups = np.asarray(y), np.asarray(groups)
    steps = np.zeros(len(y), int) if steps is None else np.asarray(steps)
    rng = np.random.default_rng(seed)
    partner = np.full(len(y), -1, dtype=np.int64)
    for _, test in folds:
        for i in test:
            ok = test[(y[test] != y[i]) & (groups[test] != groups[i])]
            same = ok[steps[ok] == steps[i]]
            pool = same if len(same) else ok
            if len(pool):
                partner[i] = int(rng.choice(pool))
    return partner


def transfer_accuracy(X: np.ndarray, y: np.ndarray, groups: np.ndarray,
                      folds: list[tuple[np.ndarray, np.ndarray]], Cs: Sequence[float],
                      X_swapped: np.ndarray, partner: np.ndarray, *,
                      n_boot: int = 1000, seed: int = 0,
                      probe: LinearProbe | None = None) -> dict[str, Any]:
    """The prompt-swap control: probes trained on matched (frame, command) rows of the
    training folds (``C`` fixed to the task probe's per fold, ``Cs``) predict the swapped
    rows of the test fold (``X_swapped[i]``: row ``i``'s command on row ``partner[i]``'s
    frame).

    Returns:
        ``{"image_accuracy", "image_ci", "command_accuracy", "command_ci", "n"}``: how
        often the prediction is the image's label (``y[partner]``) and the command's
        (``y``), over the rows with a partner, with bootstrap intervals over episodes.
    """
    probe = probe if probe is not None else LinearProbe()
    y, groups, partner = np.asarray(y), np.asarray(groups), np.asarray(partner)
    pred = np.empty(len(y), dtype=y.dtype)
    for (train, test), C in zip(folds, Cs):
        est = clone(probe).set_params(C=C).fit(X[train], y[train], groups[train])
        pred[test] = est.predict(X_swapped[test])
    valid = partner >= 0
    img = pred[valid] == y[partner[valid]]
    cmd = pred[valid] == y[valid]
    g = groups[valid]
    return {"image_accuracy": float(img.mean()) if len(img) else float("nan"),
            "image_ci": bootstrap_ci(img, g, n_boot=n_boot, seed=seed) if len(img) else
            (float("nan"), float("nan")),
            "command_accuracy": float(cmd.mean()) if len(cmd) else float("nan"),
            "command_ci": bootstrap_ci(cmd, g, n_boot=n_boot, seed=seed) if len(cmd) else
            (float("nan"), float("nan")),
            "n": int(valid.sum())}


def permutation_null(X: np.ndarray, y: np.ndarray, groups: np.ndarray,
                     folds: list[tuple[np.ndarray, np.ndarray]], Cs: Sequence[float], *,
                     n_perm: int = 100, seed: int = 0,
                     probe: LinearProbe | None = None) -> np.ndarray:
    """The shuffled-labels control: accuracies (on the true held-out labels) of probes
    trained on labels permuted within each training split, ``C`` fixed to the task probe's
    per fold (``Cs``) so the null has the task probe's capacity.

    Returns:
        float array (n_perm,): the permutation null; its mean and 2.5 / 97.5 % quantiles
        are the band a probe reading nothing falls in.
    """
    probe = probe if probe is not None else LinearProbe()
    y = np.asarray(y)
    rng = np.random.default_rng(seed)
    accs = np.empty(n_perm)
    for k in range(n_perm):
        hits = 0
        for (train, test), C in zip(folds, Cs):
            y_perm = y[train][rng.permutation(len(train))]
            if len(np.unique(y_perm)) < 2:
                hits += int((y[test] == y_perm[0]).sum())
                continue
            est = clone(probe).set_params(C=C).fit(X[train], y_perm)
            hits += int((est.predict(X[test]) == y[test]).sum())
        accs[k] = hits / len(y)
    return accs


def paired_diff_ci(a: Sequence[float], b: Sequence[float], n_boot: int = 2000,
                   level: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """``mean(a) - mean(b)`` with a percentile bootstrap interval that resamples the pairs
    (episodes run under both conditions), so episode difficulty cancels.

    Returns:
        ``(difference, low, high)``.
    """
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    if not len(d):
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    boots = d[rng.integers(0, len(d), size=(n_boot, len(d)))].mean(1)
    q = (1 - level) / 2
    return float(d.mean()), float(np.quantile(boots, q)), float(np.quantile(boots, 1 - q))
