"""What the embedded tiny grounder writes before GRPO: contract, dimensions, grounding.

    python benchmarks/grounder_prior.py --scenes 40 --samples 4

On ``--scenes`` held-out episodes per task (test split, the evaluator's seeds for
evaluation seed 0 and its starts: VL-Think grasped, RL4VLA pick) the policy samples
``--samples`` commands per scene at the evaluator's settings (temperature 0.6, top_p
0.95, top_k 20), for each prompt set with thinking off (``--thinking off,on`` adds thinking), and for a
GRPO adapter (``--adapter``, with its own prompt settings). Every command is read back with the prior sampler's
vocabulary (:mod:`grounder.policy.prior_commands`):

- ``fallback``: which ``<answer>`` contract rule produced it (None = a proper answer);
- ``dimension``: concept / colour / position / colour_position / shape / description /
  other (:func:`classify_command`);
- grounding: whether the colour / position / shape word of the target phrase (and the
  source's position when two objects are on the table) is the true target's, with the
  accuracy of picking a scene item at random as chance (:func:`grounding_check`);
- ``truthful``: the target phrase is correct as a whole (concept named, description
  exact, or every attribute word right);
- ``layout_accuracy`` (thinking on): the share of the scene's ``colour shape place``
  entries that the ``<think>`` block states exactly — read from the image or not at all
  (its chance: the same text scored against another scene of the task);
- ``think_target_ok`` / ``answer_follows_think`` (thinking on): whether the block's closing
  ``target: colour shape place`` is the scene's, and whether the answer's place word
  repeats that place (the two hops from layout to command);
- ``target_copies_listing`` (thinking on): where the block's target colour and shape
  name exactly one entry of its own listing, whether the target's place is that entry's
  (the copy from layout to target line, whatever the image; chance about 1/3).

The same is measured on commands drawn from the prior sampler itself (``policy=sampler``,
the distribution the warm start imitates: its accuracy is 1 by construction). Writes
``grounder_prior.csv`` (one row per command), ``grounder_prior_summary.csv`` (per family),
``grounder_prior_by_task.csv`` (the same per task) and ``grounder_prior.png`` under
``--out``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from grounder.args import ArgsError, arg, parse_config

PROG = "python benchmarks/grounder_prior.py"


@dataclass
class Config:
    """Arguments of ``python benchmarks/grounder_prior.py`` (each field is a flag)."""

    tasks: str = arg("vl_think,rl4vla", "comma-separated tasks and/or groups")
    scenes: int = arg(40, "test-split scenes per task")
    samples: int = arg(4, "commands per scene")
    prompt_sets: str = arg("guided,simple", "comma-separated prompt sets of the policy")
    model: str = arg("embedded", "policy model (default: shipped)")
    adapter: str | None = arg(None, "also measure this GRPO LoRA adapter (rows "
                              "policy=grounder)")
    thinking: str = arg("off", "comma-separated: off (answer only), on (<think> first)")
    frames: str = arg("data/warm_start/first_frames_test.npz",
                      "cache of the rendered first frames")
    describe: bool = arg(False, "also measure the alignment task: image + describe request "
                         "-> layout (writes grounder_prior_describe.csv)")
    batch: int = arg(8, "scenes per generate call")
    seed: int = arg(0, "sampling seed of the policy and of the prior sampler")
    out: str = arg("benchmarks/results", "folder of the grounder_prior*.csv tables and "
                   "figures")

    def check(self) -> None:
        """Bad input -> :class:`grounder.args.ArgsError`."""
        bad = set(self.thinking.split(",")) - {"off", "on"}
        if bad:
            raise ArgsError(f"--thinking takes off and/or on, got {', '.join(sorted(bad))}")

ATTRIBUTES = ("colour", "position", "shape", "source_position")


def describe_layouts(policy, specs: list, others: list, frames: np.ndarray, samples: int,
                     batch: int, seed: int) -> pd.DataFrame:
    """The alignment task of the warm start on held-out scenes: the image and
    :data:`~grounder.recipes.warm_start.DESCRIBE_REQUEST` in, the layout out, sampled at
    the policy's settings; one row per sample with its layout accuracy against the scene
    and against ``others[i]``, another scene of the task (what ignoring the image
    scores)."""
    from grounder.policy.prior_commands import layout_accuracy
    from grounder.recipes.warm_start import DESCRIBE_REQUEST, DescribePolicy

    describer = DescribePolicy(policy.model, policy.tokenizer, policy.image_processor,
                               config=policy.config)
    rows = []
    for lo in range(0, len(specs), batch):
        chunk = specs[lo: lo + batch]
        outs = describer.generate(frames[lo: lo + batch], [DESCRIBE_REQUEST] * len(chunk),
                                  num_return_sequences=samples, seed=seed, count=False)
        for k, o in enumerate(outs):
            i = lo + k // samples
            rows.append({"task": specs[i].task, "family": specs[i].family,
                         "episode": specs[i].seed, "completion": o.completion,
                         "layout_ok": layout_accuracy(o.completion, specs[i]),
                         "layout_ok_other": layout_accuracy(o.completion, others[i])})
    return pd.DataFrame(rows)


def think_target_checks(completion: str, command: str, spec) -> dict:
    """For a ``<think>`` block: is its closing ``target: colour shape place`` the scene's
    (``think_target_ok``), and does the answer's place word, when it has one, repeat that
    place (``answer_follows_think``)? None where they do not apply."""
    import re

    from grounder.policy.prior_commands import (
        LAYOUT_PLACES,
        POSITION_VOCAB,
        canonical_entry,
        read_think,
        scene_layout,
        split_layout_entry,
        think_block,
    )

    think = think_block(completion)
    read = read_think(think) if think is not None else None
    if read is None:
        return {"think_target_ok": None if think is None else False,
                "answer_follows_think": None, "target_copies_listing": None}
    listed, said = read
    ok = canonical_entry(said) == scene_layout(spec).rsplit("target: ", 1)[1]
    placed = [w for w in POSITION_VOCAB if re.search(rf"\b{w}\b", command)]
    follows = said.endswith(LAYOUT_PLACES[POSITION_VOCAB[placed[0]]]) if placed else None

    name, place = split_layout_entry(said)
    same = [p for n, p in listed if n == name]
    copies = same[0] == place if len(same) == 1 and place is not None else None
    return {"think_target_ok": ok, "answer_follows_think": follows,
            "target_copies_listing": copies}


def same_task_neighbours(specs: list) -> list:
    """For each scene, another scene of its task (the next one, cyclically): the layout a
    policy that ignores its image would score against."""
    by_task: dict[str, list[int]] = {}
    for i, s in enumerate(specs):
        by_task.setdefault(s.task, []).append(i)
    out = [None] * len(specs)
    for same in by_task.values():
        for k, i in enumerate(same):
            out[i] = specs[same[(k + 1) % len(same)]]
    return out


def think_layout_ok(completion: str, spec) -> float | None:
    """Share of the scene's layout entries the ``<think>`` block states (None without
    one): :func:`grounder.policy.prior_commands.layout_accuracy`."""
    from grounder.policy.prior_commands import layout_accuracy, think_block

    think = think_block(completion)
    return layout_accuracy(think, spec) if think is not None else None


def command_row(command: str, spec, fallback: str | None) -> dict:
    """The read-back of one command about ``spec``."""
    from grounder.policy.prior_commands import (
        chance_of,
        classify_command,
        grounding_check,
        names_target,
    )

    dim = classify_command(command, spec)
    checks = grounding_check(command, spec)
    truthful = names_target(command, spec)
    row = {"command": command, "fallback": fallback or "answer", "dimension": dim,
           "truthful": truthful}
    for a in ATTRIBUTES:
        ok = checks.get(a)
        row[f"{a}_used"] = ok is not None
        row[f"{a}_ok"] = np.nan if ok is None else float(ok)
        row[f"{a}_chance"] = chance_of(a, spec) if a in checks else np.nan
    return row


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_config(Config, argv, PROG, __doc__)
    import torch

    torch.set_num_threads(1)
    from grounder.envs import resolve_tasks
    from grounder.policy import PolicyConfig, load_policy
    from grounder.policy.prior_commands import prior_commands
    from grounder.recipes.warm_start import episode_specs, first_frames

    tasks = resolve_tasks(a.tasks)
    specs = episode_specs(tasks, a.scenes, 0, split="test")
    frames = first_frames(specs, a.frames)
    others = same_task_neighbours(specs)
    rows: list[dict] = []
    runs = [("embedded", ps, th == "on", None) for ps in a.prompt_sets.split(",")
            for th in a.thinking.split(",")]
    if a.adapter:
        runs.append(("grounder", "guided", None, a.adapter))  # the adapter's own settings
    for who, prompt_set, thinking, adapter in runs:
        extra = {} if adapter else {"prompt_set": prompt_set, "thinking": thinking}
        policy = load_policy(PolicyConfig(model=a.model, adapter=adapter, **extra))
        prompt_set, thinking = policy.config.prompt_set, policy.config.thinking
        t0 = time.perf_counter()
        for lo in tqdm(range(0, len(specs), a.batch), desc=f"generate {prompt_set}"):
            chunk = specs[lo: lo + a.batch]
            outs = policy.generate(frames[lo: lo + a.batch], [s.instruction for s in chunk],
                                   num_return_sequences=a.samples, seed=a.seed)
            for k, o in enumerate(outs):
                spec = chunk[k // a.samples]
                other = others[lo + k // a.samples]
                rows.append({"policy": who, "prompt_set": prompt_set, "thinking": thinking,
                             "task": spec.task, "family": spec.family, "episode": spec.seed,
                             "sample": k % a.samples, "well_formed": o.parsed.well_formed,
                             "completion": o.completion,
                             "layout_ok": think_layout_ok(o.completion, spec),
                             "layout_ok_other": think_layout_ok(o.completion, other),
                             **think_target_checks(o.completion, o.command, spec),
                             **command_row(o.command, spec, o.parsed.fallback)})
        seconds = time.perf_counter() - t0
        print(f"{who} {prompt_set} thinking={thinking}: {policy.counter.summary()}  "
              f"({seconds:.0f} s, {seconds / (len(specs) * a.samples) * 1000:.0f} ms/command)")
    for prompt_set in a.prompt_sets.split(","):  # the prior sampler itself, once per set
        for spec in specs:
            for k, (command, _) in enumerate(prior_commands(spec, a.samples, a.seed, prompt_set)):
                rows.append({"policy": "sampler", "prompt_set": prompt_set,
                             "thinking": False, "task": spec.task,
                             "family": spec.family, "episode": spec.seed, "sample": k,
                             "well_formed": True, "completion": f"<answer>{command}</answer>",
                             "layout_ok": None, "layout_ok_other": None,
                             "think_target_ok": None, "answer_follows_think": None,
                             "target_copies_listing": None,
                             **command_row(command, spec, None)})
    df = pd.DataFrame(rows)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.describe:
        described = describe_layouts(policy, specs, others, frames, a.samples, a.batch,
                                     a.seed)
        described.to_csv(out / "grounder_prior_describe.csv", index=False)
        print("alignment task (describe the image):",
              described.groupby("family")[["layout_ok", "layout_ok_other"]].mean().round(3)
              .to_dict("index"))
    df.to_csv(out / "grounder_prior.csv", index=False)
    summary = summarize(df)
    summary.to_csv(out / "grounder_prior_summary.csv", index=False)
    summarize(df, "task").to_csv(out / "grounder_prior_by_task.csv", index=False)
    with pd.option_context("display.width", 200, "display.max_rows", 200):
        print(summary.to_string(index=False))
    plot(df, summary, out / "grounder_prior.png")


def summarize(df: pd.DataFrame, level: str = "family") -> pd.DataFrame:
    """Long table: (policy, prompt_set, thinking, ``level``, metric, value, chance, n), with
    ``level`` ``family`` or ``task``."""
    recs = []
    for (policy, prompt_set, thinking, group), g in df.groupby(
            ["policy", "prompt_set", "thinking", level]):
        base = {"policy": policy, "prompt_set": prompt_set, "thinking": thinking,
                level: group}
        recs.append({**base, "metric": "answer_rate", "value": (g.fallback == "answer").mean(),
                     "chance": np.nan, "n": len(g)})
        recs.append({**base, "metric": "truthful", "value": g.truthful.mean(),
                     "chance": np.nan, "n": len(g)})
        if g.layout_ok.notna().any():  # thinking on: is the <think> layout the scene's?
            recs.append({**base, "metric": "layout_accuracy", "value": g.layout_ok.mean(),
                         "chance": g.layout_ok_other.mean(),
                         "n": int(g.layout_ok.notna().sum())})
        for metric in ("think_target_ok", "answer_follows_think", "target_copies_listing"):
            known = g[metric].dropna()
            if len(known):
                recs.append({**base, "metric": metric, "value": known.astype(float).mean(),
                             "chance": np.nan, "n": len(known)})
        for dim, share in g.dimension.value_counts(normalize=True).items():
            recs.append({**base, "metric": f"dim_{dim}", "value": share, "chance": np.nan,
                         "n": len(g)})
        for attr in ATTRIBUTES:
            # Only where the attribute is informative (a single plate is always 'middle').
            used = g[g[f"{attr}_used"] & (g[f"{attr}_chance"] < 1)]
            if len(used):
                recs.append({**base, "metric": f"acc_{attr}", "value": used[f"{attr}_ok"].mean(),
                             "chance": used[f"{attr}_chance"].mean(), "n": len(used)})
    return pd.DataFrame(recs)


def plot(df: pd.DataFrame, summary: pd.DataFrame, path: Path) -> None:
    """Dimension shares (model vs sampler) and grounding accuracy vs chance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5))
    guided = df[df.prompt_set == "guided"].assign(
        who=lambda d: d.policy + np.where(d.thinking, " (think)", "") + " / " + d.family)
    shares = (guided.groupby("who").dimension.value_counts(normalize=True)
              .rename("share").reset_index())
    order = ["concept", "colour", "position", "colour_position", "shape", "description",
             "other"]
    sns.barplot(data=shares, x="dimension", y="share", hue="who", order=order, ax=axes[0])
    axes[0].set(title="guided prompt: dimensions of the commands", ylabel="share")
    axes[0].tick_params(axis="x", rotation=30)
    acc = summary[(summary.policy != "sampler") & (summary.prompt_set == "guided")
                  & summary.metric.str.startswith("acc_")].copy()
    acc["attribute"] = acc.metric.str.removeprefix("acc_") + " / " + acc.family
    acc["kind"] = acc.policy + np.where(acc.thinking, " (think)", "")
    chance = acc.drop_duplicates("attribute").assign(kind="chance", value=acc.chance)
    long = pd.concat([acc, chance]).assign(v=lambda d: d.value)
    sns.barplot(data=long, x="attribute", y="v", hue="kind", ax=axes[1])
    axes[1].set(title="grounding accuracy of the command policy (guided)",
                ylabel="word matches the true target", ylim=(0, 1))
    axes[1].tick_params(axis="x", rotation=30)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
