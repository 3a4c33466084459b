"""Shared fixtures of the probing tests."""

from __future__ import annotations

import pytest
import torch

from grounder.vla.minivla import load_minivla


@pytest.fixture(scope="module")
def vla():
    """A tiny random-init MiniVLA (one per test module, as each module had its own)."""
    torch.set_num_threads(1)
    return load_minivla(tiny=True)
