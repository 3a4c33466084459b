"""Are the object's place and the gripper command in MiniVLA's features? (archived script)

    python benchmarks/results/minivla_pick_binding/feature_probes.py data/v2_e/final

On ``data/v2_demos`` pepper pick episodes: ridge probes of the pepper's table y from the
first frames' frozen vision-tower and projector features and from the language model's
state at the last prompt position (every layer), 450 episodes to fit and 150 held out;
a logistic probe of the expert's gripper command from the vision features of 2400 frames
(the last quarter of episodes held out), beside the VLA's own gripper token on them.
"""

from __future__ import annotations

import sys

import numpy as np
import torch
from sklearn.linear_model import LogisticRegression, RidgeCV

from grounder.vla.minivla import load_minivla
from grounder.vla.teacher_forcing import load_demos

ALPHAS = np.logspace(-2, 4, 13)


def held_out_r(x: np.ndarray, y: np.ndarray, n_fit: int) -> float:
    """Correlation of a ridge probe's held-out predictions with the truth."""
    probe = RidgeCV(alphas=ALPHAS).fit(x[:n_fit], y[:n_fit])
    return float(np.corrcoef(probe.predict(x[n_fit:]), y[n_fit:])[0, 1])


def main(checkpoint: str) -> None:
    torch.set_num_threads(1)
    data, specs = load_demos("data/v2_demos", "pepper_pick.npz")
    vla = load_minivla(checkpoint)
    core = vla._core
    first = np.flatnonzero(data["step"] == 0)[:600]
    place_y = np.array([specs[data["episode"][i]].source.xy[1] for i in first])
    commands = [specs[data["episode"][i]].instruction for i in first]
    vision, projected, states = [], [], []
    with torch.no_grad():
        for lo in range(0, len(first), 50):
            rows = first[lo:lo + 50]
            feats = core.vision_backbone(vla.image_transform(data["frames"][rows]))
            vision.append(feats.flatten(1).numpy())
            projected.append(core.projector(feats).flatten(1).numpy())
            inputs = vla.prepare_inputs(data["frames"][rows], commands[lo:lo + 50])
            out = vla.model(input_ids=inputs["input_ids"],
                            attention_mask=inputs["attention_mask"],
                            pixel_values=inputs["pixel_values"], output_hidden_states=True)
            n_patches = out.hidden_states[0].shape[1] - inputs["input_ids"].shape[1]
            last = inputs["attention_mask"].sum(1) - 1 + n_patches
            states.append(np.stack([h[torch.arange(len(rows)), last].numpy()
                                    for h in out.hidden_states[1:]], 1))
    print("vision r", round(held_out_r(np.concatenate(vision), place_y, 450), 3))
    print("projector r", round(held_out_r(np.concatenate(projected), place_y, 450), 3))
    states = np.concatenate(states)
    for layer in range(states.shape[1]):
        print(f"llm layer {layer} last prompt r",
              round(held_out_r(states[:, layer], place_y, 450), 3))

    frames = np.sort(np.random.default_rng(0).choice(len(data["step"]), 2400, replace=False))
    opens = data["actions"][frames, 6] > 0
    with torch.no_grad():
        feats = np.concatenate([
            core.vision_backbone(vla.image_transform(data["frames"][frames[lo:lo + 100]]))
            .flatten(1).numpy() for lo in range(0, len(frames), 100)])
    episode = data["episode"][frames]
    fit = episode < np.quantile(episode, 0.75)
    probe = LogisticRegression(C=0.1, max_iter=2000).fit(feats[fit], opens[fit])
    held = ~fit
    print("gripper probe accuracy", round(probe.score(feats[held], opens[held]), 3),
          "majority", round(max(opens[held].mean(), 1 - opens[held].mean()), 3))
    probs = vla.action_distributions(data["frames"][frames[held]],
                                     [specs[e].instruction for e in episode[held]])
    expected = probs[:, 6] @ vla.bin_centers()
    print("VLA gripper token agrees", round(float(np.mean((expected > 0) == opens[held])), 3))


if __name__ == "__main__":
    main(sys.argv[1])
