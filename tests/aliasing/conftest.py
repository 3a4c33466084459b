"""Shared fixtures: tiny random-init backends and synthetic observations (no simulator)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from aliasing.measure import Observations
from grounder.envs import sample_spec

torch.set_num_threads(1)  # the box is shared; tiny models are faster on one thread


@pytest.fixture(scope="session")
def tiny_minivla():
    from grounder.vla.minivla import load_minivla

    return load_minivla(tiny=True)


@pytest.fixture(scope="session")
def tiny_pi0():
    from grounder.vla.pi0 import load_pi0

    return load_pi0(tiny=True)


@pytest.fixture(scope="session")
def trained_minivla():
    from grounder.vla.minivla import load_minivla

    return load_minivla()


@pytest.fixture()
def shape_spec():
    return sample_spec("shape", 0, "test", "grasped")


@pytest.fixture()
def fake_obs(shape_spec):
    frames = np.random.default_rng(0).integers(0, 255, (2, 128, 128, 3), dtype=np.uint8)
    return Observations(shape_spec, frames, [0, 10])


@pytest.fixture(scope="session")
def first_frame_shape():
    """The real first frame of shape/test/grasped/0 (one simulator env, closed after)."""
    from grounder.envs import make_env
    from grounder.envs.scene import CAMERA_NAME

    spec = sample_spec("shape", 0, "test", "grasped")
    env = make_env("shape", split="test", start="grasped")
    obs, _ = env.reset(options={"spec": spec})
    frame = obs["sensor_data"][CAMERA_NAME]["rgb"][0].cpu().numpy()
    env.close()
    return spec, frame
