"""Would a pretrained vision tower let the tiny grounder read the scene better?

    python benchmarks/grounder_vision_features.py --train-scenes 300 --test-scenes 40

The shipped embedded grounder keeps its vision tower frozen at random init (trained end
to end it collapses, ``grounder/policy/embedded/DATA.md``), and it names the target's
position right only 47 % of the time. This benchmark asks how much of the scene those
frozen features still carry, against two references, on held-out VL-Think first frames:

- ``pixels``: the frame itself, average-pooled to 21 x 21 x 3;
- ``frozen random``: the image features the shipped grounder's language model receives;
- ``supervised``: a fresh tower of the same shape (same class, same init), trained on
  train-split frames with linear heads to name the colour and the shape of the board at
  each place (left / middle / right) — the vision pretraining stage the grounder lacks.

For every feature set a linear probe (a ridge classifier on standardised inputs, 3-fold
CV on the test frames) predicts each of the six attributes; the table gives its accuracy
beside the majority class. Writes ``grounder_vision_features.csv`` / ``.png`` under ``--out``;
``--save DIR`` also saves the grounder with the pretrained tower (its language model still
at random init) where ``python -m grounder.recipes.warm_start --init DIR`` starts from it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import ArgsError, arg, parse_config
from grounder.recipes.warm_start import BOARD_ATTRIBUTES

PROG = "python benchmarks/grounder_vision_features.py"

# In the order the recorded results used (the probe's CV folds follow it).
VL_THINK_TASKS = ("arrow", "color", "shape", "traffic", "weather", "laundry", "public_info")


@dataclass
class Config:
    """Arguments of ``python benchmarks/grounder_vision_features.py`` (each field is a
    flag)."""

    train_scenes: int = arg(300, "train scenes per task")
    test_scenes: int = arg(40, "held-out scenes per task")
    steps: int = arg(1500, "vision pretraining steps")
    seed: int = arg(0, "seed of the fresh grounder and of its vision pretraining")
    out: str = arg("benchmarks/results", "folder of grounder_vision_features.csv and .png")
    save: str | None = arg(None, "save the grounder with the pretrained tower here "
                           "(warm_start --init)")

    def check(self) -> None:
        """Bad input -> :class:`grounder.args.ArgsError`."""
        if min(self.train_scenes, self.test_scenes, self.steps) < 1:
            raise ArgsError("--train-scenes, --test-scenes and --steps must be >= 1")


def pooled_pixels(frames: np.ndarray, side: int = 21) -> np.ndarray:
    """Frames average-pooled to ``side`` x ``side`` x 3, flattened."""
    n, h, w, _ = frames.shape
    k = h // side
    crop = frames[:, : k * side, : k * side].astype(np.float32) / 255.0
    return crop.reshape(n, side, k, side, k, 3).mean((2, 4)).reshape(n, -1)


def probe_table(features: dict[str, np.ndarray], y: pd.DataFrame) -> pd.DataFrame:
    """Accuracy of a standardised linear probe (ridge classifier, 3-fold CV) per feature
    set and attribute, with the majority class."""
    from sklearn.linear_model import RidgeClassifier
    from sklearn.model_selection import cross_val_score
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    rows = []
    for name, x in features.items():
        for a in BOARD_ATTRIBUTES:
            clf = make_pipeline(StandardScaler(), RidgeClassifier(alpha=100.0))
            acc = cross_val_score(clf, x, y[a], cv=3).mean()
            rows.append({"features": name, "attribute": a, "accuracy": float(acc),
                         "majority": float(y[a].value_counts(normalize=True).iloc[0])})
    return pd.DataFrame(rows)


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_config(Config, argv, PROG, __doc__)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns
    import torch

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

    torch.set_num_threads(2)
    train = episode_specs(VL_THINK_TASKS, a.train_scenes, split="train")
    test = episode_specs(VL_THINK_TASKS, a.test_scenes, split="test")
    train_frames = first_frames(train, "data/warm_start/first_frames_train.npz", progress=False)
    test_frames = first_frames(test, "data/warm_start/first_frames_test.npz", progress=False)
    y_test = board_labels(test)

    shipped, tok, ip = load_embedded(EMBEDDED_DIR)
    shipped_policy = CommandPolicy(shipped, tok, ip, config=PolicyConfig(thinking=False))
    # A fresh grounder of the shipped shape (and tokenizer), its tower pretrained.
    shape = replace(WarmStartConfig.from_saved(EMBEDDED_DIR), seed=a.seed)
    pretrained, _, pre_ip = build_fresh_model(shape, tokenizer=tok)
    pre_policy = CommandPolicy(pretrained, tok, pre_ip, config=PolicyConfig(thinking=False))
    pretrain_vision_tower(pretrained, pre_policy, train_frames, board_labels(train), a.steps,
                          a.seed)
    with torch.no_grad():
        features = {
            "pixels": pooled_pixels(test_frames),
            "frozen random (shipped)": frame_features(shipped, shipped_policy, test_frames)
            .reshape(len(test_frames), -1),
            "supervised tower": frame_features(pretrained, pre_policy, test_frames)
            .reshape(len(test_frames), -1),
        }
    if a.save:
        from grounder.recipes.warm_start import save_model

        save_model(Path(a.save), pretrained, pre_policy.tokenizer, pre_policy.image_processor,
                   {"vision_pretrain_steps": a.steps, "train_scenes": a.train_scenes,
                    "seed": a.seed, "source": "benchmarks/grounder_vision_features.py"})
        print(f"saved {a.save}")
    df = probe_table(features, y_test)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "grounder_vision_features.csv", index=False)
    wide = df.pivot(index="attribute", columns="features", values="accuracy")
    wide["majority"] = df.groupby("attribute").majority.first()
    with pd.option_context("display.width", 200):
        print(wide.round(3).to_string())
        print(wide.mean().round(3).to_string())
    fig, ax = plt.subplots(figsize=(8, 4))
    sns.barplot(data=df, x="attribute", y="accuracy", hue="features", ax=ax)
    ax.set(ylim=(0, 1), title="what the grounder's image features carry (held-out scenes)")
    fig.tight_layout()
    fig.savefig(out / "grounder_vision_features.png", dpi=120)


if __name__ == "__main__":
    main()
