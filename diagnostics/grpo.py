"""What a GRPO run's rollout log says about the commands it sampled.

The tables behind ``benchmarks/grpo_report.py``, from what ``python -m grounder.train``
writes (``rollouts.jsonl``) and what ``python -m grounder.evaluate`` writes
(``episodes.csv``):

- :func:`training_curve`: per step, candidate and raw-instruction success;
- :func:`rollout_accounting`: rollouts requested, shared by the candidate filter, simulated;
- :func:`tag_candidates`: whether each candidate command names the target's colour and
  position rightly, wrongly or not at all (:func:`grounder.policy.prior_commands.grounding_check`:
  a verdict against the episode's truth, where :class:`diagnostics.dimensions.DimensionTagger`
  says which cues a command uses), then :func:`position_outcomes` and
  :func:`grounding_outcomes`;
- :func:`tag_think`, :func:`think_outcomes`, :func:`think_errors`: thinking runs, whether the
  ``<think>`` block reads the target's place and where a wrong reading went wrong;
- :func:`eval_outcomes`: the evaluated commands by the position they name, and success per
  evaluation seed.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from grounder.rollout import RolloutLog


def read_log(log: Path, max_step: int | None = None) -> pd.DataFrame:
    """The run's ``rollouts.jsonl`` as a frame, steps ``<= max_step`` only when given.

    Raises:
        ValueError: the log holds no records.
    """
    df = pd.DataFrame(RolloutLog.read(log))
    if df.empty:
        raise ValueError(f"no records in {log}")
    return df if max_step is None else df[df.step <= max_step]


def rollout_accounting(df: pd.DataFrame) -> dict[str, float]:
    """Rollouts requested by the groups, shared by the candidate filter and simulated
    (distinct episode x command x sampling seed among the rest: the engine's cache runs
    each once), from the log itself so that runs cut at the same step compare."""
    own = df[df.shared_with.isna()]
    simulated = own.drop_duplicates(["task", "episode_seed", "command", "sampling_seed"])
    cands = df[df.role == "candidate"]
    # A group whose candidates all got one reward gives GRPO no gradient; a filter's
    # shares copy rewards, so they can flatten groups the candidates' own rollouts would not.
    flat = cands.groupby(["step", "group"]).reward.nunique() == 1
    return {"requested by groups": len(df), "shared by filter": int(df.shared_with.notna().sum()),
            "simulated": len(simulated), "steps": int(df.step.max()) + 1,
            "candidate success": round(float(cands.success.mean()), 4),
            "candidate success, last 25 steps": round(float(
                cands[cands.step > cands.step.max() - 25].success.mean()), 4),
            "groups with one reward %": round(100 * float(flat.mean()), 1)}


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
    from grounder.evaluate import summarize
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


STEP_PARTS = ("generation_s", "rollouts_s", "update_s", "total_s")


def step_time_summary(times: pd.DataFrame) -> pd.DataFrame:
    """Seconds per step of each part (:data:`STEP_PARTS`) per ``run``: mean, median, sum,
    from the runs' ``timings.csv`` rows (a ``run`` column added)."""
    return (times.groupby("run")[list(STEP_PARTS)].agg(["mean", "median", "sum"]).stack(0)
            .reset_index(names=["run", "part"]))


def candidate_tables(logs: dict[str, pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """The candidate-outcome tables of several runs' logs (``{label: log}``), each with a
    ``run`` column: ``position`` and ``grounding`` always, ``think`` and ``think_errors``
    when some run thinks."""
    def per_run(outcomes, tagged_runs: dict[str, pd.DataFrame]) -> pd.DataFrame:
        return pd.concat([outcomes(c).assign(run=label) for label, c in tagged_runs.items()],
                         ignore_index=True)

    tagged = {label: tag_candidates(df) for label, df in logs.items()}
    tables = {"position": per_run(position_outcomes, tagged),
              "grounding": per_run(grounding_outcomes, tagged)}
    thinking = {label: tag_think(c) for label, c in tagged.items()}
    think = per_run(think_outcomes, thinking)
    if not think.empty:
        tables["think"] = think
        tables["think_errors"] = per_run(think_errors, thinking)
    return tables
