"""How much of the scene can the tiny grounder's vision tower carry, at which resolution?

    python benchmarks/grounder_vision_features.py --image-sides 84,112,140

The embedded grounder reads 128 px camera frames through a small Qwen2-VL vision tower,
pretrained to name each board's colour and shape and then frozen (its language model is
trained on its features). This benchmark asks how much of the layout such a tower's
features carry on held-out VL-Think first frames, at each model image side:

- ``pixels``: the frame itself, average-pooled to 21 x 21 x 3;
- ``shipped grounder``: the image features the shipped grounder's language model receives;
- ``supervised tower, S px``: a fresh tower of the shipped shape (or ``--vision-dim`` /
  ``--vision-depth``) reading S px images (S/14 x S/14 patches, merged 2 x 2), trained on
  train-split frames with linear heads to name the colour and the shape of the board at
  each place (left / middle / right): the grounder's vision pretraining stage.

For every feature set a linear probe (a ridge classifier on standardised inputs) is fitted
on the train-split frames and scored on the held-out ones, for each of the six attributes;
the table gives its accuracy beside the majority class. Writes
``grounder_vision_features.csv`` / ``.png`` under ``--out``; ``--save DIR`` also saves the
grounder with the first side's pretrained tower (its language model still at random init)
where ``python -m grounder.recipes.warm_start --init DIR`` starts from it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import ArgsError, ThreadArgs, arg, parse_config
from grounder.recipes.warm_start import BOARD_ATTRIBUTES
from grounder.results import save_csvs

PROG = "python benchmarks/grounder_vision_features.py"

# In the order the recorded results used (the probe's CV folds follow it).
VL_THINK_TASKS = ("arrow", "color", "shape", "traffic", "weather", "laundry", "public_info")


@dataclass
class Config(ThreadArgs):
    """Arguments of ``python benchmarks/grounder_vision_features.py`` (each field is a
    flag)."""

    train_scenes: int = arg(300, "train scenes per task")
    train_first_seed: int = arg(0, "first episode seed of the train scenes")
    train_frames: str = arg("data/warm_start/first_frames_train.npz",
                            "cache of the train scenes' first frames (rendered if missing)")
    test_scenes: int = arg(40, "held-out scenes per task")
    steps: int = arg(1500, "vision pretraining steps")
    seed: int = arg(0, "seed of the fresh grounder and of its vision pretraining")
    out: str = arg("benchmarks/results/grounder_vision_resolution",
                   "folder of grounder_vision_features.csv and .png")
    save: str | None = arg(None, "save the grounder with the first side's pretrained tower "
                           "here (warm_start --init)")
    image_sides: str = arg("84", "comma-separated model image sides to pretrain a tower at "
                           "(multiples of 28: 84 -> 9 image tokens, 112 -> 16, 140 -> 25)")
    vision_dim: int = arg(0, "vision tower width (0: the shipped grounder's)")
    vision_depth: int = arg(0, "vision tower blocks (0: the shipped grounder's)")

    def sides(self) -> list[int]:
        """The ``--image-sides`` as integers."""
        return [int(x) for x in self.image_sides.split(",") if x.strip()]

    def check(self) -> None:
        """Bad input -> :class:`grounder.args.ArgsError`."""
        if min(self.train_scenes, self.test_scenes, self.steps) < 1:
            raise ArgsError("--train-scenes, --test-scenes and --steps must be >= 1")
        if self.train_first_seed < 0:
            raise ArgsError(f"--train-first-seed must be >= 0, got {self.train_first_seed}")
        try:
            sides = self.sides()
        except ValueError:
            raise ArgsError(f"--image-sides must be comma-separated integers, got "
                            f"{self.image_sides!r}") from None
        if not sides or any(s < 56 or s % 28 for s in sides):
            raise ArgsError(f"--image-sides must be multiples of 28 (>= 56), got "
                            f"{self.image_sides!r}")
        if self.vision_dim < 0 or self.vision_depth < 0 or self.vision_dim % 2:
            raise ArgsError("--vision-dim must be an even number >= 0 and --vision-depth >= 0")


def pooled_pixels(frames: np.ndarray, side: int = 21) -> np.ndarray:
    """Frames average-pooled to ``side`` x ``side`` x 3, flattened."""
    n, h, w, _ = frames.shape
    k = h // side
    crop = frames[:, : k * side, : k * side].astype(np.float32) / 255.0
    return crop.reshape(n, side, k, side, k, 3).mean((2, 4)).reshape(n, -1)


def probe_table(train: dict[str, np.ndarray], y_train: pd.DataFrame,
                test: dict[str, np.ndarray], y_test: pd.DataFrame,
                test_tasks: Sequence[str]) -> pd.DataFrame:
    """Held-out accuracy of a standardised linear probe (ridge classifier) per feature set
    and attribute, over all held-out frames (``task`` "all") and per task of
    ``test_tasks`` (one per test row): fitted on ``train[name]`` / ``y_train``, scored on
    ``test[name]`` / ``y_test``; with the held-out majority class."""
    from sklearn.linear_model import RidgeClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    tasks = np.asarray(test_tasks)
    groups = {"all": np.ones(len(tasks), bool)} | {t: tasks == t for t in dict.fromkeys(tasks)}
    rows = []
    for name in train:
        for a in BOARD_ATTRIBUTES:
            clf = make_pipeline(StandardScaler(), RidgeClassifier(alpha=100.0))
            clf.fit(train[name], y_train[a])
            right = clf.predict(test[name]) == y_test[a].to_numpy()
            for task, rows_of in groups.items():
                truth = y_test[a][rows_of]
                rows.append({"features": name, "attribute": a, "task": task,
                             "accuracy": float(right[rows_of].mean()),
                             "majority": float(truth.value_counts(normalize=True).iloc[0])})
    return pd.DataFrame(rows)


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_config(Config, argv, PROG, __doc__)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    from grounder.policy.vlm import EMBEDDED_DIR, CommandPolicy, PolicyConfig, load_embedded
    from grounder.recipes.warm_start import (
        WarmStartConfig,
        board_labels,
        build_fresh_model,
        episode_specs,
        first_frames,
        frame_features,
        pretrain_vision_tower,
    )

    a.set_threads()
    train = episode_specs(VL_THINK_TASKS, a.train_scenes, a.train_first_seed, split="train")
    test = episode_specs(VL_THINK_TASKS, a.test_scenes, split="test")
    train_frames = first_frames(train, a.train_frames, progress=False)
    test_frames = first_frames(test, "data/warm_start/first_frames_test.npz", progress=False)
    y_train, y_test = board_labels(train), board_labels(test)

    def features(model, policy) -> tuple[np.ndarray, np.ndarray]:
        return tuple(frame_features(model, policy, f).reshape(len(f), -1)
                     for f in (train_frames, test_frames))

    shipped, tok, ip = load_embedded(EMBEDDED_DIR)
    shipped_policy = CommandPolicy(shipped, tok, ip, config=PolicyConfig(thinking=False))
    feats = {"pixels": (pooled_pixels(train_frames), pooled_pixels(test_frames)),
             "shipped grounder": features(shipped, shipped_policy)}
    base = WarmStartConfig.from_saved(EMBEDDED_DIR)
    for k, side in enumerate(a.sides()):
        # A fresh grounder of the shipped shape (and tokenizer) at this side, tower pretrained.
        shape = replace(base, seed=a.seed, image_side=side,
                        vision_dim=a.vision_dim or base.vision_dim,
                        vision_depth=a.vision_depth or base.vision_depth)
        pretrained, _, pre_ip = build_fresh_model(shape, tokenizer=tok)
        pre_policy = CommandPolicy(pretrained, tok, pre_ip, config=PolicyConfig(thinking=False))
        pretrain_vision_tower(pretrained, pre_policy, train_frames, y_train, a.steps, a.seed)
        feats[f"supervised tower, {side} px"] = features(pretrained, pre_policy)
        if a.save and k == 0:
            from grounder.recipes.warm_start import save_model

            save_model(Path(a.save), pretrained, pre_policy.tokenizer,
                       pre_policy.image_processor,
                       {"vision_pretrain_steps": a.steps, "train_scenes": a.train_scenes,
                        "train_first_seed": a.train_first_seed, "seed": a.seed,
                        "image_side": side,
                        "source": "benchmarks/grounder_vision_features.py"})
            print(f"saved {a.save}")
    df = probe_table({n: f[0] for n, f in feats.items()}, y_train,
                     {n: f[1] for n, f in feats.items()}, y_test, [t.task for t in test])
    out = save_csvs(a.out, {"grounder_vision_features.csv": df})
    every = df[df.task == "all"]
    wide = every.pivot(index="attribute", columns="features", values="accuracy")
    wide["majority"] = every.groupby("attribute").majority.first()
    df["kind"] = df.attribute.str.split("_").str[0]
    by_task = df.groupby(["task", "kind", "features"]).accuracy.mean().unstack("features")
    with pd.option_context("display.width", 200):
        print(wide.round(3).to_string())
        print(wide.mean().round(3).to_string())
        print(by_task.round(3).to_string())
    fig, ax = plt.subplots(figsize=(8, 4))
    sns.barplot(data=every, x="attribute", y="accuracy", hue="features", ax=ax)
    ax.set(ylim=(0, 1), title="what the grounder's image features carry (held-out scenes)")
    fig.tight_layout()
    fig.savefig(out / "grounder_vision_features.png", dpi=120)


if __name__ == "__main__":
    main()
