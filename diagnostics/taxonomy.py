"""The failure taxonomy (the paper's Table 3) computed from a log.

For every episode (group) the raw instruction's own rollouts — the ``baseline`` rows, or,
where a group has none, candidates whose command *is* the raw instruction — are classified
with :func:`grounder.rollout.failure_mode` (wrong target / wrong object /
grasp failed / timed out). An episode's baseline **failed** when it did not succeed on most
of its rollouts (success rate <= 1/2: an instruction that works one time in two is
unreliable, and the rewrites of its episode show what fixes it); its failure type is the
most common mode among the failed rollouts.

Among the learned rewrites of failed episodes of one type, a dimension **helped** when it
is over-represented among the successful rewrites: its share among rewrites that
succeeded (on at least half their rollouts) minus its share among those that did not;
ties go to the attribute cues. The table
gives, per failure type (all tasks, then per task): how many episodes, an example raw
instruction, the dimension that helped most with its shares, the success of rewrites with
and without it, a one-sided Fisher exact p-value, and an example learned rewrite of that
dimension that succeeded — from the same episode as the example instruction, preferring
late steps (what the policy learned, not what it tried first).
"""

from __future__ import annotations

from collections import Counter
from types import SimpleNamespace

import numpy as np

from diagnostics.dimensions import ATTRIBUTE_DIMENSIONS, DIMENSION_LABELS, DIMENSIONS

ALL_TASKS = "(all)"


def _modes():
    # The classifier and the mode names live with the rollout results; reuse them.
    from grounder.rollout import FAILURE_MODES, failure_mode

    return FAILURE_MODES, failure_mode


def classify_rollouts(frame):
    """The failure mode of every rollout row (None on success), via
    :func:`grounder.rollout.failure_mode`."""
    _, failure_mode = _modes()
    cols = ("success", "on_wrong_target_any", "grasped_wrong_object", "grasped_any")
    return [failure_mode(SimpleNamespace(**dict(zip(cols, vals))))
            for vals in zip(*(frame[c] for c in cols))]


def baseline_outcomes(frame):
    """One row per group with raw-instruction rollouts: ``group``, ``task``, ``step``,
    ``instruction``, ``baseline_rollouts``, ``baseline_success``, ``failed`` (success on
    at most half the rollouts), ``failure_type`` (most common mode among the failures, ties in
    ``FAILURE_MODES`` order; None when not failed), ``modes`` (counts), ``source``
    (``baseline`` rows or ``instruction`` candidates)."""
    import pandas as pd

    failure_modes, _ = _modes()
    raw = frame[frame["role"] == "baseline"]
    source = pd.Series("baseline", index=raw.index)
    have = set(raw["group"])
    # Groups without baseline rows: a candidate that is the raw instruction is the same
    # rollout (the engine's log and fallback-to-instruction candidates).
    extra = frame[(frame["role"] == "candidate") & ~frame["is_rewrite"]
                  & ~frame["group"].isin(have)]
    raw = pd.concat([raw, extra])
    source = pd.concat([source, pd.Series("instruction", index=extra.index)])
    if raw.empty:
        return pd.DataFrame(columns=["group", "task", "family", "step", "episode_id",
                                     "instruction", "baseline_rollouts", "baseline_success",
                                     "failed", "failure_type", "modes", "source"])
    raw = raw.assign(mode=classify_rollouts(raw), source=source)
    rows = []
    order = {m: i for i, m in enumerate(failure_modes)}
    for g, sub in raw.groupby("group", sort=True):
        modes = Counter(m for m in sub["mode"] if m is not None)
        rate = float(sub["success"].mean())
        failed = rate <= 0.5 and bool(modes)
        kind = (min(modes, key=lambda m: (-modes[m], order.get(m, 99))) if failed and modes
                else None)
        first = sub.iloc[0]
        rows.append({"group": int(g), "task": first["task"], "family": first["family"],
                     "step": int(first["step"]), "episode_id": first["episode_id"],
                     "instruction": first["instruction"], "baseline_rollouts": len(sub),
                     "baseline_success": rate, "failed": failed, "failure_type": kind,
                     "modes": dict(modes), "source": first["source"]})
    return pd.DataFrame(rows)


def _fisher_greater(a: int, b: int, c: int, d: int) -> float:
    """One-sided Fisher p that the dimension is more common among successes
    ([[a, b], [c, d]] = [[dim & success, dim & failure], [no dim & success, ...]])."""
    from scipy.stats import fisher_exact

    if a + b == 0 or c + d == 0 or a + c == 0 or b + d == 0:
        return float("nan")
    return float(fisher_exact([[a, b], [c, d]], alternative="greater").pvalue)


def dimension_lift(rewrites, dims=DIMENSIONS):
    """Per dimension, among ``rewrites`` (candidate rows with tags and ``success``):
    ``share_success`` / ``share_failure`` (share of successful / failed rewrites that use
    it), ``lift`` (their difference), ``success_with`` / ``success_without`` (mean
    success of rewrites with / without it), ``p`` (one-sided Fisher), ``n_success``,
    ``n_failure``."""
    import pandas as pd

    ok = (rewrites["success"] >= 0.5).to_numpy()
    rows = []
    for d in dims:
        on = rewrites[d].astype(bool).to_numpy()
        a, b = int((on & ok).sum()), int((on & ~ok).sum())
        c, e = int((~on & ok).sum()), int((~on & ~ok).sum())
        s = rewrites["success"].to_numpy(float)
        rows.append({
            "dimension": d, "label": DIMENSION_LABELS[d],
            "share_success": a / (a + c) if a + c else np.nan,
            "share_failure": b / (b + e) if b + e else np.nan,
            "success_with": float(s[on].mean()) if on.any() else np.nan,
            "success_without": float(s[~on].mean()) if (~on).any() else np.nan,
            "p": _fisher_greater(a, b, c, e), "n_success": a + c, "n_failure": b + e})
    out = pd.DataFrame(rows)
    out["lift"] = out["share_success"].fillna(0) - out["share_failure"].fillna(0)
    return out


def _example(rewrites, outcomes, dim: str | None):
    """(instruction, rewrite, step, success) of the best example: a successful rewrite
    with ``dim``, latest step first, then higher success, then shorter."""
    pool = rewrites[rewrites["success"] >= 0.5]
    if dim is not None:
        pool = pool[pool[dim].astype(bool)]
    if pool.empty:
        pool = rewrites[rewrites["success"] >= 0.5]
    if pool.empty:
        return None
    pool = pool.assign(_len=pool["command"].str.len()).sort_values(
        ["step", "success", "_len"], ascending=[False, False, True])
    best = pool.iloc[0]
    instr = outcomes.set_index("group").loc[best["group"], "instruction"]
    return str(instr), str(best["command"]), int(best["step"]), float(best["success"])


class FailureTaxonomy:
    """Failure type -> raw instruction -> dimension that helped -> learned rewrite.

    Args:
        min_rewrites: rewrites a (type, task) cell needs before a dimension is named.
        exclude: dimensions never named as the helpful one (default: ``target_name_kept``
            and ``object_name_kept``, which say what a rewrite did *not* change).

    Attributes (after :meth:`fit`):
        outcomes_: :func:`baseline_outcomes` of the log.
        table_: one row per (failure type, task), the ``(all)`` task first per type.
        lifts_: :func:`dimension_lift` per (failure type, task) in long form.
    """

    def __init__(self, min_rewrites: int = 2,
                 exclude: tuple[str, ...] = ("target_name_kept", "object_name_kept")) -> None:
        self.min_rewrites = min_rewrites
        self.exclude = exclude

    def fit(self, frame, table) -> FailureTaxonomy:
        """``frame``: the rollout frame (:func:`diagnostics.logs.load_log`); ``table``:
        tagged candidates (:func:`diagnostics.logs.candidates` joined with the tags)."""
        import pandas as pd

        failure_modes, _ = _modes()
        self.outcomes_ = baseline_outcomes(frame)
        failed = self.outcomes_[self.outcomes_["failed"]]
        rewrites = table[(table["role"] == "candidate") & table["is_rewrite"]]
        rows, lifts = [], []
        kinds = [m for m in failure_modes if m in set(failed["failure_type"])]
        for kind in kinds:
            of_kind = failed[failed["failure_type"] == kind]
            cells = [(ALL_TASKS, of_kind)] + [(t, s) for t, s in of_kind.groupby("task")]
            for task, eps in cells:
                rw = rewrites[rewrites["group"].isin(set(eps["group"]))]
                row = {"failure_type": kind, "task": task, "episodes": len(eps),
                       "share_of_failures": len(eps) / max(len(failed if task == ALL_TASKS
                                                               else failed[failed["task"]
                                                                           == task]), 1),
                       "rewrites": len(rw),
                       "rewrite_success": float(rw["success"].mean()) if len(rw) else np.nan,
                       "baseline_success": float(eps["baseline_success"].mean())}
                helped = None
                if len(rw) >= self.min_rewrites:
                    lift = dimension_lift(rw)
                    lift.insert(0, "task", task)
                    lift.insert(0, "failure_type", kind)
                    lifts.append(lift)
                    cand = lift[~lift["dimension"].isin(self.exclude) & (lift["lift"] > 0)
                                & (lift["n_success"] > 0)]
                    if not cand.empty:
                        # Ties go to the attribute cues (colour, position ...), then to
                        # DIMENSIONS order: 'abs. position' says more than 'target renamed'.
                        cand = cand.assign(
                            _lift=-cand["lift"].round(9),
                            _name=~cand["dimension"].isin(ATTRIBUTE_DIMENSIONS),
                            _order=cand["dimension"].map(DIMENSIONS.index))
                        best = cand.sort_values(["_lift", "_name", "_order"]).iloc[0]
                        helped = best["dimension"]
                        row.update({"share_success": best["share_success"],
                                    "share_failure": best["share_failure"],
                                    "lift": best["lift"], "success_with": best["success_with"],
                                    "success_without": best["success_without"],
                                    "p": best["p"]})
                row["helped"] = DIMENSION_LABELS[helped] if helped else "(none)"
                row["helped_dimension"] = helped
                ex = _example(rw, self.outcomes_, helped) if len(rw) else None
                if ex is None:
                    ex = (eps["instruction"].iloc[0], "", -1, np.nan)
                row.update({"raw_instruction": ex[0], "example_rewrite": ex[1],
                            "example_step": ex[2], "example_success": ex[3]})
                rows.append(row)
        cols = ["failure_type", "task", "episodes", "share_of_failures", "raw_instruction",
                "helped", "share_success", "share_failure", "lift", "success_with",
                "success_without", "p", "example_rewrite", "example_step", "example_success",
                "rewrites", "rewrite_success", "baseline_success", "helped_dimension"]
        self.table_ = pd.DataFrame(rows).reindex(columns=cols)
        self.lifts_ = pd.concat(lifts, ignore_index=True) if lifts else pd.DataFrame(
            columns=["failure_type", "task", "dimension", "label", "lift"])
        return self

    def counts(self):
        """Baseline outcomes per task: episodes per failure type (and ``success``)."""
        o = self.outcomes_
        kind = o["failure_type"].where(o["failed"], "success").fillna("failed (no mode)")
        return (o.assign(outcome=kind).groupby(["task", "outcome"]).size()
                .rename("episodes").reset_index())
