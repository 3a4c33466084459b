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
                cmap="Greys", vmin=0, vmax=1, cbar=False)
    axes[1].set_title("aliased (within the floor)")
    fig.tight_layout()
    return fig


def divergence_vs_floor(pairs: pd.DataFrame, reference: int = 0):
    """Divergence of each command from the reference, by family, against the floor."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    ref = pairs[pairs["i"] == reference].copy()
    ref["family"] = ref["family_j"]
    order = [f for f in FAMILY_ORDER if f in set(ref["family"])]
    fig, ax = plt.subplots(figsize=(7, 4))
    sns.stripplot(data=ref, x="family", y="value", hue="kind_j", order=order, ax=ax, size=7,
                  jitter=0.25)
    floor = float(ref["floor_q"].mean())
    ax.axhline(floor, color="crimson", ls="--",
               label=f"floor (1-alpha quantile, N={int(ref['n'].iloc[0])})")
    ax.axhline(float(ref["floor"].mean()), color="crimson", ls=":", label="floor (mean)")
    ax.set_yscale("symlog", linthresh=max(1e-4, floor / 100))
    ax.set(ylabel=f"{ref['metric'].iloc[0]} vs the oracle command (nats)", xlabel="")
    ax.legend(fontsize=7, bbox_to_anchor=(1.02, 1), loc="upper left")
    ax.set_title("divergence from the reference command vs the self-divergence floor")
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
    fig.tight_layout()
    return fig


def success_figure(vs: pd.DataFrame):
    """Divergence vs outcome difference (|success_i - success_j|) over command pairs."""
    import matplotlib.pyplot as plt
    import seaborn as sns

    fig, ax = plt.subplots(figsize=(6, 4))
    d = vs.assign(pair=np.where(vs["aliased"], "aliased", "distinct"))
    sns.stripplot(data=d, x="outcome_diff", y="value", hue="pair", ax=ax, jitter=0.2,
                  dodge=True)
    ax.set_yscale("symlog", linthresh=max(1e-4, float(vs["floor_q"].mean()) / 100))
    ax.set(xlabel="|success_i - success_j|", ylabel=f"{vs['metric'].iloc[0]} (nats)",
           title="does low divergence predict equal success?")
    fig.tight_layout()
    return fig
