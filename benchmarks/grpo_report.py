"""Figures of GRPO runs: training curve, wall time per step, rollouts requested vs run.

    python benchmarks/grpo_report.py --run runs/grpo_embedded [--eval runs/eval_grpo]
    python benchmarks/grpo_report.py --run plain=runs/grpo_embedded \
        --run aliasing=runs/grpo_aliasing --prefix grpo_aliasing   # side by side

Reads what ``python -m grounder.train`` wrote under each ``--run`` (``rollouts.jsonl``,
``timings.csv``, ``rollout_accounting.json``; ``label=path`` names a run) and, with
``--eval``, the evaluator's ``table_*.md``; writes under ``--out`` (default
``benchmarks/results``), every file prefixed by ``--prefix`` (default ``grpo``):

- ``grpo_curve.csv`` / ``.png``: per training step, the success rate of the sampled
  commands and of the raw-instruction baseline on the same episodes (rolling mean);
- ``grpo_step_time.csv`` / ``.png``: seconds per step split into generation / rollouts /
  update (mean, median over steps);
- ``grpo_rollouts.csv``: rollouts requested by the groups, shared by a candidate filter,
  simulated (counted from the log; ``--max-step`` cuts every run at one step), candidate
  success;
- ``grpo_position.csv``: candidate success by what the command says about the target's
  position (right / wrong / not named, read by ``prior_commands.grounding_check``), for
  each third of the steps: whether naming the position pays, and whether
  GRPO moves the mix toward it;
- ``grpo_grounding.csv``: candidate success by colour x position (each right / wrong /
  none): which grounding word the VLA acts on;
- ``grpo_think.csv`` (thinking runs): candidate share and success by whether the
  ``<think>`` block's ``target:`` line gives the target's true place (``think_place``:
  right / wrong / none) x whether the command names a place, per third of the steps:
  whether GRPO improves the reading or only how often the reading is used;
- ``grpo_think_errors.csv`` (thinking runs): where the wrong readings went wrong (the
  target's board, the listing, or the copy of the listing's place), per third, with the
  share of groups whose candidates disagree on the place;
- ``grpo_table_*.md``: the evaluator's tables, copied;
- ``grpo_eval_position.csv`` (with ``--eval``): the evaluated commands' success by the
  target position they name (right / wrong / none), per policy: how much of the
  grounder's gain over the prior is naming the place more often, and how often it is
  the right place;
- ``grpo_eval_per_seed.csv`` (with ``--eval``): success per policy and evaluation seed,
  with each policy's difference from the prior on the same seed's episodes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd
import seaborn as sns

from grounder.evaluate import summarize
from grounder.rollout import RolloutLog

ROOT = Path(__file__).resolve().parents[1]


def parse_runs(specs: list[str]) -> dict[str, Path]:
    """``label=path`` or ``path`` (labelled by its folder name) -> {label: path}."""
    runs: dict[str, Path] = {}
    for spec in specs:
        label, _, path = spec.rpartition("=")
        runs[label or Path(path).name] = Path(path)
    return runs


def read_log(log: Path, max_step: int | None = None) -> pd.DataFrame:
    """The run's ``rollouts.jsonl`` as a frame, steps ``<= max_step`` only when given."""
    df = pd.DataFrame(RolloutLog.read(log))
    if df.empty:
        raise SystemExit(f"no records in {log}")
    return df if max_step is None else df[df.step <= max_step]


def rollout_accounting(df: pd.DataFrame) -> dict[str, float]:
    """Rollouts requested by the groups, shared by the candidate filter and simulated
    (distinct episode x command x sampling seed among the rest: the engine's cache runs
    each once), from the log itself so that runs cut at the same step compare."""
    own = df[df.shared_with.isna()]
    simulated = own.drop_duplicates(["task", "episode_seed", "command", "sampling_seed"])
    cands = df[df.role == "candidate"]
    return {"requested by groups": len(df), "shared by filter": int(df.shared_with.notna().sum()),
            "simulated": len(simulated), "steps": int(df.step.max()) + 1,
            "candidate success": round(float(cands.success.mean()), 4),
            "candidate success, last 25 steps": round(float(
                cands[cands.step > cands.step.max() - 25].success.mean()), 4)}


# grounding_check's verdict on a grounding word -> the label of the outcome tables
VERDICT = {None: "none", True: "right", False: "wrong"}


def tag_candidates(df: pd.DataFrame) -> pd.DataFrame:
    """The candidate rollouts with ``colour`` and ``position`` columns: whether the
    command names the target's colour / position rightly (``right``), wrongly
    (``wrong``) or not at all (``none``), read by ``prior_commands.grounding_check``."""
    from grounder.envs.spec import EpisodeSpec
    from grounder.policy.prior_commands import grounding_check

    cands = df[df.role == "candidate"]
    checks = [grounding_check(c, EpisodeSpec.from_dict(spec))
              for c, spec in zip(cands.command, cands.spec)]
    return cands.assign(colour=[VERDICT[c["colour"]] for c in checks],
                        position=[VERDICT[c["position"]] for c in checks])


def position_outcomes(cands: pd.DataFrame) -> pd.DataFrame:
    """Tagged candidates (:func:`tag_candidates`) grouped by the target position their
    command names and by third of the run: count, share of the third, success rate."""
    return outcome_table(cands.assign(steps=thirds_of(cands)), ["steps", "position"],
                         within="steps")


def grounding_outcomes(cands: pd.DataFrame) -> pd.DataFrame:
    """Tagged candidates (:func:`tag_candidates`) grouped by colour x position named:
    count, share, success rate. Shows which grounding word the VLA acts on."""
    return outcome_table(cands, ["colour", "position"])


def outcome_table(cands: pd.DataFrame, keys: list[str], within: str | None = None
                  ) -> pd.DataFrame:
    """Candidates grouped by ``keys``: count (``commands``), success rate and share of
    all candidates, or of the candidates with the same ``within`` value."""
    out = (cands.groupby(keys, observed=True).success.agg(["size", "mean"])
           .rename(columns={"size": "commands", "mean": "success"}).reset_index())
    total = (out.groupby(within, observed=True).commands.transform("sum") if within
             else out.commands.sum())
    out["share"] = out.commands / total
    return out


def thirds_of(cands: pd.DataFrame) -> pd.Categorical:
    """Each candidate's third of the run by step index (robust to runs under 3 steps)."""
    thirds = ["first third", "middle third", "last third"]
    third = cands.step * 3 // (int(cands.step.max()) + 1)
    return pd.Categorical.from_codes(third.clip(upper=2), thirds)


def tag_think(cands: pd.DataFrame) -> pd.DataFrame:
    """Tagged candidates (:func:`tag_candidates`) with ``think_place``: whether the
    ``<think>`` block's ``target:`` line gives the target's true place (right / wrong /
    none), and ``think_error``: ``right``, ``none``, or where a wrong one went wrong:
    ``target`` (the line names another board), ``listing`` (the listing puts the target
    at that wrong place and the line copies it), ``copy`` (the line's place is not the
    one its own listing gives that board)."""
    from grounder.policy.prior_commands import (
        LAYOUT_PLACES,
        read_think,
        split_layout_entry,
        think_block,
    )

    def reading(completion: str, spec: dict) -> tuple[str, str]:
        think = think_block(completion or "")
        read = read_think(think) if think is not None else None
        if read is None:
            return "none", "none"
        listed, said = read
        item, place = split_layout_entry(said)
        if place is None:
            return "none", "none"
        target = next(i for i in spec["items"] if i["role"] == "target")
        if place == LAYOUT_PLACES[target["position"]]:
            return "right", "right"
        if item != f"{target['colour']} {target['shape']}":
            return "wrong", "target"
        return "wrong", "listing" if dict(listed).get(item) == place else "copy"

    place, error = zip(*(reading(c, s) for c, s in zip(cands.completion, cands.spec)))
    return cands.assign(steps=thirds_of(cands), think_place=place, think_error=error,
                        command_names_place=cands.position != "none")


def think_outcomes(cands: pd.DataFrame) -> pd.DataFrame:
    """Candidates tagged by :func:`tag_think`, grouped by third of the run, by
    ``think_place`` and by whether the command names a place: count, share of the third,
    success rate. Empty for runs without thinking."""
    if (cands.think_place == "none").all():
        return pd.DataFrame()
    return outcome_table(cands, ["steps", "think_place", "command_names_place"],
                         within="steps")


def think_errors(cands: pd.DataFrame) -> pd.DataFrame:
    """Candidates tagged by :func:`tag_think` grouped by third of the run and by where
    the think block's reading of the place went wrong (``think_error``), with
    the share of groups whose candidates disagree on the place (``mixed groups``: where
    GRPO has a signal on the reading itself). Empty for runs without thinking."""
    if (cands.think_place == "none").all():
        return pd.DataFrame()
    out = outcome_table(cands, ["steps", "think_error"], within="steps")
    mixed = (cands.groupby(["steps", "step", "group"], observed=True).think_place.nunique()
             .gt(1).groupby("steps", observed=True).mean().rename("mixed groups"))
    return out.merge(mixed.reset_index(), on="steps")


def eval_outcomes(eval_dir: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """From ``grounder.evaluate``'s ``episodes.csv``: (success of the prior's and the
    grounder's commands by the target position they name, as :func:`outcome_table`
    within each policy; success per policy x evaluation seed, in %, with ``minus prior``
    columns)."""
    from grounder.envs import sample_spec
    from grounder.policy.prior_commands import grounding_check

    split = json.loads((eval_dir / "eval.json").read_text())["config"]["split"]
    episodes = pd.read_csv(eval_dir / "episodes.csv")
    averages = pd.concat(s["seed_average"] for s in summarize(episodes).values())
    per_seed = averages.pivot_table(index="eval_seed", columns="policy", values="success",
                                    aggfunc="mean").round(1)
    if "prior" in per_seed:
        for policy in [c for c in per_seed.columns if c not in ("prior", "raw", "oracle")]:
            per_seed[f"{policy} minus prior"] = per_seed[policy] - per_seed["prior"]
    rewrites = episodes[~episodes.policy.isin(["raw", "oracle"])]
    position = [VERDICT[grounding_check(r.command, sample_spec(r.task, int(r.episode), split,
                                                            r.start))["position"]]
                for r in rewrites.itertuples()]
    return (outcome_table(rewrites.assign(position=position), ["policy", "position"],
                          within="policy"), per_seed.reset_index())


def training_curve(df: pd.DataFrame, window: int) -> pd.DataFrame:
    """Per step: candidate and baseline success, plus a rolling mean over ``window``."""
    per = (df.groupby(["step", "role"]).success.mean().unstack("role")
           .rename(columns={"candidate": "commands", "baseline": "raw instruction"}))
    per = per.reset_index()
    for col in ("commands", "raw instruction"):
        if col in per:
            per[f"{col} (rolling {window})"] = per[col].rolling(window, min_periods=1).mean()
    return per


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", action="append", required=True,
                   help="output_dir of grounder.train, optionally label=DIR; repeatable")
    p.add_argument("--eval", default=None, help="output folder of grounder.evaluate")
    p.add_argument("--window", type=int, default=20, help="rolling-mean window (steps)")
    p.add_argument("--prefix", default="grpo", help="file-name prefix of the outputs")
    p.add_argument("--max-step", type=int, default=None,
                   help="only steps <= this (compare runs cut at the same step)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    a = p.parse_args(argv)
    runs, out = parse_runs(a.run), Path(a.out)
    for run in runs.values():
        if not (run / "rollouts.jsonl").is_file():
            p.error(f"no rollouts.jsonl in {run}")
    out.mkdir(parents=True, exist_ok=True)
    pre = a.prefix

    def write(table: pd.DataFrame, name: str) -> None:
        table.to_csv(out / f"{pre}_{name}.csv", index=False)
        print(table.to_string(index=False))

    logs = {label: read_log(run / "rollouts.jsonl", a.max_step) for label, run in runs.items()}
    curve = pd.concat([training_curve(df, a.window).assign(run=label)
                       for label, df in logs.items()], ignore_index=True)
    curve.to_csv(out / f"{pre}_curve.csv", index=False)
    long = curve.melt(id_vars=["step", "run"], value_vars=[c for c in curve if "rolling" in c],
                      var_name="series", value_name="success").dropna()
    fig, ax = plt.subplots(figsize=(7, 4))
    sns.lineplot(data=long, x="step", y="success", hue="series",
                 style="run" if len(runs) > 1 else None, ax=ax)
    ax.set(ylim=(0, 1), ylabel="training-episode success",
           title="GRPO on the embedded world: sampled commands vs the raw instruction")
    fig.tight_layout()
    fig.savefig(out / f"{pre}_curve.png", dpi=120)
    plt.close(fig)

    parts = ["generation_s", "rollouts_s", "update_s", "total_s"]
    times = [pd.read_csv(run / "timings.csv").assign(run=label)
             for label, run in runs.items() if (run / "timings.csv").is_file()]
    if a.max_step is not None:
        times = [t[t.step <= a.max_step] for t in times]
    if times:
        t = pd.concat(times, ignore_index=True)
        summary = (t.groupby("run")[parts].agg(["mean", "median", "sum"]).stack(0)
                   .reset_index(names=["run", "part"]))
        write(summary, "step_time")
        fig, ax = plt.subplots(figsize=(6, 3.5))
        sns.barplot(data=t.melt(id_vars="run", value_vars=parts[:3], var_name="part",
                                value_name="seconds"),
                    x="part", y="seconds", hue="run", errorbar="sd", ax=ax)
        ax.set(title="wall time per GRPO step")
        fig.tight_layout()
        fig.savefig(out / f"{pre}_step_time.png", dpi=120)
        plt.close(fig)

    rows = []
    for label, run in runs.items():
        row = {"run": label, **rollout_accounting(logs[label])}
        acc_file = run / "rollout_accounting.json"
        if a.max_step is None and acc_file.is_file():  # the trainer's own count, to compare
            acc = json.loads(acc_file.read_text())
            row.update({"trainer: simulated": acc["simulated"],
                        "engine: cache hits": acc.get("engine", {}).get("hits")})
        rows.append(row)
    write(pd.DataFrame(rows), "rollouts")

    def per_run(outcomes, tagged_runs: dict[str, pd.DataFrame]) -> pd.DataFrame:
        return pd.concat([outcomes(c).assign(run=label) for label, c in tagged_runs.items()],
                         ignore_index=True)

    tagged = {label: tag_candidates(df) for label, df in logs.items()}
    write(per_run(position_outcomes, tagged), "position")
    write(per_run(grounding_outcomes, tagged), "grounding")
    thinking = {label: tag_think(c) for label, c in tagged.items()}
    think = per_run(think_outcomes, thinking)
    if not think.empty:
        write(think, "think")
        write(per_run(think_errors, thinking), "think_errors")

    if a.eval:
        for table in Path(a.eval).glob("table_*.md"):
            shutil.copy(table, out / f"{pre}_{table.name}")
            print(table.read_text())
        if (Path(a.eval) / "episodes.csv").is_file():  # older evaluations wrote none
            eval_position, per_seed = eval_outcomes(Path(a.eval))
            write(eval_position, "eval_position")
            write(per_seed, "eval_per_seed")
    print(curve.groupby("run").tail(3).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
