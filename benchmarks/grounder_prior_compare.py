"""Several ``benchmarks/grounder_prior.py`` runs side by side, per task, one label per run.

    python benchmarks/grounder_prior_compare.py --run shipped=data/gp_shipped \\
        --run tower140=data/gp_tower140 --out benchmarks/results/grounder_tower_140

Each ``--run LABEL=DIR`` reads ``DIR/grounder_prior.csv`` (one row per command; the
model's rows, not the prior sampler's), or ``grounder_prior.csv.gz`` as the repository's
result folders keep it. Every run must hold the same scenes and samples,
so the columns compare the same episodes. Per label and task (and over all tasks) it
reports the share of commands whose ``<think>`` layout is the scene's
(``layout_ok``), whose target line is the scene's target (``think_target_ok``), whose
target line copies its own listing's place (``target_copies_listing``), that are truthful
as a whole (``truthful``), and whose place word is the target's where they name one and
it is informative (``position_ok``). Writes ``compare.csv``, ``compare.md`` and
``compare.png``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import pandas as pd

from grounder.args import exit_with_error, parse_config, repeated
from grounder.results import labelled_run, save_csvs

PROG = "python benchmarks/grounder_prior_compare.py"
KEY = ["task", "episode", "sample"]
METRICS = ("layout_ok", "think_target_ok", "target_copies_listing", "truthful",
           "position_ok")


@dataclass
class Config:
    """Arguments of ``python benchmarks/grounder_prior_compare.py`` (``--run`` repeats)."""

    run: list[str] = repeated("a grounder_prior.py output folder and its label; repeatable",
                              "LABEL=DIR")
    out: str = field(metadata={"help": "folder of compare.csv / .md / .png"})


def read_run(spec: str) -> pd.DataFrame:
    """The model's per-command rows of one ``LABEL=DIR`` run, labelled.

    Raises:
        ValueError: one line (no ``=``, or no grounder_prior.csv in DIR).
    """
    label, path = labelled_run(spec, "grounder_prior.csv")
    df = pd.read_csv(path)
    return df[df.policy != "sampler"].assign(label=label)


def compare(runs: list[pd.DataFrame]) -> pd.DataFrame:
    """Long table (label, task, metric, value, n): the share of :data:`METRICS` per task and
    over ``all`` tasks, where the metric applies.

    Raises:
        ValueError: one line, when the runs do not hold the same scenes and samples.
    """
    keys = [set(map(tuple, r[KEY].itertuples(index=False))) for r in runs]
    if any(k != keys[0] for k in keys[1:]):
        raise ValueError("the runs hold other scenes or samples; rerun grounder_prior.py "
                         "with the same --tasks, --scenes and --samples")
    df = pd.concat(runs, ignore_index=True)
    # A place word counts where the command uses one and it can be wrong (one plate: no).
    informative = df.position_used.astype(bool) & (df.position_chance < 1)
    df["position_ok"] = df.position_ok.where(informative)
    rows = []
    for task, g in [("all", df), *df.groupby("task")]:
        for label, h in g.groupby("label", sort=False):
            for metric in METRICS:
                known = h[metric].dropna()
                if len(known):
                    rows.append({"label": label, "task": task, "metric": metric,
                                 "value": float(known.astype(float).mean()), "n": len(known)})
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> None:
    a = parse_config(Config, argv, PROG, __doc__)
    try:
        table = compare([read_run(r) for r in a.run])
    except ValueError as err:
        exit_with_error(PROG, str(err))
    import matplotlib

    matplotlib.use("Agg")
    import seaborn as sns

    out = save_csvs(a.out, {"compare.csv": table})
    wide = table.pivot_table(index=["metric", "task"], columns="label", values="value",
                             sort=False)[list(dict.fromkeys(table.label))]
    (out / "compare.md").write_text((100 * wide).round(1).to_markdown() + "\n")
    print((100 * wide).round(1).to_string())
    grid = sns.catplot(data=table[table.metric.isin(["think_target_ok", "position_ok"])],
                       x="task", y="value", hue="label", col="metric", kind="bar",
                       height=3.5, aspect=1.6)
    grid.set_axis_labels("", "share of commands").set(ylim=(0, 1))
    grid.figure.savefig(out / "compare.png", dpi=120)


if __name__ == "__main__":
    main()
