"""Ground-truth language: the profile's truth commands and the MiniVLA's training language."""

from __future__ import annotations

import numpy as np
import pytest

from diagnostics.dimensions import DimensionTagger
from grounder.envs import TASKS, sample_spec
from grounder.envs.language import (
    PLACE_PHRASES,
    TRUTH_DIMENSIONS,
    UnknownDimensionError,
    names_position,
    oracle_command,
    parse_dimensions,
    target_phrases,
    training_instruction,
    truth_command,
)
from grounder.envs.objects import objects_for_split

# What the diagnostics tagger must find for each attribute of a truth command.
TAGGER_DIM = {"colour": "colour", "shape": "shape", "place": "position_absolute"}
ATTRIBUTE_TAGS = {"colour", "shape", "position_absolute", "position_relative",
                  "visual_description", "size", "material"}


def _specs(n: int = 30):
    return [sample_spec(t, s, split, "pick") for t in TASKS for split in ("train", "test")
            for s in range(n)]


def test_names_position_reads_whole_words() -> None:
    assert names_position("the blue board on the middle")
    assert names_position("the left board")
    assert not names_position("the blue leftover board")
    assert not names_position("the blue arrow")


def test_oracle_and_target_phrases_speak_the_training_language() -> None:
    # The centre board is 'in the middle' / 'in the center', never 'on the middle': the
    # embedded MiniVLA's demonstrations never say the latter, and a command in words the VLA
    # never saw measures the wording, not the grounding.
    rng = np.random.default_rng(0)
    for spec in _specs(10):
        phrases = [oracle_command(spec), *target_phrases(spec), *target_phrases(spec, rng)]
        assert not any("on the middle" in p or "on the center" in p for p in phrases), spec
        assert oracle_command(spec).endswith(PLACE_PHRASES[spec.target.position])


def test_parse_dimensions_canonical_order_and_one_line_error() -> None:
    assert parse_dimensions("place+colour") == ("colour", "place")
    assert parse_dimensions("color") == ("colour",)
    with pytest.raises(UnknownDimensionError) as err:
        parse_dimensions("smell")
    assert "\n" not in str(err.value) and "colour+shape" in str(err.value)
    with pytest.raises(UnknownDimensionError):
        parse_dimensions("name+colour")


@pytest.mark.parametrize("dims", ["colour", "shape", "place", "colour+shape", "colour+place"])
def test_truth_commands_name_only_the_asked_dimensions(dims: str) -> None:
    tagger = DimensionTagger(count_tokens=None).fit()
    want = {TAGGER_DIM[d] for d in parse_dimensions(dims)}
    made = 0
    for spec in _specs():
        command = truth_command(spec, dims)
        if command is None:
            continue
        made += 1
        tags = tagger.tag(command, spec.to_dict()).dims
        used = {d for d in ATTRIBUTE_TAGS if tags[d]}
        assert used == want, (command, used)
        if spec.task not in ("color", "shape"):  # there the concept is the colour / shape
            assert not tags["target_name_kept"], command
        if spec.family == "rl4vla":
            assert not tags["object_name_kept"], command
    assert made > 100


def _matches(phrase: str, item, dims) -> bool:
    words = f" {phrase} "
    return all({"colour": f" {item.colour} " in words, "shape": f" {item.shape} " in words,
                "place": PLACE_PHRASES[item.position] in phrase}[d] for d in dims)


@pytest.mark.parametrize("dims", ["colour", "shape", "place", "colour+shape", "colour+place"])
def test_truth_commands_single_out_the_target(dims: str) -> None:
    parsed = parse_dimensions(dims)
    for spec in _specs():
        command = truth_command(spec, dims)
        if command is None:
            continue
        tgt = command.split(" on ", 1)[1]
        peers = [i for i in spec.items if i.kind == spec.target.kind]
        assert [p for p in peers if _matches(tgt, p, parsed)] == [spec.target], command


def test_truth_command_is_none_where_the_dimension_cannot_decide() -> None:
    laundry = sample_spec("laundry", 0, "test", "grasped")  # every laundry icon is black
    assert truth_command(laundry, "colour") is None
    assert truth_command(laundry, "place") == (
        f"put the carrot on the board {PLACE_PHRASES[laundry.target.position]}")
    multi_plate = sample_spec("multi_plate", 0, "test", "pick")  # every plate is round
    assert truth_command(multi_plate, "shape") is None
    assert truth_command(laundry, "name") is None  # boards have no name but their concept
    assert "pepper" in truth_command(sample_spec("pepper", 0, "test", "pick"), "name")


def test_every_truth_dimension_runs_on_every_task() -> None:
    for task in TASKS:
        spec = sample_spec(task, 1, "test", "pick")
        for dims in TRUTH_DIMENSIONS:
            command = truth_command(spec, dims)
            assert command is None or command.startswith("put ")
    concept = truth_command(sample_spec("traffic", 0, "test", "grasped"), "concept")
    assert concept.endswith(" sign")


def test_training_language_hides_concepts_and_test_objects_and_keeps_place_a_minority():
    tagger = DimensionTagger(count_tokens=None).fit()
    known = frozenset(o.name for o in objects_for_split("train"))
    test_objects = {o.name for o in objects_for_split("test")}
    rng = np.random.default_rng(0)
    place, total = 0, 0
    for task in TASKS:
        for seed in range(40):
            spec = sample_spec(task, seed, "train", "pick")
            for _ in range(4):
                text = training_instruction(spec, rng, known)
                total += 1
                place += names_position(text)
                tags = tagger.tag(text, spec.to_dict()).dims
                if spec.family == "vl_think" and task not in ("color", "shape"):
                    # colour and shape boards are named by what they look like
                    assert not tags["target_name_kept"], text
                if spec.source.name in test_objects:
                    assert spec.source.name not in text, text
    assert place / total < 0.4
