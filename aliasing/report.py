"""Seaborn figures of an aliasing measurement (shared by ``aliasing.run`` and the notebook).

Every function takes the DataFrames of :mod:`aliasing.measure` and returns a matplotlib
``Figure``; callers save or display it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from aliasing.measure import matrix

FAMILY_ORDER = ("shallow", "grounding", "grounder")


def _short(text: str, width: int = 38) -> str:
    return text if len(text) <= width else text[: width - 1] + "…"


def heatmaps(pairs: pd.DataFrame):
    """Left: the decision divergence matrix (log colour scale); right: aliased pairs."""
    import matplotlib.pyplot as plt
    import seaborn as sns
    from matplotlib.colors import LogNorm

    vals = matrix(pairs, "value").astype(float)
    labels = [f"{k:>2} {_short(t)}" for k, t in enumerate(vals.index)]
    flags = matrix(pairs, "aliased").astype(bool).astype(float)
    n = len(vals)
    fig, axes = plt.subplots(1, 2, figsize=(6 + 0.55 * n, 0.38 * n + 2.5))
    off = vals.to_numpy()[~np.eye(n, dtype=bool)]
    lo = max(float(off[off > 0].min()) if (off > 0).any() else 1e-6, 1e-6)
    sns.heatmap(vals.clip(lower=lo), ax=axes[0], norm=LogNorm(vmin=lo, vmax=max(lo * 10,
                                                                                off.max())),
                xticklabels=list(range(n)), yticklabels=labels, cmap="viridis",
                cbar_kws={"label": f"mean {pairs['metric'].iloc[0]} over frames (nats)"})
    axes[0].set_title("divergence between commands")
    sns.heatmap(flags, ax=axes[1], xticklabels=list(range(n)), yticklabels=False,
                cmap=["#f4f4f4", "#3b6ea5"], vmin=0, vmax=1, cbar=False, linewidths=0.3,
                linecolor="white")
    axes[1].set_title("aliased (blue: within the floor at every frame)")
    fig.tight_layout()
    return fig


def divergence_vs_floor(pairs: pd.DataFrame, reference: int = 0):
    """Each command against the reference, by family. Left: the exact divergence (mean over
    frames). Right: the N-sample divergence between the two commands relative to the
    same-command floor (its ``1 - alpha`` quantile), at the most telling frame; above 1 the
    two commands are told apart at N samples."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    ref = pairs[pairs["i"] == reference].copy()
    ref["family"] = ref["family_j"]
    order = [f for f in FAMILY_ORDER if f in set(ref["family"])]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    floor_eps = max(float(ref["value"][ref["value"] > 0].min()) if (ref["value"] > 0).any()
                    else 1e-8, 1e-8)
    sns.stripplot(data=ref.assign(value=ref["value"].clip(lower=floor_eps)), x="family",
                  y="value", hue="kind_j", order=order, ax=axes[0], size=7, jitter=0.25,
                  legend=False)
    axes[0].set(yscale="log", xlabel="", title="exact divergence from the oracle command",
                ylabel=f"mean {ref['metric'].iloc[0]} over frames (nats)")
    sns.stripplot(data=ref, x="family", y="floor_ratio_max", hue="kind_j", order=order,
                  ax=axes[1], size=7, jitter=0.25)
    axes[1].axhline(1.0, color="crimson", ls="--",
                    label=f"floor (1-alpha quantile, N={int(ref['n'].iloc[0])})")
    axes[1].set(yscale="log", xlabel="", ylabel="N-sample divergence / floor (max over frames)",
                title="told apart at N samples? (> 1: yes)")
    axes[1].legend(fontsize=7, bbox_to_anchor=(1.02, 1), loc="upper left")
    fig.tight_layout()
    return fig


def rates_figure(rates: pd.DataFrame):
    """Aliasing rate (share aliased with the reference) per family and per edit kind."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), width_ratios=[1, 2.5])
    fam = rates[rates["level"] == "family"]
    sns.barplot(data=fam, x="family", y="rate_vs_base", ax=axes[0], color="tab:blue")
    axes[0].set(ylim=(0, 1.05), ylabel="aliased with the oracle command", xlabel="",
                title="per family")
    kind = rates[rates["level"] == "kind"]
    sns.barplot(data=kind, x="kind", y="rate_vs_base", hue="family", ax=axes[1], dodge=False)
    axes[1].set(ylim=(0, 1.05), ylabel="", xlabel="", title="per edit")
    axes[1].tick_params(axis="x", rotation=40)
    axes[1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    return fig


def success_figure(vs: pd.DataFrame):
    """N-sample divergence relative to the floor vs outcome difference over command pairs."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    fig, ax = plt.subplots(figsize=(6, 4))
    d = vs.assign(pair=np.where(vs["aliased"], "aliased", "distinct"))
    sns.stripplot(data=d, x="outcome_diff", y="floor_ratio_max", hue="pair", ax=ax,
                  jitter=0.2, dodge=True, hue_order=["aliased", "distinct"])
    ax.axhline(1.0, color="crimson", ls="--", lw=1)
    ax.set(yscale="log", xlabel="|success_i - success_j|",
           ylabel="N-sample divergence / floor (max over frames)",
           title="does low divergence predict equal success?")
    fig.tight_layout()
    return fig
