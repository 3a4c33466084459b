"""TextGrad and GEPA against the raw instruction and the oracle command at one episode budget.

    python benchmarks/language_baselines.py --tasks vl_think --budget-episodes 1024 \\
        --reflection-lm embedded --eval-seeds 0,1,2 --eval-episodes 64 --workers 2

For each method, ``grounder.baselines.optimize`` optimises the commands on train-split
episodes with ``--budget-episodes`` rollouts (every rollout requested counts, cache hits
included — set it to the number of rollouts the GRPO run requested, which is how GRPO's
budget is counted); then one evaluator run (``grounder.evaluate``, test split, evaluation
seed ``s`` = episode seeds ``10000*s + i``) rolls out ``raw``, ``oracle`` and the
methods' commands on the same episodes. Everything intermediate goes to ``--run-dir``
(commands, histories, rollout logs, the evaluator's tables); the summary goes to
``--out``:

- ``language_baselines.csv``: one row per (task incl. ``average``, policy): test success %
  mean ± std over evaluation seeds, and for the methods the budget, the episodes used, the
  mean validation success (train split) of the starting and the optimised commands, and
  the proposal counts (unusable = garbage from the reflection LM);
- ``language_baselines.png``: left, test success per task and policy; right, best
  validation success (mean over keys) vs episodes used per key, one line per method.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from grounder.args import (
    EpisodeArgs,
    VLAArgs,
    WorkerArgs,
    arg,
    exit_with_error,
    group_values,
    parse_config,
    with_default,
)
from grounder.baselines.optimize import SearchArgs

PROG = "python benchmarks/language_baselines.py"


@dataclass
class Config(SearchArgs, VLAArgs, WorkerArgs):
    """Arguments of ``python benchmarks/language_baselines.py`` (each field is a flag): the
    VLA and the workers of both steps (:mod:`grounder.args`' groups), the search of every
    method (``grounder.baselines.optimize``'s :class:`SearchArgs`), the methods, the
    evaluator's ``--eval-*`` and the folders."""

    methods: str = arg("textgrad,gepa", "comma-separated language-space optimisers "
                       "(textgrad, gepa)")
    # The evaluator's --seeds and --episodes (on the test split), under eval_ names.
    eval_seeds: str = with_default(EpisodeArgs, "seeds", "0,1,2")
    eval_episodes: int = with_default(EpisodeArgs, "episodes", 64)
    run_dir: str = arg("runs/language_baselines", "folder of everything intermediate "
                       "(commands, histories, rollout logs, the evaluator's tables)")
    out: str = arg("benchmarks/results", "folder of language_baselines.csv and .png")


def main(argv: list[str] | None = None) -> int:
    a = parse_config(Config, argv, PROG, __doc__)

    from grounder.baselines.optimize import (
        OptimizeConfig,
        OptimizeInputError,
        mean_curve,
        run_optimization,
    )
    from grounder.baselines.optimize import check_config as check_optimize
    from grounder.evaluate import EvalConfig, EvalInputError, check_config, evaluate

    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    run_dir = Path(a.run_dir)
    cfgs = {m: OptimizeConfig(method=m, out=str(run_dir),
                              **group_values(a, SearchArgs, VLAArgs, WorkerArgs))
            for m in methods}
    try:
        resolved = {m: check_optimize(c) for m, c in cfgs.items()}
    except OptimizeInputError as err:
        exit_with_error(PROG, str(err))
    docs, histories = {}, []
    for m in methods:
        result = run_optimization(cfgs[m], resolved[m])
        docs[m] = result["doc"]
        histories.append(pd.DataFrame(result["history"]))
    ecfg = EvalConfig(tasks=a.tasks, policies=",".join(["raw", "oracle", *methods]),
                      seeds=a.eval_seeds, episodes=a.eval_episodes, split="test",
                      baselines_dir=str(run_dir), out=str(run_dir / "eval"),
                      **group_values(a, VLAArgs, WorkerArgs))
    try:
        eres = evaluate(ecfg, check_config(ecfg))
    except EvalInputError as err:
        exit_with_error(PROG, str(err))

    rows = []
    for family, s in eres["summary"].items():
        for r in s["numeric"].itertuples():
            row = {"family": family, "task": r.task, "policy": r.policy,
                   "test_success_mean": r.mean, "test_success_std": r.std}
            if r.policy in docs:
                d = docs[r.policy]
                keys = [c for c in d["commands"].values()
                        if r.task == "average" or c["task"] == r.task]
                row.update(
                    budget_episodes=d["budget_episodes"],
                    episodes_used=sum(c["episodes_used"] for c in keys),
                    val_success_seed=_mean([c["seed_success"] for c in keys]),
                    val_success_optimised=_mean([c["success"] for c in keys]),
                    proposals=sum(c["proposals"] for c in keys),
                    unusable_proposals=sum(c["garbage_total"] for c in keys),
                    reflection_lm=d["reflection_lm"].get("name"),
                    commands=" | ".join(c["text"] for c in keys) if r.task != "average"
                    else "")
            rows.append(row)
    table = pd.DataFrame(rows)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "language_baselines.csv", index=False)
    with pd.option_context("display.width", 160, "display.max_columns", 12):
        print(table.drop(columns=["commands"], errors="ignore").to_string(index=False))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    per_seed = pd.concat([s["per_seed"] for s in eres["summary"].values()])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 4.2),
                                   gridspec_kw={"width_ratios": [2.2, 1]})
    sns.barplot(data=per_seed, x="task", y=per_seed.columns[-1], hue="policy",
                hue_order=["raw", "oracle", *methods], errorbar="sd", ax=ax1)
    ax1.set(ylabel="test success %", ylim=(0, 100),
            title=f"test split, {a.eval_episodes} episodes x seeds {a.eval_seeds}")
    ax1.tick_params(axis="x", rotation=30)
    for m, h in zip(methods, histories):
        if not h.empty:
            curve = mean_curve(h)
            ax2.step(curve.index, 100 * curve.values, where="post", label=m, lw=2,
                     marker=".")
    ax2.set(xlabel="episodes used per key", ylabel="best validation success % (train split)",
            ylim=(0, 100), title=f"budget {a.budget_episodes} episodes ({a.granularity})")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(out / "language_baselines.png", dpi=120)
    plt.close(fig)
    print(f"wrote {out / 'language_baselines.csv'} and .png; details in {run_dir}")
    return 0


def _mean(xs: list[float]) -> float | None:
    xs = [x for x in xs if x == x]  # drop NaN (a key whose seed could not be scored)
    return sum(xs) / len(xs) if xs else None


if __name__ == "__main__":
    sys.exit(main())
