"""Trainer fixtures: TRL's real GRPOTrainer on a tiny random-init Qwen2-VL, a tiny real
torch VLA whose actions depend on the command (``test_token``), and the simulator-free
env of the rollout tests, so a few GRPO steps take seconds."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

TESTS = Path(__file__).resolve().parents[1]
for sub in ("rollout", "vla", "train"):
    if str(TESTS / sub) not in sys.path:
        sys.path.insert(0, str(TESTS / sub))

import tiny_backends  # noqa: E402,F401 — registers the test_token VLA

torch.set_num_threads(1)


def tiny_args(out: Path, **overrides) -> list[str]:
    """CLI arguments of a few-second GRPO run (overrides: flag name -> value)."""
    args = {"tasks": "color", "episodes": 4, "policy_model": "tiny", "vla": "test_token",
            "env_factory": "fake_env:make_fake_env", "workers": "inline", "max_steps": 2,
            "save_steps": 2, "num_generations": 4, "per_device_train_batch_size": 4,
            "gradient_accumulation_steps": 2, "learning_rate": 5e-3,
            "max_completion_length": 12, "report_to": "none", "output_dir": str(out),
            "seed": 0, "logging_steps": 1}
    args.update(overrides)
    flags: list[str] = []
    for k, v in args.items():
        if v is True:
            flags.append(f"--{k}")
        elif v is not None:
            flags += [f"--{k}", str(v)]
    return flags


@pytest.fixture
def run_args(tmp_path):
    """Factory of argument lists for runs under ``tmp_path``."""
    return lambda name="run", **kw: tiny_args(tmp_path / name, **kw)
