"""Fixtures shared by several test folders."""
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture
def tiny_demos_and_init():
    """A factory: ``make(folder, frames_per_episode, side)`` writes demonstration shards
    and a tiny MiniVLA under ``folder`` (the MiniVLA recipe's inputs)."""

    def make(tmp_path: Path, frames_per_episode: int, side: int):
        """Two episodes per (color, grasped) and (pepper, pick) shard of random frames at
        ``side`` px with real specs, and a tiny random-init MiniVLA saved as ``init/``;
        returns (demos folder, init folder, the model)."""
        import json

        from grounder.envs import sample_spec
        from grounder.vla.minivla import build_tiny_minivla

        demos = tmp_path / "demos"
        demos.mkdir()
        rng = np.random.default_rng(0)
        n = 2 * frames_per_episode
        for task, start in (("color", "grasped"), ("pepper", "pick")):
            np.savez(demos / f"{task}_{start}.npz",
                     frames=rng.integers(0, 255, (n, side, side, 3), dtype=np.uint8),
                     actions=rng.uniform(-1, 1, (n, 7)).astype(np.float32),
                     states=rng.uniform(0, 0.3, (n, 4)).astype(np.float32),
                     episode=np.repeat([0, 1], frames_per_episode),
                     step=np.tile(np.arange(frames_per_episode), 2))
            specs = [sample_spec(task, s, "train", start) for s in (0, 1)]
            (demos / f"{task}_{start}.jsonl").write_text(
                "".join(json.dumps(s.to_dict()) + "\n" for s in specs))
        init = tmp_path / "init"
        model, tokenizer = build_tiny_minivla(seed=0, image_size=96)
        model.save_pretrained(init)
        tokenizer.save_pretrained(init)
        return demos, init, model

    return make
