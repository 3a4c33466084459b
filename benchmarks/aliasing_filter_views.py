"""Which candidates would the aliasing filter share, judged on one frame or on two?

    python benchmarks/aliasing_filter_views.py \
        --log benchmarks/results/grpo_rl4vla/rollouts.jsonl.gz \
        --out benchmarks/results/aliasing_filter_views

Replays the candidate groups of an unfiltered GRPO log, where every candidate was rolled
out, through :class:`aliasing.filter.AliasingCandidateFilter` under two views:

- ``first``: the episode's first frame (from its own start), what the trainer passes by
  default;
- ``pick+grasped``: the first frame from the ``pick`` start and the same scene with the
  source already in the gripper (``starts=("pick", "grasped")``,
  :func:`aliasing.filter.pick_place_filter`).

For each view it counts the rollouts the filter would have saved and, among the candidates
shared with a representative of another text, how often the candidate's own rollout in the
log succeeded where its representative's failed or the other way round (a wrong share: the
shared reward is not the one the candidate earned). The baseline for that rate is the
disagreement between every two candidates of distinct text in the same group: a filter
that knew nothing would share wrongly that often. Writes ``aliasing_filter_views.csv``
(one row per view and task), ``aliasing_filter_views_pairs.csv`` (every shared pair) and
``aliasing_filter_views.png``.
"""

from __future__ import annotations

import itertools
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import ArgsError, arg, parse_benchmark

PROG = "python benchmarks/aliasing_filter_views.py"
VIEWS = {"first": None, "pick+grasped": ("pick", "grasped")}


@dataclass
class Config:
    """Arguments of ``python benchmarks/aliasing_filter_views.py`` (each field is a flag)."""

    log: str = arg("benchmarks/results/grpo_rl4vla/rollouts.jsonl.gz",
                   "rollouts.jsonl(.gz) of a GRPO run without a candidate filter")
    checkpoint: str = arg("minivla-v3", "the MiniVLA the run trained against")
    views: str = arg("first,pick+grasped", "comma-separated views: first, pick+grasped")
    alpha: float = arg(0.05, "the filter's alpha: a pair is aliased when its divergence is "
                       "within the 1 - alpha quantile of the same-command floor (larger "
                       "shares less)")
    max_groups: int = arg(0, "replay only the first N groups (0: all)")
    out: str = arg("benchmarks/results/aliasing_filter_views", "output folder")

    def view_list(self) -> list[str]:
        """``--views`` as a list (raises :class:`ArgsError` on an unknown view)."""
        views = [v.strip() for v in self.views.split(",") if v.strip()]
        if not views or set(views) - set(VIEWS):
            raise ArgsError(f"unknown view in {self.views!r}; choose from {', '.join(VIEWS)}")
        return views

    def check(self) -> None:
        """Bad input, before any work."""
        self.view_list()
        if not Path(self.log).is_file():
            raise ArgsError(f"no rollout log at {self.log}")
        if not 0 < self.alpha < 1:
            raise ArgsError(f"--alpha must lie in (0, 1), got {self.alpha}")


def read_groups(path: Path) -> list[dict]:
    """The log's candidate groups: ``{"step", "group", "spec", "commands", "success"}``."""
    from grounder.rollout import RolloutLog

    groups: dict[tuple[int, int], dict] = {}
    for r in RolloutLog.read(path):
        if r["role"] != "candidate":
            continue
        if r.get("shared_with") is not None:
            raise ValueError(f"{path} comes from a filtered run (shared_with is "
                             "set); pass an unfiltered run's log")
        g = groups.setdefault((r["step"], r["group"]), {
            "step": r["step"], "group": r["group"], "spec": r["spec"], "rows": {}})
        g["rows"][r["candidate"]] = r
    out = []
    for g in groups.values():
        rows = [g["rows"][k] for k in sorted(g["rows"])]
        out.append({"step": g["step"], "group": g["group"], "spec": g["spec"],
                    "task": rows[0]["task"], "commands": [r["command"] for r in rows],
                    "success": [bool(r["success"]) for r in rows]})
    return out


def main(argv: list[str] | None = None) -> int:
    a = parse_benchmark(Config, argv, PROG, __doc__)
    log, views = Path(a.log), a.view_list()
    import dataclasses

    from tqdm import tqdm

    from aliasing.filter import AliasingCandidateFilter
    from grounder.envs.spec import EpisodeSpec
    from grounder.vla.minivla import load_minivla
    from probing.data import render_frames

    try:
        groups = read_groups(log)
    except ValueError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    if a.max_groups:
        groups = groups[: a.max_groups]
    vla = load_minivla(a.checkpoint)
    specs = [EpisodeSpec.from_dict(g["spec"]) for g in groups]
    starts = sorted({s for v in views for s in (VIEWS[v] or [sp.start for sp in specs])})
    frames: dict[str, list] = {s: [None] * len(specs) for s in starts}
    for task in sorted({sp.task for sp in specs}):  # one simulator env per task
        idx = [k for k, sp in enumerate(specs) if sp.task == task]
        for s in starts:
            shot = render_frames([dataclasses.replace(specs[k], start=s) for k in idx])[0]
            for k, frame in zip(idx, shot):
                frames[s][k] = frame
    rows, pairs = [], []
    for view in views:
        filt = AliasingCandidateFilter(vla, starts=VIEWS[view], alpha=a.alpha)
        for k, g in enumerate(tqdm(groups, desc=view)):
            shown = (frames[specs[k].start][k] if not VIEWS[view]
                     else np.stack([frames[s][k] for s in VIEWS[view]]))
            links = filt(shown, g["commands"])
            ok, cmds = g["success"], g["commands"]
            distinct = [ok[i] != ok[j] for i, j in itertools.combinations(range(len(ok)), 2)
                        if cmds[i] != cmds[j]]
            rows.append({"view": view, "task": g["task"], "step": g["step"],
                         "candidates": len(ok), "saved": filt.rollouts_saved(links),
                         "distinct_pairs": len(distinct),
                         "distinct_pairs_disagreeing": sum(distinct)})
            for c, rep in enumerate(links):
                if rep is not None:
                    pairs.append({"view": view, "task": g["task"], "step": g["step"],
                                  "group": g["group"], "candidate": c, "representative": rep,
                                  "same_text": g["commands"][c] == g["commands"][rep],
                                  "wrong_share": ok[c] != ok[rep],
                                  "command": g["commands"][c],
                                  "representative_command": g["commands"][rep]})
    per_group, shared = pd.DataFrame(rows), pd.DataFrame(pairs)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    shared.to_csv(out / "aliasing_filter_views_pairs.csv", index=False)
    table = []
    for (view, task), sub in list(per_group.groupby(["view", "task"])) + [
            ((v, "all"), per_group[per_group.view == v]) for v in views]:
        mine = shared[(shared.view == view) & ((shared.task == task) | (task == "all"))]
        mine = mine[~mine.same_text] if len(mine) else mine  # duplicates share exactly
        table.append({"view": view, "alpha": a.alpha, "task": task, "groups": len(sub),
                      "candidates": int(sub.candidates.sum()),
                      "saved_pct": 100 * sub.saved.sum() / sub.candidates.sum(),
                      "shared_distinct_text": len(mine),
                      "wrong_share_pct": 100 * mine.wrong_share.mean() if len(mine) else np.nan,
                      "distinct_pair_disagree_pct": 100 * sub.distinct_pairs_disagreeing.sum()
                      / max(sub.distinct_pairs.sum(), 1)})
    df = pd.DataFrame(table)
    df.to_csv(out / "aliasing_filter_views.csv", index=False)
    print(df.round(1).to_string(index=False))
    plot(df, f"aliasing filter by view, on {log.parent.name}'s log",
         out / "aliasing_filter_views.png")
    return 0


def plot(df: pd.DataFrame, title: str, path: Path) -> None:
    """Bars per task and view: rollouts saved, wrong shares and the distinct-pair rate."""
    import seaborn as sns

    long = df.melt(id_vars=["view", "task"],
                   value_vars=["saved_pct", "wrong_share_pct", "distinct_pair_disagree_pct"],
                   var_name="measure", value_name="percent")
    grid = sns.catplot(data=long, x="task", y="percent", hue="view", col="measure",
                       kind="bar", height=3.2, aspect=1.3)
    grid.figure.suptitle(title, y=1.04)
    grid.savefig(path, dpi=120, bbox_inches="tight")


if __name__ == "__main__":
    raise SystemExit(main())
