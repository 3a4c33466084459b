"""One success table from policies evaluated in separate ``grounder.evaluate`` runs.

    python benchmarks/merge_evals.py --take raw,oracle=runs/eval_a \
        --take prior,grounder=runs/eval_b --out benchmarks/results/eval_vl_think

An evaluation is slow on a CPU (about 20-40 rollouts a minute), and the raw and oracle
commands do not depend on the command policy: after a new grounder, only ``prior`` and
``grounder`` need rerunning. Each ``--take POLICIES=DIR`` takes those policies' rows of
``DIR/episodes.csv``. Every policy must cover the same (task, evaluation seed, episode)
set, so the columns are measured on the same episodes; the table is then the
evaluator's own (``summarize`` / ``write_tables``: ``table_{family}.csv`` / ``.md`` /
``.png``), with ``episodes.csv`` and a ``merged.json`` naming the sources. Folders
evaluated under different ``--phrasing`` splits (their ``phrasing`` column; folders
from before the option are ``suite``) are refused: their columns would compare other
instructions. ``--family`` keeps one family's rows: a folder that evaluated both (a
language-following profile, say) then gives columns to a table of the other's tasks.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from grounder.args import arg, exit_with_error, parse_config, repeated
from grounder.evaluate import episode_set, policy_rows, summarize, write_tables

PROG = "python benchmarks/merge_evals.py"
DEFAULT_PHRASING = "suite"  # evaluator folders written before --phrasing existed


@dataclass
class Config:
    """Arguments of ``python benchmarks/merge_evals.py`` (each field is a flag; ``--take``
    repeats)."""

    take: list[str] = repeated("policies to take from an evaluator folder; repeatable",
                               "POLICIES=DIR")
    out: str = field(metadata={"help": "folder of the merged tables, episodes.csv and "
                                       "merged.json"})
    family: str = arg("", "keep only this family's rows (vl_think or rl4vla) of every "
                      "folder; default: all", choices=("", "vl_think", "rl4vla"))
    metric: str = arg("final", "success metric of the table: final (final-step success) or "
                      "any_step", choices=("final", "any_step"))


def phrasing_of(rows: pd.DataFrame, source: Path) -> str:
    """The one ``--phrasing`` split ``rows`` were evaluated under; ValueError (one line)
    when they mix several."""
    if "phrasing" not in rows:
        return DEFAULT_PHRASING
    found = list(dict.fromkeys(rows.phrasing.fillna(DEFAULT_PHRASING).astype(str)))
    if len(found) > 1:
        raise ValueError(f"{source} mixes phrasings {', '.join(found)}")
    return found[0] if found else DEFAULT_PHRASING


def take(spec: str) -> tuple[list[str], Path]:
    """``POLICIES=DIR`` -> (policies, dir); ValueError with a one-line reason."""
    names, sep, path = spec.partition("=")
    policies = [n for n in names.split(",") if n]
    if not sep or not policies or not path:
        raise ValueError(f"--take {spec!r}: expected POLICY[,POLICY...]=DIR")
    if not (Path(path) / "episodes.csv").is_file():
        raise ValueError(f"--take {spec!r}: no episodes.csv in {path}")
    return policies, Path(path)


def merge(takes: list[tuple[list[str], Path]], family: str = "") -> pd.DataFrame:
    """The chosen rows of each folder, in the order given (with a ``phrasing`` column),
    of ``family`` only when one is given; ValueError when a policy is missing, taken
    twice, evaluated on other episodes than the first one, or under another
    ``--phrasing`` than the first one."""
    parts, seen, phrasings = [], set(), []
    for policies, folder in takes:
        episodes = pd.read_csv(folder / "episodes.csv")
        if family:
            episodes = episodes[episodes.family == family]
        for policy in policies:
            if policy in seen:
                raise ValueError(f"policy {policy!r} is taken twice")
            rows = policy_rows(episodes, policy, folder / "episodes.csv")
            phrasing = phrasing_of(rows, folder / "episodes.csv")
            if phrasings and phrasing != phrasings[0]:
                raise ValueError(
                    f"policy {policy!r} was evaluated under --phrasing {phrasing}, "
                    f"{parts[0].policy.iloc[0]!r} under --phrasing {phrasings[0]}: tables "
                    "of different phrasings do not merge")
            seen.add(policy)
            phrasings.append(phrasing)
            parts.append(rows.assign(phrasing=phrasing))
    first = episode_set(parts[0])
    for rows in parts[1:]:
        if episode_set(rows) != first:
            raise ValueError(f"policy {rows.policy.iloc[0]!r} was evaluated on other "
                             f"episodes than {parts[0].policy.iloc[0]!r}")
    return pd.concat(parts, ignore_index=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    a = parse_config(Config, argv, PROG, __doc__)
    try:
        takes = [take(s) for s in a.take]
        episodes = merge(takes, a.family)
    except ValueError as err:  # one line alone, exit 2
        exit_with_error(PROG, str(err))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    episodes.to_csv(out / "episodes.csv", index=False)
    phrasing = str(episodes.phrasing.iloc[0])
    summary = summarize(episodes, a.metric)
    write_tables(summary, out, a.metric, phrasing)
    (out / "merged.json").write_text(json.dumps(
        {"sources": [{"policies": pol, "dir": str(folder)} for pol, folder in takes],
         "metric": a.metric, "phrasing": phrasing, "family": a.family or "all"}, indent=2) + "\n")
    for family, s in summary.items():
        print(family)
        print(s["table"].to_string())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
