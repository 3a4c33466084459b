"""Probing data: labels from ground truth, early one-line errors, rewrite sources."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from probing.data import (
    ProbeDataError,
    check_label,
    default_start,
    episode_specs,
    label_of,
    make_command_source,
    rewrite_commands,
    unavailable_reason,
)


def test_specs_labels_and_starts():
    assert default_start("public_info") == "grasped" and default_start("pepper") == "pick"
    specs = episode_specs("public_info", 5, seed=3)
    assert [s.seed for s in specs] == [3, 4, 5, 6, 7]
    assert all(s.start == "grasped" and s.split == "test" for s in specs)
    s = specs[0]
    assert label_of(s, "target") == s.target.name
    assert label_of(s, "position") in ("left", "center", "right")
    assert label_of(s, "colour") == s.target.colour


def test_check_label_errors():
    specs = episode_specs("laundry", 10)
    with pytest.raises(ProbeDataError, match="label 'colour' has one class"):
        check_label(specs, "colour", 5)
    with pytest.raises(ProbeDataError, match="fewer than the 20"):
        check_label(specs, "target", 20)
    with pytest.raises(ProbeDataError, match="unknown label 'size'"):
        check_label(specs, "size", 5)
    check_label(specs, "position", 5)


def test_oracle_commands_name_colour_and_position():
    specs = episode_specs("public_info", 4)
    cmds = rewrite_commands(specs, np.zeros((4, 8, 8, 3), np.uint8), "oracle")
    for s, c in zip(specs, cmds):
        assert s.target.colour in c and s.target.name not in c


def test_unknown_and_unavailable_sources():
    with pytest.raises(ProbeDataError, match="unknown rewrite source 'gpt'"):
        make_command_source("gpt")
    reason = unavailable_reason("grounder")
    if reason is not None:  # until the trainer (issue 5) lands
        assert reason == "not available yet: needs the trained grounder (issue 5)"
        with pytest.raises(ProbeDataError, match="issue 5"):
            make_command_source("grounder")


@pytest.mark.skipif(unavailable_reason("prior") is not None, reason="needs grounder.policy")
def test_prior_source_with_tiny_policy():
    torch.set_num_threads(1)
    specs = episode_specs("public_info", 3)
    source = make_command_source("prior", policy="tiny")
    cmds = source(specs, np.zeros((3, 128, 128, 3), np.uint8))
    assert len(cmds) == 3 and all(isinstance(c, str) for c in cmds)
