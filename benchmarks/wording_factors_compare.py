"""Several ``benchmarks/wording_factors.py`` runs side by side, one label per run.

    python benchmarks/wording_factors_compare.py --run shipped=data/wf_shipped \\
        --run wide=data/wf_wide --out benchmarks/results/phrasing_wide

Each ``--run LABEL=DIR`` reads ``DIR/wording_factors.csv`` (or ``.csv.gz``), one row per
episode, cell and policy; its policies are renamed ``LABEL`` (``LABEL/POLICY`` when the
run holds several). Every run must cover the same episodes and cells, so the columns
compare the same scenes and wordings. Writes ``compare.csv`` (per label: the three
corner cells and each part's held-out effect, as ``wording_factors.py`` computes them),
``compare.md`` and ``compare.png``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from grounder.args import exit_with_error, parse_config, repeated
from grounder.results import labelled_run, save_csvs

PROG = "python benchmarks/wording_factors_compare.py"
KEY = ["task", "eval_seed", "episode", "template", "noun", "term"]


@dataclass
class Config:
    """Arguments of ``python benchmarks/wording_factors_compare.py`` (``--run`` repeats)."""

    run: list[str] = repeated("a wording_factors.py output folder and its label; repeatable",
                              "LABEL=DIR")
    out: str = field(metadata={"help": "folder of compare.csv / .md / .png"})


def read_run(spec: str) -> pd.DataFrame:
    """The per-command rows of one ``LABEL=DIR`` run, its policies renamed by the label.

    Raises:
        ValueError: one line (no ``=``, or no wording_factors.csv in DIR).
    """
    label, path = labelled_run(spec, "wording_factors.csv")
    df = pd.read_csv(path)
    several = df.policy.nunique() > 1
    df["policy"] = [f"{label}/{p}" if several else label for p in df.policy]
    return df


def compare(runs: list[pd.DataFrame]) -> pd.DataFrame:
    """Per label: the corner cells (every part from one split) and each part's held-out
    effect (``wording_factors.effects``), in points.

    Raises:
        ValueError: one line, when the runs do not cover the same episodes and cells.
    """
    from wording_factors import PARTS, SPLITS, effects  # beside this script

    keys = [set(map(tuple, g[KEY].itertuples(index=False)))
            for r in runs for _, g in r.groupby("policy")]
    if any(k != keys[0] for k in keys[1:]):
        raise ValueError("the runs cover other episodes or cells; rerun them with the same "
                         "--tasks, --seeds and --episodes")
    df = pd.concat(runs, ignore_index=True)
    summary = df.groupby(["policy", *PARTS, "task"]).names_target.mean().reset_index()
    eff = effects(summary).set_index(["policy", "part"]).heldout_minus_train.unstack()
    corner = summary[summary[list(PARTS)].nunique(axis=1).eq(1)]
    corner = corner.groupby(["policy", "template"]).names_target.mean().unstack()
    out = pd.concat([corner[list(SPLITS)].add_prefix("all_"),
                     eff[list(PARTS)].add_prefix("effect_")], axis=1)
    out = (100 * out).round(1)
    order = list(dict.fromkeys(df.policy))
    return out.reindex(order).rename_axis("label").reset_index()


def plot(table: pd.DataFrame, path: Path) -> None:
    """Left: the share naming the target in each corner cell; right: each part's effect."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    long = table.melt(id_vars="label", var_name="measure", value_name="points")
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.8))
    for ax, prefix, title in ((axes[0], "all_", "every part from one split (% naming the "
                               "target)"), (axes[1], "effect_", "held-out part minus train "
                               "part (points)")):
        part = long[long.measure.str.startswith(prefix)].copy()
        part["measure"] = part.measure.str.removeprefix(prefix)
        sns.barplot(data=part, x="measure", y="points", hue="label", ax=ax)
        ax.set(title=title, xlabel="", ylabel="")
        ax.legend(loc="upper center" if prefix == "all_" else "lower left", ncol=3,
                  fontsize=8)
    axes[0].set_ylim(0, 115)  # room for the legend above the bars
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2, nothing written)."""
    a = parse_config(Config, argv, PROG, __doc__)
    try:
        table = compare([read_run(r) for r in a.run])
    except ValueError as err:
        exit_with_error(PROG, str(err))
    out = save_csvs(a.out, {"compare.csv": table})
    (out / "compare.md").write_text(table.to_markdown(index=False) + "\n")
    plot(table, out / "compare.png")
    print(table.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
