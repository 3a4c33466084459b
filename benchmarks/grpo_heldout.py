"""Held-out success against GRPO training step, from evaluations of its checkpoints.

    python benchmarks/grpo_heldout.py \
        --eval "bf16 base:0=benchmarks/results/grpo_ws7b_lr5e-4" \
        --eval "bf16 base:150=benchmarks/results/grpo_ws7b_lr5e-4" \
        --eval "bf16 base:300=benchmarks/results/grpo_ws7b_lr5e-4_300/eval_24" \
        --eval "float32 (shipped):0=benchmarks/results/eval_vl_think" \
        --eval "float32 (shipped):300=benchmarks/results/eval_vl_think"

Each ``--eval LABEL:STEP=DIR`` is one point: the ``episodes.csv`` that
``python -m grounder.evaluate`` wrote in ``DIR``, read as policy ``prior`` at step 0
(the warm start, before GRPO) and ``grounder`` at any other step. A point is the
success % averaged over tasks, per evaluation seed; ``raw`` and ``oracle`` in the same
folders are drawn as reference lines. The training curve of ``grpo_report.py`` is
success on the training episodes as they come (noisy: each step is one episode); this
is the held-out view of the same run. Writes ``grpo_heldout.csv`` (one row per point
and seed), ``grpo_heldout_summary.csv`` (mean ± std over seeds) and
``grpo_heldout.png`` under ``--out``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd
import seaborn as sns

from grounder.args import arg, exit_with_error, parse_config, repeated
from grounder.evaluate import summarize

PROG = "python benchmarks/grpo_heldout.py"
ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Config:
    """Arguments of ``python benchmarks/grpo_heldout.py`` (each field is a flag; ``--eval``
    repeats)."""

    eval: list[str] = repeated("an evaluation of the run at STEP (0 = the prior); repeatable",
                               "LABEL:STEP=DIR")
    out: str = arg(str(ROOT / "benchmarks" / "results"), "folder of grpo_heldout.csv, "
                   "grpo_heldout_summary.csv and grpo_heldout.png")


def parse_point(spec: str) -> tuple[str, int, Path]:
    """``LABEL:STEP=DIR`` -> (label, step, dir); ValueError with a one-line reason."""
    head, sep, path = spec.rpartition("=")
    label, colon, step = head.rpartition(":")
    if not sep or not colon or not label or not step.isdigit():
        raise ValueError(f"--eval {spec!r}: expected LABEL:STEP=DIR")
    folder = Path(path)
    if not (folder / "episodes.csv").is_file():
        raise ValueError(f"--eval {spec!r}: no episodes.csv in {folder}")
    return label, int(step), folder


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    a = parse_config(Config, argv, PROG, __doc__)
    try:
        points = [parse_point(s) for s in a.eval]
    except ValueError as err:
        exit_with_error(PROG, str(err))
    rows, refs = [], []
    for label, step, folder in points:
        policy = "prior" if step == 0 else "grounder"
        families = summarize(pd.read_csv(folder / "episodes.csv"))
        found = 0
        for family, s in families.items():
            seeds = s["seed_average"]  # the evaluator's per-seed means over tasks
            run = label if len(families) == 1 else f"{label}, {family}"
            mine = seeds[seeds.policy == policy]
            found += len(mine)
            rows += [{"run": run, "step": step, "policy": policy, "eval_seed": int(r.eval_seed),
                      "success": r.success, "episodes": str(folder)}
                     for r in mine.itertuples()]
            refs.append(seeds[seeds.policy.isin(["raw", "oracle"])])
        if not found:
            exit_with_error(PROG, f"--eval {label}:{step}: no {policy} rows in "
                                  f"{folder / 'episodes.csv'}")
    table = pd.DataFrame(rows).sort_values(["run", "step", "eval_seed"])
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "grpo_heldout.csv", index=False)
    summary = (table.groupby(["run", "step"], sort=False).success.agg(["mean", "std"])
               .round(1).reset_index())
    summary.to_csv(out / "grpo_heldout_summary.csv", index=False)
    print(summary.to_string(index=False))

    fig, ax = plt.subplots(figsize=(6.5, 4))
    sns.lineplot(data=table, x="step", y="success", hue="run", style="run", markers=True,
                 dashes=False, errorbar="sd", ax=ax)
    ref = pd.concat(refs).drop_duplicates()
    if not ref.empty:
        ref = ref.groupby("policy").success.mean()
        for name, value in ref.items():
            ax.axhline(value, color="grey", ls=":", lw=1)
            ax.text(ax.get_xlim()[0], value + 1, f"{name} {value:.1f}", color="grey",
                    fontsize=8)
    ax.set(xlabel="GRPO step (0 = prior)", ylabel="held-out success % (mean over tasks)",
           ylim=(0, 100), title="GRPO on the embedded world: held-out success by step")
    fig.tight_layout()
    fig.savefig(out / "grpo_heldout.png", dpi=120)
    plt.close(fig)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
