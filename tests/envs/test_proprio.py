"""The robot state a VLA may read, from an observation in the suite's layout."""

from __future__ import annotations

import numpy as np
import torch

from grounder.envs.proprio import STATE_DIM, STATE_NAMES, robot_state


def test_robot_state_is_the_tcp_position_and_the_finger_opening() -> None:
    obs = {"extra": {"tcp_pose": torch.tensor([[0.1, -0.2, 0.3, 1.0, 0.0, 0.0, 0.0],
                                               [0.5, 0.5, 0.5, 1.0, 0.0, 0.0, 0.0]])},
           "agent": {"qpos": torch.tensor([[0.0] * 7 + [0.03, 0.025], [0.0] * 9])}}
    np.testing.assert_allclose(robot_state(obs), [0.1, -0.2, 0.3, 0.055], rtol=1e-6)
    np.testing.assert_allclose(robot_state(obs, 1), [0.5, 0.5, 0.5, 0.0])
    assert robot_state(obs).dtype == np.float32 and len(STATE_NAMES) == STATE_DIM == 4
