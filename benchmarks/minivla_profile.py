"""The language-following profile of a VLA and the MiniVLA v2 figures it must reach.

    python benchmarks/minivla_profile.py --seeds 0,1,2 --episodes 30 --workers 2
    python benchmarks/minivla_profile.py --checkpoint minivla-v1 --out benchmarks/results/minivla_profile_v1
    python benchmarks/minivla_profile.py --from-eval benchmarks/results/minivla_profile_v1  # no rerun

Runs the evaluator (``grounder.evaluate.run``) on the held-out test split with the profile
policies ``raw, truth:colour, truth:shape, truth:place, oracle`` (VL-Think from
``grasped``, RL4VLA from ``pick``, greedy VLA actions), then checks the figures:

- VL-Think average: truth:colour >= 65, truth:shape >= 55 (over the tasks where shape
  singles out the target), truth:place >= 65, oracle >= 80, raw <= 30;
- RL4VLA average: oracle >= 50 and raw at least 20 points below oracle (the test split's
  objects are the held-out ones).

Writes the evaluator's outputs (tables, ``heatmap_{family}.png``) under ``--out`` plus
``figures.csv`` / ``figures.md`` (value, target, pass per figure).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from grounder.args import (
    EpisodeArgs,
    VLAArgs,
    WorkerArgs,
    arg,
    group_values,
    parse_config,
    with_default,
)

PROG = "python benchmarks/minivla_profile.py"
PROFILE = "raw,truth:colour,truth:shape,truth:place,oracle"
# (family, policy, comparison, threshold); "raw_gap" is oracle - raw.
FIGURES: tuple[tuple[str, str, str, float], ...] = (
    ("vl_think", "truth:colour", ">=", 65.0),
    ("vl_think", "truth:shape", ">=", 55.0),
    ("vl_think", "truth:place", ">=", 65.0),
    ("vl_think", "oracle", ">=", 80.0),
    ("vl_think", "raw", "<=", 30.0),
    ("rl4vla", "oracle", ">=", 50.0),
    ("rl4vla", "raw_gap", ">=", 20.0),
)


@dataclass
class Config(VLAArgs, EpisodeArgs, WorkerArgs):
    """Arguments of ``python benchmarks/minivla_profile.py`` (each field is a flag; all
    but ``--from-eval`` are the evaluator's own, ``grounder.evaluate``: its VLA, episode
    and worker groups, :mod:`grounder.args`, and its policies and output folder)."""

    tasks: str = with_default(EpisodeArgs, "tasks", "vl_think,rl4vla")
    episodes: int = with_default(EpisodeArgs, "episodes", 30)
    policies: str = arg(PROFILE, "comma-separated policies evaluated")
    out: str = arg("benchmarks/results/minivla_profile", "folder of the evaluator's outputs "
                   "and figures.csv / figures.md")
    from_eval: str | None = arg(None, "recompute the figures from this folder's episodes.csv "
                                "(no rollouts)")


def figures(summary: dict) -> pd.DataFrame:
    """One row per figure: the measured average (mean ± std over seeds), its target and
    whether it is reached; figures of a family or policy that did not run are left out."""
    rows = []
    for family, policy, op, target in FIGURES:
        if family not in summary:
            continue
        num = summary[family]["numeric"].query("task == 'average'").set_index("policy")
        if policy == "raw_gap":
            if not {"raw", "oracle"} <= set(num.index):
                continue
            value, std = num.loc["oracle", "mean"] - num.loc["raw", "mean"], float("nan")
        elif policy in num.index:
            value, std = num.loc[policy, "mean"], num.loc[policy, "std"]
        else:
            continue
        ok = value >= target if op == ">=" else value <= target
        rows.append({"family": family, "figure": policy, "value": round(float(value), 1),
                     "std": round(float(std), 1), "target": f"{op} {target:g}",
                     "reached": bool(ok)})
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    a = parse_config(Config, argv, PROG, __doc__)
    from grounder.evaluate import EvalConfig, check_config, run, summarize, write_tables

    if a.from_eval:  # the evaluator's tables and figures again, from its episodes
        out = Path(a.from_eval)
        summary = summarize(pd.read_csv(out / "episodes.csv"))
        write_tables(summary, out, "final")
    else:
        cfg = EvalConfig(**group_values(a, VLAArgs, EpisodeArgs, WorkerArgs),
                         policies=a.policies, out=a.out)
        check_config(cfg)
        summary = run(cfg)["summary"]
        out = Path(a.out)
    table = figures(summary)
    table.to_csv(out / "figures.csv", index=False)
    (out / "figures.md").write_text(table.to_markdown(index=False) + "\n")
    for family, s in summary.items():
        print(f"\n== {family} ==\n{s['table'].to_string()}")
    print("\n" + table.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
