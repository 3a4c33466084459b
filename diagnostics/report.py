"""Seaborn figures and markdown tables of the rewrite diagnostics (shared by
``diagnostics.run`` and ``notebooks/rewrites_report.ipynb``).

Every figure function takes the DataFrames of the analysis modules and returns a
matplotlib ``Figure``; callers save or display it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from diagnostics.dimensions import ATTRIBUTE_DIMENSIONS, DIMENSION_LABELS, DIMENSIONS

# Baseline outcomes in grounder.rollout.FAILURE_MODES order, success last.
OUTCOME_COLOURS: dict[str, str] = {"wrong_target": "tab:red", "wrong_object": "tab:orange",
                                   "grasp_failed": "tab:brown", "timed_out": "tab:grey",
                                   "success": "tab:green"}


def _short(text: str, width: int = 48) -> str:
    text = str(text)
    return text if len(text) <= width else text[: width - 1] + "…"


# ---- markdown ------------------------------------------------------------------------------
def _cell(v: Any, digits: int) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        return f"{v:.{digits}f}"
    return str(v).replace("|", "\\|").replace("\n", " ")


def to_markdown(df: pd.DataFrame, digits: int = 3, max_rows: int | None = None) -> str:
    """A GitHub markdown table (no extra dependency), floats to ``digits`` places."""
    shown = df if max_rows is None else df.head(max_rows)
    cols = [str(c) for c in shown.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for row in shown.itertuples(index=False):
        lines.append("| " + " | ".join(_cell(v, digits) for v in row) + " |")
    if max_rows is not None and len(df) > max_rows:
        lines.append(f"\n({len(df) - max_rows} more rows in the CSV)")
    return "\n".join(lines) + "\n"


# ---- figures -------------------------------------------------------------------------------
def dimensions_figure(summary: pd.DataFrame):
    """Left: share of commands using each dimension, raw instructions vs learned rewrites.
    Right: success of rewrites with vs without each dimension."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), sharey=True)
    order = [DIMENSION_LABELS[d] for d in DIMENSIONS]
    sns.barplot(data=summary, y="label", x="share", hue="commands", order=order, ax=axes[0],
                orient="h")
    axes[0].set(xlim=(0, 1.02), xlabel="share of commands", ylabel="",
                title="grounding dimensions used")
    axes[0].legend(fontsize=8, loc="lower right")
    rw = summary[summary["commands"] == "rewrites"].melt(
        id_vars=["label"], value_vars=["success_with", "success_without"], var_name="",
        value_name="success")
    rw[""] = rw[""].map({"success_with": "with", "success_without": "without"})
    sns.barplot(data=rw, y="label", x="success", hue="", order=order, ax=axes[1], orient="h",
                palette=["tab:green", "tab:grey"])
    axes[1].set(xlim=(0, 1.02), xlabel="rollout success of rewrites", ylabel="",
                title="success with / without the dimension")
    axes[1].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    return fig


def clusters_figure(points: np.ndarray, labels: np.ndarray, clusters: pd.DataFrame,
                    embedder: str = ""):
    """Left: the clustered commands in a 2-D PCA projection. Right: rollout success per
    cluster (Wilson 95% CI), labelled by the cluster's dominant dimensions."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8), width_ratios=[1, 1.3])
    pts = pd.DataFrame({"pc1": points[:, 0], "pc2": points[:, 1],
                        "cluster": [str(c) for c in labels]})
    hue_order = [str(c) for c in sorted(set(labels))]
    sns.scatterplot(data=pts, x="pc1", y="pc2", hue="cluster", hue_order=hue_order,
                    ax=axes[0], s=28, alpha=0.75, linewidth=0)
    axes[0].set(title=f"rewrites ({embedder} + tags, PCA)", xlabel="PC 1", ylabel="PC 2")
    axes[0].legend(fontsize=7, title="cluster", title_fontsize=8, loc="best")
    c = clusters.copy()
    c["name"] = [f"{k} (n={n}): {_short(d, 44)}"
                 for k, n, d in zip(c["cluster"], c["size"], c["dominant"])]
    sns.barplot(data=c, y="name", x="success", ax=axes[1], color="tab:blue", orient="h")
    err = np.vstack([c["success"] - c["success_lo"], c["success_hi"] - c["success"]])
    axes[1].errorbar(c["success"], np.arange(len(c)), xerr=np.nan_to_num(err), fmt="none",
                     ecolor="black", capsize=3, lw=1)
    axes[1].set(xlim=(0, 1.02), xlabel="rollout success", ylabel="",
                title="success per cluster (dominant dimensions)")
    fig.tight_layout()
    return fig


def cluster_dimensions_figure(clusters: pd.DataFrame):
    """Heatmap: share of each dimension in each cluster."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    mat = clusters.set_index("cluster")[[f"share_{d}" for d in DIMENSIONS]]
    mat.columns = [DIMENSION_LABELS[d] for d in DIMENSIONS]
    fig, ax = plt.subplots(figsize=(10, 0.45 * len(mat) + 2.2))
    sns.heatmap(mat, ax=ax, vmin=0, vmax=1, cmap="Blues", annot=True, fmt=".2f",
                annot_kws={"fontsize": 7}, cbar_kws={"label": "share of the cluster"})
    ax.set(xlabel="", ylabel="cluster", title="grounding dimensions per cluster")
    ax.tick_params(axis="x", rotation=40)
    plt.setp(ax.get_xticklabels(), ha="right")
    fig.tight_layout()
    return fig


def length_figure(long: pd.DataFrame, trends: pd.DataFrame | None = None, seed: int = 0):
    """Command length (words, VLA tokens) against the step, mean with a bootstrap 95% CI."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    d = long.melt(id_vars=["bin"], value_vars=["words", "tokens"], var_name="unit",
                  value_name="length")
    d = d[d["length"] >= 0]
    fig, ax = plt.subplots(figsize=(7, 4))
    sns.lineplot(data=d, x="bin", y="length", hue="unit", marker="o", ax=ax,
                 errorbar=("ci", 95), seed=seed)
    title = "command length over training"
    if trends is not None:
        t = trends.set_index("metric")
        title += f" (words: {t.loc['words', 'direction']}, rho={t.loc['words', 'rho']:.2f})"
    ax.set(xlabel="optimizer step", ylabel="length", title=title)
    fig.tight_layout()
    return fig


def dimension_evolution_figure(table: pd.DataFrame, dims=ATTRIBUTE_DIMENSIONS + (
        "object_name_replaced", "target_name_replaced")):
    """Share of candidates using each dimension against the step."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    d = table.melt(id_vars=["step"], value_vars=list(dims), var_name="dimension",
                   value_name="share")
    d["dimension"] = d["dimension"].map(DIMENSION_LABELS)
    fig, ax = plt.subplots(figsize=(8.5, 4.2))
    sns.lineplot(data=d, x="step", y="share", hue="dimension", marker="o", ax=ax)
    ax.set(ylim=(-0.02, 1.02), xlabel="optimizer step", ylabel="share of candidates",
           title="grounding dimensions over training")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    return fig


def task_success_figure(tasks: pd.DataFrame, col_wrap: int = 5):
    """Rollout success against the step, one panel per task: the candidates (solid) and
    the raw instruction on the same episodes (dashed)."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    names = sorted(tasks["task"].unique())
    cols = min(col_wrap, max(len(names), 1))
    rows = max(1, math.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.7 * rows + 0.4),
                             sharex=True, sharey=True, squeeze=False)
    for ax, task in zip(axes.flat, names):
        sub = tasks[tasks["task"] == task]
        sns.lineplot(data=sub, x="step", y="success", style="role", hue="role",
                     hue_order=["candidate", "baseline"], style_order=["candidate", "baseline"],
                     palette=["tab:blue", "tab:grey"], marker="o", ax=ax, legend=ax is axes.flat[0])
        ax.set(title=task, ylim=(-0.03, 1.03), xlabel="optimizer step", ylabel="rollout success")
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    if names and axes.flat[0].get_legend() is not None:
        axes.flat[0].legend(fontsize=7, loc="upper left")
    fig.suptitle("success per task (baseline = raw instruction on the same episodes)")
    fig.tight_layout()
    return fig


def taxonomy_figure(counts: pd.DataFrame, lifts: pd.DataFrame):
    """Left: the raw instruction's outcome per task (episodes). Right: dimension lift
    (share among successful minus failed rewrites) per baseline failure type."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.4), width_ratios=[1, 1.6])
    if len(counts):
        wide = counts.pivot_table(index="task", columns="outcome", values="episodes",
                                  fill_value=0)
        order = [o for o in OUTCOME_COLOURS if o in wide.columns]
        wide = wide[order + [o for o in wide.columns if o not in order]]
        wide.plot(kind="barh", stacked=True, ax=axes[0], width=0.8,
                  color=[OUTCOME_COLOURS.get(o, "tab:purple") for o in wide.columns])
        axes[0].legend(fontsize=7, title="raw instruction", title_fontsize=8)
    axes[0].set(xlabel="episodes", ylabel="", title="baseline outcome per task")
    pooled = lifts[lifts["task"] == "(all)"] if len(lifts) else lifts
    if len(pooled):
        mat = pooled.pivot_table(index="failure_type", columns="dimension", values="lift")
        mat = mat.reindex([o for o in OUTCOME_COLOURS if o in mat.index])
        mat = mat.reindex(columns=[d for d in DIMENSIONS if d in mat.columns])
        mat.columns = [DIMENSION_LABELS[d] for d in mat.columns]
        lim = max(0.05, float(np.nanmax(np.abs(mat.to_numpy()))))
        sns.heatmap(mat, ax=axes[1], cmap="RdBu_r", center=0, vmin=-lim, vmax=lim,
                    annot=True, fmt=".2f", annot_kws={"fontsize": 7},
                    cbar_kws={"label": "share among successful - failed rewrites"})
        axes[1].tick_params(axis="x", rotation=40)
        plt.setp(axes[1].get_xticklabels(), ha="right")
    else:
        axes[1].text(0.5, 0.5, "no failed baseline episode with rewrites", ha="center",
                     va="center", transform=axes[1].transAxes)
    axes[1].set(xlabel="", ylabel="baseline failure",
                title="which rewrite dimensions helped, by failure type")
    fig.tight_layout()
    return fig
