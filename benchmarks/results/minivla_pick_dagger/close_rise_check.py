"""Does the scripted expert still pick when its hand rises while the fingers close?

    python benchmarks/results/minivla_pick_dagger/close_rise_check.py

The expert's close is a still hold (three steps, z move 0), a label a memoryless policy
cannot tell from the lift that follows (see README.md here). Before the expert is
changed to rise while it closes, this measures its success when the *executed* z move of
every close step is replaced by a constant rise (0 = today's expert), on 12 train seeds
per RL4VLA task from ``pick``. Writes ``close_rise_check.csv`` beside this file.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import torch

from grounder.envs import make_env, sample_spec
from grounder.envs.expert import expert_steps

RISES = (0.0, 0.1, 0.2, 0.4)  # normalised z action; 1 = 0.1 m per step
SEEDS = range(12)


def main() -> None:
    torch.set_num_threads(1)
    rows = []
    for task in ("pepper", "multi_carrot", "multi_plate"):
        env = make_env(task, split="train", start="pick")
        for rise in RISES:
            def perturb(action, expert, rise=rise):
                action = action.copy()
                if expert.phase_name == "close":
                    action[2] = rise
                return action

            for seed in SEEDS:
                *_, last = expert_steps(env, sample_spec(task, seed, "train", "pick"),
                                        perturb=perturb)
                rows.append({"task": task, "rise": rise, "seed": seed,
                             "success": bool(last.info["success"][0])})
        env.close()
    df = pd.DataFrame(rows)
    df.to_csv(Path(__file__).with_name("close_rise_check.csv"), index=False)
    print(df.groupby(["task", "rise"]).success.sum().unstack("rise").to_string())


if __name__ == "__main__":
    main()
