"""Does a tiny grounder use its image? Feature scale, feature variation, and the loss test.

    python benchmarks/grounder_vision_use.py embedded runs/warm_start/step_2000 init:qwen3_vl

For each model (``embedded`` = the shipped grounder, a saved warm-start folder, or
``init:KIND`` = a random-init model of the shipped size), on train-split first frames of
the VL-Think family (``data/warm_start/first_frames_train.npz``, the warm start's cache):

- ``feature_norm`` / ``text_norm``: mean norm of the image features the language model
  receives (the patch merger's output) and of its text-token embeddings;
- ``across_images`` / ``across_positions``: the features' standard deviation across
  images (same token) and across the 25 token positions (same image), relative to their
  norm — how much of what the language model sees is not a constant vector;
- ``probe_left_colour``: 3-fold accuracy of a logistic regression that reads the colour
  of the left board from the standardised features (``probe_majority``: majority class) —
  whether the information is there at all;
- ``loss_true`` / ``loss_shuffled`` / ``loss_black``: the warm start's completion loss on
  the same batches with each row's own frame, another row's frame, or a black frame —
  the direct test: a policy that uses the image has ``loss_true < loss_shuffled``;
- ``think_true`` / ``think_shuffled``: the same test on thinking-on rows, whose
  completion starts with the scene's layout (``<think>purple arrow left; …``):
  the colour and shape words at each place can only come from the image;
- ``hop_accuracy`` (``hop_chance``): the second hop from layout to command, teacher-forced.
  Given the thinking prompt and a ``<think>`` block that holds the scene's true layout up
  to ``target: blue arrow``, does the model rank the target's true place word
  (``middle``) above the other items' places? It reads the place from its own text, so
  this is the copy a thinking policy must make before its answer can name a position.
  ``hop_swapped``: the same with the listing's boards moved to other places than the
  image shows (chance ``hop_chance``): the copy alone, which the image cannot answer.

``--split test`` (default) measures on held-out scenes (the evaluator's test split),
``--split train`` on the warm start's own scenes.

Writes ``grounder_vision_use.csv`` and ``grounder_vision_use.png`` under ``--out``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import arg, exit_with_error, parse_config

PROG = "python benchmarks/grounder_vision_use.py"
VL_THINK_TASKS = ("arrow", "color", "shape", "traffic", "weather", "laundry", "public_info")


@dataclass
class Config:
    """Arguments of ``python benchmarks/grounder_vision_use.py MODEL [MODEL ...]`` (each
    field but ``models``, the positional arguments, is a flag)."""

    models: list[str] = field(metadata={"help": "embedded, a model folder, or init:KIND",
                                        "positional": True, "nargs": "+"})
    scenes: int = arg(120, "scenes per task")
    split: str = arg("test", "episode split of the scenes", choices=("test", "train"))
    batches: int = arg(6, "loss-test batches of 16 rows")
    frames: str | None = arg(None, "first-frame cache (default: "
                             "data/warm_start/first_frames_SPLIT.npz)")
    seed: int = arg(0, "seed of the measurements' random draws")
    out: str = arg("benchmarks/results", "folder of grounder_vision_use.csv and .png")


def load(name: str):
    """(model, tokenizer, image_processor) of a model argument."""
    from dataclasses import replace

    from grounder.policy.vlm import EMBEDDED_DIR, EMBEDDED_MODELS, load_embedded
    from grounder.recipes.warm_start import WarmStartConfig, build_fresh_model

    if name.startswith("init:"):  # the shipped shape, as the warm start builds it
        shape = WarmStartConfig.from_saved(EMBEDDED_DIR)
        return build_fresh_model(replace(shape, kind=name.split(":", 1)[1]))
    return load_embedded(EMBEDDED_MODELS.get(name, name))


def hop_accuracy(model, policies, specs, frames: np.ndarray, rows: int = 96,
                 seed: int = 0, layout_order: str = "colour_shape",
                 swapped: bool = False) -> tuple[float, float]:
    """(accuracy, chance) of ranking the target's place word first after a true-layout
    ``<think>`` prefix (see the module docstring); VL-Think scenes with several boards.
    ``swapped``: the prefix lists the boards at other places than the image shows
    (:func:`grounder.recipes.warm_start.swap_places`), so the place can only be copied
    from the listing."""
    import torch

    from grounder.policy.prior_commands import LAYOUT_PLACES, scene_layout
    from grounder.recipes import warm_start as ws

    policy = policies[("guided", True)]
    tok = policy.tokenizer
    rng = np.random.default_rng(seed)
    picks = [i for i in rng.permutation(len(specs))
             if len({it.position for it in specs[i].items if it.kind == "board"}) > 1][:rows]
    hits, chance = [], []
    with torch.no_grad():
        for i in picks:
            spec = specs[int(i)]
            if swapped:
                spec = ws.swap_places(spec, rng)
            truth = LAYOUT_PLACES[spec.target.position]
            prefix = "<think>" + scene_layout(spec, order=layout_order).removesuffix(
                " " + truth)
            places = sorted({LAYOUT_PLACES[it.position] for it in spec.items
                             if it.kind == "board"})
            completions = [f"{prefix} {p}" for p in places]
            batch = ws.build_batch(policies, np.repeat(frames[i:i + 1], len(places), 0),
                                   [spec.instruction] * len(places),
                                   [("guided", True)] * len(places), completions)
            logits = model(**{k: v for k, v in batch.items() if k != "labels"}).logits
            logp = torch.log_softmax(logits[:, :-1].float(), -1)
            target = batch["labels"][:, 1:]
            scores = []
            for j, p in enumerate(places):
                n = len(tok(" " + p, add_special_tokens=False)["input_ids"])
                pos = (target[j] != -100).nonzero().flatten()[-1 - n:-1]  # before the eos
                scores.append(float(logp[j, pos, target[j, pos]].sum()))
            hits.append(places[int(np.argmax(scores))] == truth)
            chance.append(1 / len(places))
    return float(np.mean(hits)), float(np.mean(chance))


def measure(name: str, specs, frames: np.ndarray, batches: int, seed: int) -> dict:
    """One row of the table for one model."""
    import torch
    from sklearn.linear_model import LogisticRegression
    from sklearn.model_selection import cross_val_score

    from grounder.policy.vlm import CommandPolicy, PolicyConfig, warm_start_config
    from grounder.recipes import warm_start as ws

    model, tok, ip = load(name)
    model.eval()
    # model=name: the prompt carries the prior rules this model was trained with
    policies = {(ps, th): CommandPolicy(model, tok, ip, config=PolicyConfig(
                    model=name, prompt_set=ps, thinking=th))
                for ps in ("guided", "simple") for th in (False, True)}
    feats = ws.frame_features(model, policies[("guided", False)], frames)
    norm = np.linalg.norm(feats, axis=-1).mean()
    text = float(model.get_input_embeddings().weight.detach().norm(dim=-1).mean())
    y = [next(i.colour for i in s.items if i.kind == "board" and i.position == "left")
         for s in specs]
    x = feats.reshape(len(feats), -1)
    x = (x - x.mean(0)) / (x.std(0) + 1e-6)
    probe = cross_val_score(LogisticRegression(max_iter=300, C=0.1), x, y, cv=3).mean()
    rng = np.random.default_rng(seed)
    # (test, share of thinking rows, frames the rows are scored with)
    tests = (("loss", 0.0, ("true", "shuffled", "black")), ("think", 1.0, ("true", "shuffled")))
    losses = {f"{test}_{kind}": [] for test, _, kinds in tests for kind in kinds}
    with torch.no_grad():
        for _ in range(batches):
            for test, think, kinds in tests:
                idx, keys, completions, _ = ws.sample_rows(specs, rng, 16, 0.2, think)
                instructions = [specs[int(i)].instruction for i in idx]
                views = {"true": frames[idx], "shuffled": frames[np.roll(idx, 1)],
                         "black": np.zeros_like(frames[idx])}
                for kind in kinds:
                    batch = ws.build_batch(policies, views[kind], instructions, keys,
                                           completions)
                    losses[f"{test}_{kind}"].append(ws.completion_loss(model, batch)[0].item())
    saved = warm_start_config(name) or {}  # the layout's word order the model was taught
    order = saved.get("layout_order", "colour_shape")
    hop, hop_chance = hop_accuracy(model, policies, specs, frames, seed=seed,
                                   layout_order=order)
    hop_swapped, _ = hop_accuracy(model, policies, specs, frames, seed=seed,
                                  layout_order=order, swapped=True)
    return {"model": name, "feature_norm": norm, "text_norm": text,
            "hop_accuracy": hop, "hop_chance": hop_chance, "hop_swapped": hop_swapped,
            "across_images": float(np.linalg.norm(feats.std(0), axis=-1).mean() / norm),
            "across_positions": float(np.linalg.norm(feats.std(1), axis=-1).mean() / norm),
            "probe_left_colour": float(probe),
            "probe_majority": float(pd.Series(y).value_counts(normalize=True).iloc[0]),
            **{k: float(np.mean(v)) for k, v in losses.items()}}


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_config(Config, argv, PROG, __doc__)
    from grounder.policy.tiny import TINY_KINDS
    from grounder.policy.vlm import EMBEDDED_MODELS

    for name in a.models:
        if name.startswith("init:") and name[5:] not in TINY_KINDS:
            exit_with_error(PROG, f"{name}: choose init:KIND with KIND in "
                                  f"{', '.join(TINY_KINDS)}")
        if not name.startswith("init:") and name not in EMBEDDED_MODELS and not (
                Path(name) / "config.json").is_file():
            exit_with_error(PROG, f"no saved model at {name} (config.json missing)")
    import torch
    from tqdm import tqdm

    from grounder.recipes.warm_start import episode_specs, first_frames

    torch.set_num_threads(2)
    specs = episode_specs(VL_THINK_TASKS, a.scenes, split=a.split)
    frames = first_frames(specs, a.frames or f"data/warm_start/first_frames_{a.split}.npz",
                          progress=False)
    df = pd.DataFrame([measure(m, specs, frames, a.batches, a.seed)
                       for m in tqdm(a.models, desc="models")])
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "grounder_vision_use.csv", index=False)
    with pd.option_context("display.width", 200):
        print(df.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    plot(df, out / "grounder_vision_use.png")


def plot(df: pd.DataFrame, path: Path) -> None:
    """Feature variation and the loss test per model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    fig, axes = plt.subplots(1, 2, figsize=(15, 4.5))
    var = df.melt(id_vars="model", value_vars=["across_images", "across_positions"],
                  var_name="variation", value_name="relative std")
    sns.barplot(data=var, x="model", y="relative std", hue="variation", ax=axes[0])
    axes[0].set(title="image features: variation / norm", yscale="log")
    loss = df.melt(id_vars="model", value_vars=["loss_true", "loss_shuffled", "loss_black",
                                                "think_true", "think_shuffled"],
                   var_name="rows / frames", value_name="completion loss")
    sns.barplot(data=loss, x="model", y="completion loss", hue="rows / frames", ax=axes[1])
    axes[1].set(title="loss test: own frame vs another row's vs black")
    for ax in axes:
        ax.tick_params(axis="x", rotation=20)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
