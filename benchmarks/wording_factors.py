"""Which part of a user's wording breaks the command policy: template x noun x term.

    python benchmarks/wording_factors.py --policies prior,grounder --seeds 0,1,2 --episodes 10

An instruction of ``grounder.envs.phrasing`` has three parts: the template (``could you set
{object} down onto {target}``), the noun phrase around the concept (``the sign for {c}``)
and the term for the concept itself (``wireless`` for wifi). Each part comes from the
suite's own wording, the train split (what the grounder was trained on) or the held-out
split (never trained on). On the evaluator's episodes (``--seeds`` x ``--episodes``, test
split, the evaluator's starts) every one of the 27 combinations is written for every
episode, with each part drawn once per episode and split (so that cells differ in their
parts only), and the policy's command is read back: does it name the target rightly
(:func:`grounder.policy.prior_commands.names_target`)? On the shipped VLA a command that
names the target succeeds nearly always and one that names another board nearly never
(``benchmarks/heldout_retention.py`` measures both on simulated episodes), so this
needs no simulation past the first frames.

Writes ``wording_factors.csv`` (one row per episode, cell and policy),
``wording_factors_summary.csv`` (per policy, cell and task: the share naming the target),
``wording_factors_effects.csv`` (per policy and part: the share with that part held out
against with it from the train split, the other two parts averaged over), and
``wording_factors.png``; prints the effects and the all-train / all-held-out cells.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
from dataclasses import dataclass

import numpy as np
import pandas as pd
from tqdm import tqdm

from grounder.args import ArgsError, arg, exit_with_error, parse_config

PROG = "python benchmarks/wording_factors.py"
SPLITS = ("suite", "train", "heldout")
PARTS = ("template", "noun", "term")


@dataclass
class Config:
    """Arguments of ``python benchmarks/wording_factors.py`` (each field is a flag)."""

    tasks: str = arg("vl_think", "comma-separated VL-Think tasks and/or groups")
    policies: str = arg("prior,grounder", "evaluator command policies (grounder.evaluate)")
    policy_model: str = arg("embedded", "the command policy's base model (grounder.evaluate's "
                            "--policy_model: embedded, embedded-v2, a folder, ...)")
    policy_adapter: str | None = arg(None, "the grounder's adapter (default: the shipped one)")
    seeds: str = arg("0,1,2", "evaluation seeds (the evaluator's episodes)")
    episodes: int = arg(10, "episodes per task and evaluation seed")
    frames: str = arg("data/warm_start/first_frames_eval.npz",
                      "cache of the rendered first frames")
    out: str = arg("benchmarks/results/wording_factors", "output folder")


def _rng(spec, part: str, split: str) -> np.random.Generator:
    key = hashlib.sha1(f"wording/{part}/{split}/{spec.task}".encode()).digest()
    return np.random.default_rng([int.from_bytes(key[:4], "little"), int(spec.seed)])


def _pick(rng: np.random.Generator, options) -> str:
    return options[int(rng.integers(len(options)))]


def parts(spec, template_split: str, noun_split: str, term_split: str) -> tuple[str, str, str]:
    """``(template, noun phrase, term)`` of ``spec``'s instruction with each part from its
    split; each part is drawn from the episode and its split alone, so that two cells
    that share a part's split share its text."""
    from grounder.envs.phrasing import (
        INSTRUCTION_TEMPLATES,
        TARGET_NOUNS,
        suite_nouns,
        suite_templates,
        terms,
        vocabulary_of,
    )

    templates = {"suite": suite_templates()[:1], **INSTRUCTION_TEMPLATES}
    nouns = suite_nouns(spec.task) if noun_split == "suite" else TARGET_NOUNS[noun_split][
        spec.task]
    return (_pick(_rng(spec, "template", template_split), templates[template_split]),
            _pick(_rng(spec, "noun", noun_split), nouns),
            _pick(_rng(spec, "term", term_split),
                  terms(term_split, vocabulary_of(spec.task), spec.target.name)))


def wording(spec, template_split: str, noun_split: str, term_split: str) -> str:
    """``spec``'s instruction with each part from its split (:func:`parts`)."""
    template, noun, term = parts(spec, template_split, noun_split, term_split)
    # the suite's template names the object bare ("put carrot on ..."), as the benchmark
    obj = "carrot" if template_split == "suite" else "the carrot"
    return template.format(object=obj, target=noun.format(c=term))


def effects(summary: pd.DataFrame) -> pd.DataFrame:
    """Per policy and part: the mean share naming the target with that part held out and
    with it from the train split (averaged over the other parts' splits and the tasks),
    and the difference."""
    rows = []
    for policy, g in summary.groupby("policy"):
        for part in PARTS:
            means = g.groupby(part).names_target.mean()
            rows.append({"policy": policy, "part": part, "train": means["train"],
                         "heldout": means["heldout"], "suite": means["suite"],
                         "heldout_minus_train": means["heldout"] - means["train"]})
    return pd.DataFrame(rows)


def plot(summary: pd.DataFrame, path) -> None:
    """The share naming the target per cell (template x noun, one panel per term split
    and policy)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    cells = summary.groupby(["policy", *PARTS]).names_target.mean().reset_index()
    policies = list(dict.fromkeys(cells.policy))
    fig, axes = plt.subplots(len(policies), 3, figsize=(12, 3.4 * len(policies)),
                             squeeze=False)
    for r, policy in enumerate(policies):
        for c, term in enumerate(SPLITS):
            grid = (cells[(cells.policy == policy) & (cells.term == term)]
                    .pivot(index="template", columns="noun", values="names_target")
                    .reindex(index=SPLITS, columns=SPLITS))
            sns.heatmap(100 * grid, annot=True, fmt=".0f", vmin=0, vmax=100, cmap="viridis",
                        cbar=c == 2, ax=axes[r, c])
            axes[r, c].set(title=f"{policy}: term from {term}", xlabel="noun phrase from",
                           ylabel="template from")
    fig.suptitle("Commands that name the target rightly (%), by the split of each part")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    import torch

    from grounder.envs import VL_THINK
    from grounder.evaluate import (
        EvalConfig,
        check_policy_model,
        check_policy_name,
        make_policy,
    )
    from grounder.policy.prior_commands import names_target
    from grounder.recipes.warm_start import first_frames
    from grounder.results import save_csvs

    a = parse_config(Config, argv, PROG, __doc__)
    torch.set_num_threads(1)
    cfg = EvalConfig(tasks=a.tasks, policies=a.policies, seeds=a.seeds, episodes=a.episodes,
                     policy_model=a.policy_model, policy_adapter=a.policy_adapter)
    try:  # bad input: one line, exit 2, before any rendering
        tasks = cfg.task_names()
        seeds = cfg.seed_list()
        cfg.check_episodes()
        for name in a.policies.split(","):
            check_policy_name(name)
        check_policy_model(a.policy_model)
        if not set(tasks) <= set(VL_THINK):
            raise ValueError(f"--tasks: VL-Think tasks only, not "
                             f"{', '.join(sorted(set(tasks) - set(VL_THINK)))}")
    except (ArgsError, ValueError) as err:
        exit_with_error(PROG, str(err))
    specs, spec_seeds = [], []
    for task in tasks:
        for seed in seeds:
            episodes = cfg.episode_specs(task, seed)
            specs += episodes
            spec_seeds += [seed] * len(episodes)
    # One evaluation seed per generate call, as the evaluator does.
    by_seed = {seed: [i for i, s in enumerate(spec_seeds) if s == seed] for seed in seeds}
    frames = first_frames(specs, a.frames)
    cells = list(itertools.product(SPLITS, repeat=3))
    rows = []
    for name in a.policies.split(","):
        source = make_policy(name, cfg)
        for cell in tqdm(cells, desc=name, unit="cell"):
            worded = [dataclasses.replace(s, instruction=wording(s, *cell)) for s in specs]
            for seed, idx in by_seed.items():
                commands = source.commands([worded[i] for i in idx], frames[idx], seed)
                for i, command in zip(idx, commands):
                    spec = specs[i]
                    rows.append({"policy": name, "task": spec.task, "eval_seed": seed,
                                 "episode": spec.seed, **dict(zip(PARTS, cell)),
                                 "instruction": worded[i].instruction, "command": command,
                                 "names_target": names_target(command, spec)})
    df = pd.DataFrame(rows)
    summary = (df.groupby(["policy", *PARTS, "task"]).names_target.mean().reset_index())
    eff = effects(summary)
    out = save_csvs(a.out, {"wording_factors.csv": df, "wording_factors_summary.csv": summary,
                            "wording_factors_effects.csv": eff})
    plot(summary, out / "wording_factors.png")
    with pd.option_context("display.width", 200):
        print(eff.round(3).to_string(index=False))
        corners = summary[summary[list(PARTS)].nunique(axis=1).eq(1)]
        print(corners.groupby(["policy", "template"]).names_target.mean().unstack().round(3))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
