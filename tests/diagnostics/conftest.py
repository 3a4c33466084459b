"""Shared fixtures of the diagnostics tests: a small synthetic trainer log (no simulator)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def small_log(tmp_path_factory):
    """A synthetic trainer log (6 steps x 5 episodes x 4 candidates x 2 rollouts) whose
    last line is cut in half, as a crash mid-write leaves it."""
    from diagnostics.synthetic import make_log

    path = tmp_path_factory.mktemp("diag_log") / "rollouts.jsonl"
    return make_log(path, steps=6, groups_per_step=5, group_size=4, rollouts=2, seed=3,
                    truncate_last=True)
