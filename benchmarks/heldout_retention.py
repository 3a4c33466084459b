"""Where a policy's gain survives held-out phrasings: retention by the held-out term's kind.

    python benchmarks/heldout_retention.py \\
        --suite benchmarks/results/grounder_tower_140_more_data/grpo_ws15/eval_suite \\
        --heldout benchmarks/results/grounder_tower_140_more_data/grpo_ws15/eval_heldout \\
        --policy grounder --out benchmarks/results/heldout_retention

Both folders are evaluator folders (``episodes.csv`` of ``grounder.evaluate`` or
``benchmarks/merge_evals.py``) on the same episodes, one under ``--phrasing suite`` and
one under ``--phrasing heldout``, each with ``--policy`` and ``--baseline`` (the raw
instruction) rows. Every held-out instruction names the target by a term the grounder
never trained on (``grounder.envs.phrasing``); the term is read back from the
baseline's instruction and sorted into:

- ``known word``: the term holds a word that, among the concept names of its task, only
  this concept's name or its train-split synonyms hold (``cherry red`` for red,
  ``hand wash only`` for hand wash): a model that reads words it trained on can still
  tell which concept is meant;
- ``new words``: no such word (``lozenge`` for diamond, ``never bleach`` for do not
  bleach, whose ``bleach`` is also the name of ``bleach``);
- ``own name``: the concept has no held-out synonym and keeps its name.

Retention of a group is the policy's gain over the baseline under held-out phrasings
divided by its gain under the suite's phrasing, both on the group's episodes. Beside it,
the share of the policy's commands that name the target rightly under each phrasing
(:func:`grounder.policy.prior_commands.names_target`: the colour, place and shape words
all the target's), which tells a policy that picks the wrong board from one that writes
a command the VLA does not follow. Writes
``heldout_retention.csv`` (per kind and per task), ``heldout_retention.md`` and
``heldout_retention.png``, and prints the table.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from grounder.args import exit_with_error, parse_config
from grounder.envs import sample_spec
from grounder.envs.phrasing import SYNONYMS, names, phrase, vocabulary_of
from grounder.envs.spec import EpisodeSpec
from grounder.evaluate import EPISODE_KEY, episode_set, policy_rows
from grounder.policy.prior_commands import names_target
from grounder.results import save_csvs

PROG = "python benchmarks/heldout_retention.py"
KINDS = ("known word", "new words", "own name")


# The shipped adapter's run: its evaluations under both phrasings.
SHIPPED_RUN = "benchmarks/results/grounder_tower_140_more_data/grpo_ws15"

@dataclass
class Config:
    """Arguments of ``python benchmarks/heldout_retention.py``."""

    suite: str = field(default=f"{SHIPPED_RUN}/eval_suite",
                       metadata={"help": "evaluator folder under --phrasing suite"})
    heldout: str = field(default=f"{SHIPPED_RUN}/eval_heldout",
                         metadata={"help": "evaluator folder under --phrasing heldout, on "
                                           "the same episodes"})
    policy: str = field(default="grounder", metadata={"help": "the policy whose gain is read"})
    baseline: str = field(default="raw", metadata={"help": "the policy it gains over (its "
                                                           "command is the instruction)"})
    out: str = field(default="benchmarks/results/heldout_retention",
                     metadata={"help": "folder of the table and the figure"})


def _words(text: str) -> set[str]:
    return set(re.findall(r"[\w'-]+", text.lower()))


def known_words(vocabulary: str, name: str) -> set[str]:
    """Words of ``name`` and its train synonyms that no other name of ``vocabulary`` (nor
    its train synonyms) holds: the words that single ``name`` out to a reader of the
    training vocabulary."""
    def train_words(n: str) -> set[str]:
        return set().union(*(_words(t) for t in (n, *SYNONYMS["train"][vocabulary].get(n, ()))))

    others = set().union(*(train_words(n) for n in names(vocabulary) if n != name))
    return train_words(name) - others


def term_kind(spec: EpisodeSpec, instruction: str) -> tuple[str, str, str]:
    """``(concept name, held-out term, kind)`` of the episode ``spec`` whose held-out
    instruction was ``instruction``; ValueError when the episode's held-out instruction
    is another one (a folder from another split or phrasing)."""
    phrased = phrase(spec, "heldout")
    if phrased.instruction != instruction:
        raise ValueError(f"{spec.task} episode {spec.seed}: the held-out instruction is "
                         f"{phrased.instruction!r}, the folder has {instruction!r}")
    vocabulary = vocabulary_of(spec.task)
    name = spec.target.name
    term = phrased.target_term
    if term == name:
        return name, term, "own name"
    kind = "known word" if _words(term) & known_words(vocabulary, name) else "new words"
    return name, term, kind


def success_frame(folder: Path, policies: tuple[str, str]) -> pd.DataFrame:
    """Per episode (:data:`EPISODE_KEY`): each policy's success, the first policy's
    command, the baseline's command (``instruction``) and the start."""
    episodes = pd.read_csv(folder / "episodes.csv")
    parts = [policy_rows(episodes, p, folder / "episodes.csv").set_index(EPISODE_KEY)
             for p in policies]
    if episode_set(parts[0].reset_index()) != episode_set(parts[1].reset_index()):
        raise ValueError(f"{policies[0]} and {policies[1]} in {folder} cover other episodes")
    frame = pd.concat({p: part.success.astype(float) for p, part in zip(policies, parts)},
                      axis=1)
    return frame.assign(command=parts[0].command, instruction=parts[1].command,
                        start=parts[1].start)


def measure(suite: Path, heldout: Path, policy: str, baseline: str, split: str = "test"
            ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(per-episode frame, retention table by kind and by task); ValueError (one line)
    when the folders cover other episodes or a policy is missing."""
    s = success_frame(suite, (policy, baseline))
    h = success_frame(heldout, (policy, baseline))
    if set(s.index) != set(h.index):
        raise ValueError(f"{suite} and {heldout} were evaluated on other episodes")
    specs = [sample_spec(key[1], int(key[3]), split, start)
             for key, start in zip(h.index, h.start)]
    kinds = [term_kind(spec, text) for spec, text in zip(specs, h.instruction)]
    episodes = pd.DataFrame({
        "concept": [k[0] for k in kinds], "heldout_term": [k[1] for k in kinds],
        "kind": [k[2] for k in kinds],
        "suite_gain": s[policy] - s[baseline],
        "heldout_gain": (h[policy] - h[baseline]).reindex(s.index),
        "suite_names_target": [names_target(str(c), spec) for c, spec in
                               zip(s.command.reindex(h.index), specs)],
        "heldout_names_target": [names_target(str(c), spec)
                                 for c, spec in zip(h.command, specs)]},
        index=h.index)
    episodes = episodes.join(s[[policy, baseline]].add_prefix("suite_")).join(
        h[[policy, baseline]].add_prefix("heldout_"))

    def summary(by: str, group: str, part: pd.DataFrame) -> dict:
        return {"by": by, "group": group, "episodes": len(part),
                **{f"{ph}_{p}": 100 * part[f"{ph}_{p}"].mean()
                   for ph in ("suite", "heldout") for p in (baseline, policy)},
                "suite_gain": 100 * part.suite_gain.mean(),
                "heldout_gain": 100 * part.heldout_gain.mean(),
                "suite_names_target": 100 * part.suite_names_target.mean(),
                "heldout_names_target": 100 * part.heldout_names_target.mean()}

    rows = [summary(by, group, part) for by in ("kind", "task")
            for group, part in episodes.groupby(by, sort=True)]
    rows.append(summary("all", "all", episodes))
    table = pd.DataFrame(rows)
    # A group with no suite gain has no retention to speak of.
    table["retention"] = (table.heldout_gain / table.suite_gain).where(table.suite_gain > 0)
    return episodes.reset_index(), table


def plot(table: pd.DataFrame, path: Path) -> None:
    """Gain over the baseline under both phrasings, per term kind and per task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    sns.set_theme(style="whitegrid")
    long = table[table.by != "all"].melt(id_vars=["by", "group"],
                                         value_vars=["suite_gain", "heldout_gain"],
                                         var_name="phrasing", value_name="gain")
    long["phrasing"] = long.phrasing.str.replace("_gain", "")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), width_ratios=[1, 2.2], sharey=True)
    for ax, by in zip(axes, ("kind", "task")):
        sns.barplot(data=long[long.by == by], x="group", y="gain", hue="phrasing", ax=ax)
        ax.set(xlabel="held-out term" if by == "kind" else "task",
               ylabel="success gain over raw (points)")
        ax.tick_params(axis="x", rotation=30)
    fig.suptitle("Which of the gain survives held-out phrasings")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    a = parse_config(Config, argv, PROG, __doc__)
    try:
        for folder in (a.suite, a.heldout):
            if not (Path(folder) / "episodes.csv").is_file():
                raise ValueError(f"no episodes.csv in {folder}")
        episodes, table = measure(Path(a.suite), Path(a.heldout), a.policy, a.baseline)
    except ValueError as err:  # one line alone, exit 2
        exit_with_error(PROG, str(err))
    out = save_csvs(a.out, {"heldout_retention.csv": table,
                            "heldout_retention_episodes.csv": episodes})
    shown = table.round(2)
    (out / "heldout_retention.md").write_text(shown.to_markdown(index=False) + "\n")
    plot(table, out / "heldout_retention.png")
    print(shown.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
