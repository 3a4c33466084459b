"""Probing data: labels from ground truth, early one-line errors, rewrite sources."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from probing.data import (
    ProbeDataError,
    action_labels,
    check_label,
    control_types,
    episode_specs,
    label_of,
    make_command_source,
    named_episodes,
    rewrite_commands,
    unavailable_reason,
)


def test_specs_labels_and_starts():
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
    with pytest.raises(ProbeDataError, match="unknown label 'size'; choose one of target, "
                                             "position, colour, shape, action_lateral"):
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


def test_grounder_adapter_is_the_given_one_else_the_familys():
    from grounder.policy.vlm import SHIPPED_ADAPTERS
    from probing.data import grounder_adapter

    assert grounder_adapter("runs/x/adapter", "rl4vla") == "runs/x/adapter"
    for family, folder in SHIPPED_ADAPTERS.items():
        assert grounder_adapter(None, family) == str(folder)


def test_grounder_source_takes_the_adapter_shipped_for_the_family():
    from grounder.policy import PolicyConfig, load_policy
    from grounder.policy.vlm import SHIPPED_ADAPTERS

    torch.set_num_threads(1)
    specs = episode_specs("pepper", 3)
    images = np.zeros((3, 128, 128, 3), np.uint8)
    cmds = make_command_source("grounder", family="rl4vla")(specs, images)
    alone = load_policy(PolicyConfig(adapter=str(SHIPPED_ADAPTERS["rl4vla"]), seed=0))
    assert cmds == [g.command for g in alone.generate(images, [s.instruction for s in specs],
                                                      seed=0)]


@pytest.mark.skipif(unavailable_reason("prior") is not None, reason="needs grounder.policy")
def test_prior_source_with_tiny_policy():
    torch.set_num_threads(1)
    specs = episode_specs("public_info", 3)
    source = make_command_source("prior", policy="tiny")
    cmds = source(specs, np.zeros((3, 128, 128, 3), np.uint8))
    assert len(cmds) == 3 and all(isinstance(c, str) for c in cmds)


def test_truth_sources_drop_the_episodes_they_cannot_name():
    from grounder.envs.language import names_position

    specs = episode_specs("public_info", 30)
    kept, dropped = named_episodes(specs, "truth:colour")
    assert 0 < dropped < 30 and len(kept) + dropped == 30
    cmds = rewrite_commands(specs, np.zeros((30, 8, 8, 3), np.uint8), "truth:colour")
    assert sum(c is None for c in cmds) == dropped
    for s, c in zip(specs, cmds):
        if c is not None:  # colour only: never the place, never the concept
            assert s.target.colour in c and not names_position(c) and s.target.name not in c
    assert named_episodes(specs, "oracle") == (specs, 0)
    with pytest.raises(ProbeDataError, match="truth:size: unknown truth dimension 'size'"):
        make_command_source("truth:size")


def test_load_probe_data_drops_unnamed_episodes(monkeypatch):
    import probing.data

    def frames(specs, frame_steps=(0,), progress=None):
        return (np.zeros((len(specs), 8, 8, 3), np.uint8),
                [(i, 0) for i in range(len(specs))])

    monkeypatch.setattr(probing.data, "render_frames", frames)
    data = probing.data.load_probe_data("public_info", 12, rewrite_source="truth:colour")
    kept, dropped = named_episodes(episode_specs("public_info", 12), "truth:colour")
    assert data.dropped == dropped and len(data.meta) == len(data.images) == len(kept)
    assert data.meta.seed.tolist() == [s.seed for s in kept]
    assert (data.meta.control_type == data.meta.target + "@" + data.meta.position).all()


def test_shape_label_and_control_types():
    specs = episode_specs("public_info", 6)
    assert [label_of(s, "shape") for s in specs] == [s.target.shape for s in specs]
    types = control_types(specs)
    assert list(types) == [f"{s.target.name}@{s.target.position}" for s in specs]
    check_label(episode_specs("public_info", 40), "shape", 5)
    check_label(specs, "action_lateral", 5)  # needs the VLA: only name and count here
    with pytest.raises(ProbeDataError, match="fewer than the 7"):
        check_label(specs, "action_gripper", 7)


def test_action_labels_are_the_vla_own_greedy_action():
    from grounder.vla.minivla import load_minivla

    torch.set_num_threads(1)
    vla = load_minivla(tiny=True)
    images = np.random.default_rng(0).integers(0, 256, (4, 96, 96, 3), dtype=np.uint8)
    cmds = ["put the carrot on the red board on the left"] * 4
    acts = vla.act(images, cmds)
    lateral = action_labels(vla, images, cmds, "action_lateral", batch_size=3)
    expect = np.where(acts[:, 1] > 1e-6, "right", np.where(acts[:, 1] < -1e-6, "left", "still"))
    np.testing.assert_array_equal(lateral, expect)
    grip = action_labels(vla, images, cmds, "action_gripper")
    np.testing.assert_array_equal(grip, np.where(acts[:, 6] > 0, "open", "close"))
    with pytest.raises(ProbeDataError, match="unknown action label 'position'"):
        action_labels(vla, images, cmds, "position")
