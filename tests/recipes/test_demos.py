"""Demonstration recipe: counterfactual targets and sources (``--all-targets``,
``--all-sources``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from grounder.envs import sample_spec


def test_with_target_swaps_roles_and_keeps_the_scene() -> None:
    spec = sample_spec("color", 3, "train", "grasped")
    other = next(i for i in spec.items if i.kind == "board" and i != spec.target)
    moved = spec.with_target(other)
    assert moved.target.name == other.name and moved.target.role == "target"
    assert [i.role for i in moved.items].count("target") == 1
    assert {(i.name, i.colour, i.position, i.xy) for i in moved.items} == \
        {(i.name, i.colour, i.position, i.xy) for i in spec.items}
    assert moved.seed == spec.seed and moved.fingerprint() != spec.fingerprint()
    assert other.description in moved.instruction
    assert spec.with_target(spec.target) is spec
    with pytest.raises(ValueError, match="not a board"):
        spec.with_target(spec.source)


def test_with_source_swaps_roles_and_keeps_the_scene() -> None:
    spec = sample_spec("multi_carrot", 3, "train", "pick")
    other = next(i for i in spec.items if i.kind == "object" and i != spec.source)
    moved = spec.with_source(other)
    assert moved.source.name == other.name and moved.source.role == "source"
    assert [i.role for i in moved.items].count("source") == 1
    assert {(i.name, i.position, i.xy) for i in moved.items} == \
        {(i.name, i.position, i.xy) for i in spec.items}
    assert moved.target == spec.target and moved.seed == spec.seed
    assert other.name in moved.instruction and moved.fingerprint() != spec.fingerprint()
    assert spec.with_source(spec.source) is spec
    with pytest.raises(ValueError, match="not an object"):
        spec.with_source(spec.target)


def test_grip_rise_defaults_to_the_expert_and_refuses_out_of_range(capsys) -> None:
    from grounder.envs.expert import GRIP_RISE
    from grounder.recipes.demos import DemoConfig, main

    assert DemoConfig().grip_rise == GRIP_RISE
    with pytest.raises(SystemExit) as exc:
        main(["--grip-rise", "1.5", "--out", "unused"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--grip-rise must be in [0, 1]" in err[0]


@pytest.mark.slow
def test_all_sources_records_one_scene_once_per_object(tmp_path) -> None:
    from grounder.recipes.demos import DemoConfig, run

    run(DemoConfig(tasks="multi_carrot", start="pick", episodes=1, workers=1, camera_size=64,
                   all_sources=True, out=str(tmp_path)))
    specs = [json.loads(line) for line in (tmp_path / "multi_carrot_pick.jsonl").open()]
    assert len({s["seed"] for s in specs}) == 1
    assert len({s["source"]["name"] for s in specs}) == len(specs) == 2


@pytest.mark.slow
def test_all_targets_records_one_scene_once_per_board(tmp_path) -> None:
    from grounder.recipes.demos import DemoConfig, run

    run(DemoConfig(tasks="color", episodes=1, workers=1, camera_size=64, all_targets=True,
                   out=str(tmp_path)))
    specs = [json.loads(line) for line in (tmp_path / "color_grasped.jsonl").open()]
    shard = np.load(tmp_path / "color_grasped.npz")
    assert len({s["seed"] for s in specs}) == 1
    assert len({s["target"]["position"] for s in specs}) == len(specs) == 3
    firsts = shard["frames"][shard["step"] == 0]
    # one scene (the renderer differs by a few pixel levels between resets)
    assert len(firsts) == 3 and np.abs(firsts[0].astype(int) - firsts[1]).mean() < 0.01
    # the sideways moves differ: each episode heads for its own board
    moves = [shard["actions"][(shard["episode"] == e)][:2, 1].sum() for e in range(3)]
    assert len({round(float(m), 2) for m in moves}) == 3


@pytest.mark.slow
def test_the_same_seeds_give_the_same_shard_bytes(tmp_path) -> None:
    # DATA.md identifies each shard by its sha256: regenerating must reproduce it.
    import hashlib

    from grounder.recipes.demos import DemoConfig, run

    digests = []
    for name in ("first", "second"):
        run(DemoConfig(tasks="pepper", start="pick", episodes=1, workers=1, camera_size=64,
                       out=str(tmp_path / name)))
        digests.append(hashlib.sha256(
            (tmp_path / name / "pepper_pick.npz").read_bytes()).hexdigest())
    assert digests[0] == digests[1]


@pytest.mark.slow
def test_pick_shards_record_the_robot_state_of_each_frame(tmp_path) -> None:
    """Each frame's state: the hand descends to the object with the fingers open, and the
    fingers close on it after the first close label."""
    from grounder.recipes.demos import DemoConfig, run

    run(DemoConfig(tasks="pepper", start="pick", episodes=1, workers=1, camera_size=64,
                   out=str(tmp_path)))
    shard = np.load(tmp_path / "pepper_pick.npz")
    states, actions = shard["states"], shard["actions"]
    assert states.shape == (len(actions), 4) and states.dtype == np.float32
    close = int(np.argmax(actions[:, 6] < 0))  # the frame whose label first closes
    assert np.allclose(states[: close + 1, 3], states[0, 3], atol=1e-4) and states[0, 3] > 0.07
    assert states[close + 1, 3] < states[0, 3] - 0.005  # the fingers shut on the object
    assert states[close, 2] < states[0, 2] - 0.1  # the hand came down to it


@pytest.mark.slow
def test_hover_steps_record_the_hand_holding_still_over_the_placed_object(tmp_path) -> None:
    from grounder.recipes.demos import DemoConfig, run

    shards = {}
    for hover in (0, 6):
        run(DemoConfig(tasks="color", episodes=1, workers=1, camera_size=64,
                       hover_steps=hover, out=str(tmp_path / str(hover))))
        shards[hover] = np.load(tmp_path / str(hover) / "color_grasped.npz")
    plain, hovered = shards[0], shards[6]
    n = len(plain["actions"])
    # the same episode, six more frames: gripper open, the hand still
    assert len(hovered["actions"]) == n + 6
    np.testing.assert_array_equal(hovered["actions"][:n], plain["actions"][:n])
    tail = hovered["actions"][n:]
    assert (tail[:, 6] > 0).all() and np.abs(tail[:, :3]).max() < 0.1


def test_hover_steps_must_not_be_negative(capsys) -> None:
    from grounder.recipes.demos import main

    with pytest.raises(SystemExit) as exc:
        main(["--hover-steps", "-1", "--out", "unused"])
    assert exc.value.code == 2
    assert "--hover-steps must be >= 0" in capsys.readouterr().err.strip().splitlines()[-1]
