"""Prompt evolution over training: length, dimension frequencies and success per task by
optimizer step, and whether each moves with the step.

The unit is the candidate (one command the policy wrote for one episode); its success is
the mean over its rollouts. Steps are binned into at most ``max_points`` equal-width bins
(labelled by their first step) so a long run still reads as a curve. The trend test is a
Spearman rank correlation between the step and the per-candidate value (ties are fine),
with a least-squares slope for the size of the change.
"""

from __future__ import annotations

import numpy as np

from diagnostics.dimensions import DIMENSIONS, LENGTH_COLUMNS

TREND_METRICS: tuple[str, ...] = (*LENGTH_COLUMNS, *DIMENSIONS, "success", "reward")


def step_bins(steps, max_points: int = 25) -> np.ndarray:
    """Each step's bin label: the step itself when there are at most ``max_points`` distinct
    steps, else the first step of its equal-width bin."""
    steps = np.asarray(steps, int)
    uniq = np.unique(steps)
    if len(uniq) <= max_points:
        return steps
    edges = np.linspace(uniq.min(), uniq.max() + 1, max_points + 1)
    idx = np.clip(np.searchsorted(edges, steps, side="right") - 1, 0, max_points - 1)
    return np.ceil(edges[idx]).astype(int)


class PromptEvolution:
    """Per-step summaries of the policy's commands (scikit-learn-style estimator).

    Args:
        max_points: most step bins (see :func:`step_bins`).
        alpha: level of the trend test.
        min_rho: smallest |Spearman rho| called a trend (with p < alpha).
        rewrites_only: ignore candidates identical to the raw instruction (fallbacks).

    Attributes (after :meth:`fit`):
        table_: one row per step bin: ``candidates``, mean ``words`` / ``tokens``, the
            share of every dimension, candidate ``success`` and ``reward``, and
            ``baseline_success`` (the raw instruction on the same episodes).
        tasks_: one row per (step bin, task, role): ``success``, ``rollouts``.
        trends_: one row per metric: ``rho``, ``p``, ``slope`` (per step), ``first``,
            ``last`` (means of the first / last bin), ``direction``
            (``increasing`` / ``decreasing`` / ``flat``).
        long_: the per-candidate data with its ``bin`` (for figures with CIs).
    """

    def __init__(self, max_points: int = 25, alpha: float = 0.05, min_rho: float = 0.1,
                 rewrites_only: bool = False) -> None:
        self.max_points = max_points
        self.alpha = alpha
        self.min_rho = min_rho
        self.rewrites_only = rewrites_only

    def fit(self, table, tags=None) -> PromptEvolution:
        """``table``: :func:`diagnostics.logs.candidates` output (both roles); ``tags``:
        the tag frame of its rows (default: the dimension columns already in ``table``)."""
        import pandas as pd
        from scipy import stats

        df = table.copy()
        if tags is not None:
            df = df.drop(columns=[c for c in tags.columns if c in df.columns]).join(tags)
        df["bin"] = step_bins(df["step"], self.max_points)
        cand = df[df["role"] == "candidate"]
        if self.rewrites_only:
            cand = cand[cand["is_rewrite"]]
        if cand.empty:
            raise ValueError("no candidate commands to track")
        base = df[df["role"] == "baseline"]
        self.long_ = cand.reset_index(drop=True)
        agg = {"candidates": ("command", "size"), "words": ("words", "mean"),
               "tokens": ("tokens", "mean"), "success": ("success", "mean"),
               "reward": ("reward", "mean")}
        agg.update({d: (d, "mean") for d in DIMENSIONS})
        table_ = cand.assign(**{d: cand[d].astype(float) for d in DIMENSIONS}).groupby(
            "bin").agg(**agg)
        if not base.empty:
            table_["baseline_success"] = base.groupby("bin")["success"].mean()
        else:
            table_["baseline_success"] = np.nan
        self.table_ = table_.reset_index().rename(columns={"bin": "step"})
        both = df if not self.rewrites_only else pd.concat([cand, base])
        tasks = both.assign(succ=both["success"] * both["rollouts"]).groupby(
            ["bin", "task", "role"]).agg(successes=("succ", "sum"), rollouts=("rollouts",
                                                                             "sum"))
        tasks["success"] = tasks["successes"] / tasks["rollouts"]
        self.tasks_ = tasks.reset_index().rename(columns={"bin": "step"})
        rows = []
        first_bin, last_bin = cand["bin"].min(), cand["bin"].max()
        x = cand["step"].to_numpy(float)
        for m in TREND_METRICS:
            y = cand[m].astype(float).to_numpy()
            ok = ~np.isnan(y)
            if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
                rho, p, slope = np.nan, np.nan, 0.0
            else:
                res = stats.spearmanr(x[ok], y[ok])
                rho, p = float(res.statistic), float(res.pvalue)
                slope = float(np.polyfit(x[ok], y[ok], 1)[0])
            direction = "flat"
            if not np.isnan(rho) and p < self.alpha and abs(rho) >= self.min_rho:
                direction = "increasing" if rho > 0 else "decreasing"
            rows.append({"metric": m, "rho": rho, "p": p, "slope": slope,
                         "first": float(np.nanmean(y[(cand["bin"] == first_bin).to_numpy()])),
                         "last": float(np.nanmean(y[(cand["bin"] == last_bin).to_numpy()])),
                         "direction": direction, "n": int(ok.sum())})
        self.trends_ = pd.DataFrame(rows)
        return self

    def trend(self, metric: str) -> str:
        """``increasing`` / ``decreasing`` / ``flat`` for one metric."""
        row = self.trends_[self.trends_["metric"] == metric]
        if row.empty:
            raise KeyError(f"unknown metric {metric!r}; choose from {', '.join(TREND_METRICS)}")
        return str(row["direction"].iloc[0])
