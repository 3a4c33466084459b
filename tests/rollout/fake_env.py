"""A simulator-free env with the suite's interface, for fast engine tests.

Images depend on the episode seed, its start and the step; success is reached when the summed
first action component crosses a threshold derived from the seed, so different
commands (through the VLA) give different, reproducible outcomes.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from grounder.envs.scene import CAMERA_NAME


class FakeEnv:
    """Gym-like env: ``reset(options={'spec': spec})``, ``step(action)``."""

    def __init__(self, task: str, split: str = "train", start: str = "pick",
                 camera_size: int = 32, limit: int = 6, proprio: bool = True,
                 **_: Any) -> None:
        self.task, self.size, self._max_episode_steps = task, camera_size, limit
        self.proprio = proprio
        self.spec = None
        self.t = 0
        self.total = 0.0

    def _obs(self) -> dict:
        # a grasped start shows another scene, as the simulator's does
        key = [self.spec.seed, self.t] + ([1] if self.spec.start == "grasped" else [])
        rng = np.random.default_rng(key)
        img = rng.integers(0, 256, (1, self.size, self.size, 3), dtype=np.uint8)
        # the suite's proprioception layout; the hand's x follows the summed actions
        tcp = torch.tensor([[0.01 * self.total, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0]])
        qpos = torch.tensor([[0.0] * 7 + [0.04, 0.04]])
        camera = {"sensor_data": {CAMERA_NAME: {"rgb": torch.from_numpy(img)}}}
        if not self.proprio:
            return camera
        return {**camera, "extra": {"tcp_pose": tcp}, "agent": {"qpos": qpos}}

    def _info(self) -> dict:
        ok = int(abs(self.total) * 1000) % 2 == self.spec.seed % 2
        flag = torch.tensor([bool(ok)])
        return {"success": flag, "success_any": flag, "grasped_any": torch.tensor([True]),
                "consecutive_grasp": torch.tensor([False]),
                "on_wrong_target_any": torch.tensor([not ok]),
                "grasped_wrong_object": torch.tensor([False])}

    def reset(self, seed: Any = None, options: dict | None = None):
        self.spec = (options or {})["spec"]
        self.t, self.total = 0, 0.0
        return self._obs(), self._info()

    def step(self, action: np.ndarray):
        if os.environ.get("FAKE_ENV_SLOW"):
            import time

            time.sleep(float(os.environ["FAKE_ENV_SLOW"]))
        self.t += 1
        self.total += float(np.asarray(action)[0])
        trunc = torch.tensor([self.t >= self._max_episode_steps])
        return self._obs(), torch.zeros(1), torch.tensor([False]), trunc, self._info()

    def close(self) -> None:
        pass


def make_fake_env(task: str, *, split: str = "train", start: str = "pick",
                  camera_size: int = 32, **kwargs: Any) -> FakeEnv:
    """Factory with :func:`grounder.envs.make_env`'s signature."""
    return FakeEnv(task, split, start, camera_size=32, **kwargs)


def make_fake_env_without_state(task: str, **kwargs: Any) -> FakeEnv:
    """:func:`make_fake_env` whose observations carry no robot state."""
    return FakeEnv(task, camera_size=32, proprio=False,
                   **{k: v for k, v in kwargs.items() if k != "camera_size"})
