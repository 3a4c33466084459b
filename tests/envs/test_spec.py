"""Episode specs: deterministic decoding, ground truth consistency, clear errors."""

from __future__ import annotations

import pytest

from grounder.envs import (
    GROUPS,
    POSITIONS,
    TASKS,
    EpisodeSpec,
    UnknownTaskError,
    resolve_tasks,
    sample_spec,
)
from grounder.envs.objects import objects_for_split
from grounder.envs.spec import SLOT_Y


def test_resolve_tasks_expands_groups_in_order():
    assert resolve_tasks("vl_think") == GROUPS["vl_think"]
    assert resolve_tasks("pepper,vl_think,pepper")[0] == "pepper"
    assert len(resolve_tasks("vl_think,rl4vla")) == len(TASKS) == 10


def test_unknown_task_is_one_line_listing_tasks():
    with pytest.raises(UnknownTaskError) as err:
        resolve_tasks("public_infoo")
    msg = str(err.value)
    assert "\n" not in msg and "public_info" in msg and "multi_plate" in msg


@pytest.mark.parametrize("task", TASKS)
def test_spec_is_deterministic_and_round_trips(task):
    a, b = sample_spec(task, 7), sample_spec(task, 7)
    assert a == b and a.fingerprint() == b.fingerprint()
    assert EpisodeSpec.from_dict(a.to_dict()) == a
    assert sample_spec(task, 8).fingerprint() != a.fingerprint()


@pytest.mark.parametrize("task", GROUPS["vl_think"])
def test_vl_think_spec_has_three_distinct_boards_and_named_target(task):
    for seed in range(40):
        spec = sample_spec(task, seed)
        boards = [i for i in spec.items if i.kind == "board"]
        assert [b.position for b in boards] == list(POSITIONS)
        assert len({b.name for b in boards}) == 3
        assert spec.target in boards and spec.target.role == "target"
        assert spec.target.name in spec.instruction
        # The board's xy matches its named position (left = camera-left = world -y).
        assert abs(spec.target.xy[1] - SLOT_Y[spec.target.position]) < 0.02


def test_target_positions_and_concepts_vary_across_seeds():
    specs = [sample_spec("public_info", s) for s in range(60)]
    assert {s.target_position for s in specs} == set(POSITIONS)
    assert len({s.target.name for s in specs}) >= 8
    assert len({s.table for s in specs}) >= 4


def test_rl4vla_splits_use_their_objects_and_phrasings():
    train = {o.name for o in objects_for_split("train")}
    test = {o.name for o in objects_for_split("test")}
    for seed in range(30):
        s = sample_spec("multi_carrot", seed, split="test")
        assert s.source.name in test
        assert s.source.name in s.instruction and s.target.name in s.instruction
        assert len(s.distractors) == 1 and s.distractors[0].kind == "object"
        t = sample_spec("multi_plate", seed, split="train")
        assert t.source.name in train
        assert t.instruction == f"put {t.source.name} on {t.target.name}"
        assert len(t.distractors) == 1 and t.distractors[0].kind == "plate"
        assert sample_spec("pepper", seed).source.name == "pepper"
    assert not train & test


@pytest.mark.parametrize(
    "kwargs",
    [dict(seed=-1), dict(seed=1.5), dict(seed=0, split="val"), dict(seed=0, start="teleport")],
)
def test_invalid_seed_split_or_start_is_a_clear_error(kwargs):
    with pytest.raises(ValueError):
        sample_spec("shape", **kwargs)
