"""Linear probes with the controls that make their accuracies mean something.

- :class:`LinearProbe`: standardised multinomial logistic regression (scikit-learn
  estimator conventions); the scaler is fitted inside every fit, so on held-out folds it
  never sees test data; the inverse regularisation ``C`` is chosen by an inner
  group-aware cross-validation.
- :func:`cross_validate_probe`: outer :class:`~sklearn.model_selection.StratifiedGroupKFold`
  by episode (never by frame), out-of-fold predictions for the task and, on the same
  folds and the same per-fold ``C``, for its control task.
- :func:`control_labels`: Hewitt & Liang's control task: each concept type gets one fixed
  random label drawn from the task's empirical label distribution; **selectivity** =
  task accuracy - control accuracy.
- :func:`majority_accuracy`: the majority-class baseline on the same folds.
- :func:`online_codelength`: Voita & Titov's MDL online code (bits) and compression.
- :func:`bootstrap_ci`: percentile intervals, resampling episodes (groups).
- :func:`probe_features`: all of the above for every (layer, position) -> a per-layer table.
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
        selectivity, majority, C, mdl_bits, uniform_bits, compression``.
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
                               "C": float(np.median(res["C"]))}
        if mdl:
            row.update(online_codelength(X, y, groups, C=row["C"], seed=seed))
        rows.append(row)
        if progress is not None:
            progress.update(1)
    return rows
