"""The command-space prior sampler: deterministic, complete, truthful, never leaking."""

from __future__ import annotations

import re
from collections import Counter

import numpy as np
import pytest

from grounder.envs import TASKS, sample_spec
from grounder.policy.prior_commands import (
    DIMENSIONS,
    SIMPLE_DIMENSIONS,
    UnknownLayoutOrderError,
    UnknownPromptSetError,
    attribute_words,
    available_dimensions,
    classify_command,
    colour_unique,
    grounding_check,
    layout_accuracy,
    prior_commands,
    read_think,
    sample_prior_command,
    scene_layout,
    split_command,
    split_layout_entry,
    think_block,
)


def _specs(split: str = "train", n: int = 30):
    return [sample_spec(t, s, split) for t in TASKS for s in range(n)]


def _samples(prompt_set: str = "guided", per_spec: int = 3, seed: int = 0):
    rng = np.random.default_rng(seed)
    return [(spec, *sample_prior_command(spec, rng, prompt_set))
            for spec in _specs() for _ in range(per_spec)]


def test_deterministic_per_seed():
    a = [c for _, c, _ in _samples(seed=3)]
    b = [c for _, c, _ in _samples(seed=3)]
    c = [c for _, c, _ in _samples(seed=4)]
    assert a == b
    assert a != c
    spec = sample_spec("traffic", 5)
    assert prior_commands(spec, 6, seed=1) == prior_commands(spec, 6, seed=1)


def test_covers_every_dimension_roughly_uniformly():
    dims = Counter(d for _, _, d in _samples())
    assert set(dims) == set(DIMENSIONS)
    # Fixed, roughly uniform weights: no dimension starves (colour and shape are only
    # available in part of the scenes, so they are rarer).
    assert min(dims.values()) > 0.05 * sum(dims.values())
    assert {d for _, _, d in _samples("simple")} == set(SIMPLE_DIMENSIONS)


def test_colour_only_when_unique():
    for spec, command, dim in _samples(per_spec=4):
        if dim == "colour":
            assert colour_unique(spec), command
    # Laundry symbols are all black: colour alone never singles one out.
    laundry = [s for s in _specs() if s.task == "laundry"]
    assert all("colour" not in available_dimensions(s) for s in laundry)
    assert all("shape" not in available_dimensions(s) for s in _specs()
               if s.family == "rl4vla")


def _names(text: str, name: str) -> bool:
    return re.search(rf"(?<![\w-]){re.escape(name.lower())}(?![\w-])", text) is not None


def test_never_names_the_concept_outside_the_concept_dimension():
    for spec, command, dim in _samples(per_spec=4):
        if dim == "concept":
            assert _names(command, spec.target.name), command
            continue
        _, tgt = split_command(command)
        concept = set(re.findall(r"[\w-]+", spec.target.name.lower()))
        if _names(tgt, spec.target.name):
            # Only where the name is itself a visible attribute ('red' of the colour task,
            # the shape task's 'star', a 'blue plate', an arrow named after its position).
            assert concept <= attribute_words(spec.target), (command, spec.target)


def test_commands_are_true_to_the_scene_and_read_back():
    agree = total = 0
    for spec, command, dim in _samples(per_spec=4):
        checks = grounding_check(command, spec)
        assert all(v is not False for v in checks.values()), (command, checks)
        total += 1
        agree += classify_command(command, spec) == dim
    # Disagreements are the inherent ones: a concept named by a colour word ('red',
    # 'blue plate') reads as colour, an arrow's description is 'purple arrow'.
    assert agree / total > 0.9


def test_simple_prompt_set_keeps_the_names():
    for spec, command, dim in _samples("simple"):
        assert dim == "paraphrase"
        assert _names(command, spec.target.name) and _names(command, spec.source.name)


def test_uses_the_scene_attributes():
    spec = sample_spec("traffic", 0)
    rng = np.random.default_rng(0)
    seen = {d: c for c, d in (sample_prior_command(spec, rng) for _ in range(200))}
    t = spec.target
    assert t.position in seen["position"] or (t.position == "center" and (
        "middle" in seen["position"] or "center" in seen["position"]))
    assert t.colour in seen["colour_position"]
    assert t.description in seen["description"]
    assert seen["concept"].endswith(f"the {t.name} sign")


def test_split_and_unknown_prompt_set():
    assert split_command("put the eggplant on the left on the red plate on the right") == (
        "put the eggplant on the left", "the red plate on the right")
    assert split_command("move the carrot to the board showing a figure on a wheel")[1] == (
        "the board showing a figure on a wheel")
    with pytest.raises(UnknownPromptSetError, match="unknown prompt set"):
        sample_prior_command(sample_spec("traffic", 0), np.random.default_rng(0), "fancy")


def test_layout_accuracy_scores_each_stated_entry_of_the_scene():
    spec = sample_spec("color", 0)
    text = scene_layout(spec)
    assert layout_accuracy(text, spec) == 1.0
    assert layout_accuracy(scene_layout(spec, with_target=False), spec) == 1.0
    entries = scene_layout(spec, with_target=False).split("; ")
    assert layout_accuracy(entries[0], spec) == pytest.approx(1 / len(entries))
    assert layout_accuracy("nothing left; nothing middle", spec) == 0.0
    swapped = text.replace(" left", " LEFT").replace(" right", " left").replace(" LEFT", " right")
    if entries[0].rsplit(" ", 1)[0] != entries[-1].rsplit(" ", 1)[0]:
        assert layout_accuracy(swapped, spec) < 1.0


def test_layout_readers_take_back_what_scene_layout_writes():
    spec = sample_spec("shape", 2)
    text = scene_layout(spec)
    t = spec.target
    assert think_block(f"<think>{text}</think>\n\n<answer>x</answer>") == text
    assert think_block("<answer>x</answer>") is None
    said = text.rsplit("target: ", 1)[1]
    assert split_layout_entry(said) == (f"{t.colour} {t.shape}",
                                        {"left": "left", "center": "middle",
                                         "right": "right"}[t.position])
    assert split_layout_entry("blue arrow on the far side") == (
        "blue arrow on the far side", None)
    listed, target_entry = read_think(text)
    assert target_entry == said
    assert (f"{t.colour} {t.shape}", split_layout_entry(said)[1]) in listed
    assert read_think(scene_layout(spec, with_target=False)) is None


def test_read_think_reads_every_listing_of_a_several_object_layout():
    spec = next(s for s in (sample_spec("multi_carrot", i) for i in range(40))
                if "object: " in scene_layout(s))
    listed, target_entry = read_think(scene_layout(spec))
    places = {"left": "left", "center": "middle", "right": "right"}
    assert (f"{spec.source.colour} {spec.source.shape}", places[spec.source.position]) in listed
    assert ("object: " + f"{spec.source.colour} {spec.source.shape}",
            places[spec.source.position]) == listed[-1]
    assert all(place is not None for _, place in listed)
    assert target_entry.startswith(f"{spec.target.colour} {spec.target.shape}")


def test_scene_layout_lists_the_boards_left_to_right_and_names_the_target():
    order = {"left": 0, "middle": 1, "right": 2}
    place = {"left": "left", "center": "middle", "right": "right"}
    for spec in _specs(n=10):
        text = scene_layout(spec)
        body, target = text.rsplit(". target: ", 1)
        entry = f"{spec.target.colour} {spec.target.shape} {place[spec.target.position]}"
        assert target == entry  # the target's place comes last: the answer copies it
        listing = scene_layout(spec, with_target=False).split(". ")[-1].split("; ")
        places = [e.rsplit(" ", 1)[1] for e in listing]
        assert places == sorted(places, key=order.__getitem__)
        assert entry in listing
        # only what the camera shows: every entry is an item's colour, shape and place
        seen = {f"{i.colour} {i.shape} {place[i.position]}" for i in spec.items}
        assert set(listing) <= seen
        assert body.startswith(scene_layout(spec, with_target=False))


def test_key_last_layout_puts_the_singling_attribute_before_each_place():
    place = {"left": "left", "center": "middle", "right": "right"}
    for spec in _specs(n=10):
        text = scene_layout(spec, order="key_last")
        t = spec.target
        said = text.rsplit("target: ", 1)[1]
        # the word before the place tells the target apart wherever colour or shape can
        key = t.colour if colour_unique(spec) else t.shape
        assert said == (f"{t.shape} {t.colour}" if key == t.colour
                        else f"{t.colour} {t.shape}") + f" {place[t.position]}"
        # the readers take it back in the colour-shape order
        assert layout_accuracy(text, spec) == 1.0
        assert split_layout_entry(said) == (f"{t.colour} {t.shape}", place[t.position])
        listed, _ = read_think(text)
        assert sorted(listed) == sorted(read_think(scene_layout(spec))[0])
    with pytest.raises(UnknownLayoutOrderError, match="unknown layout order"):
        scene_layout(_specs(n=1)[0], order="shape_first")


def test_key_last_layout_of_the_object_line_keeps_its_label():
    spec = next(s for s in (sample_spec("multi_carrot", i) for i in range(40))
                if "object: " in scene_layout(s))
    listed, _ = read_think(scene_layout(spec, order="key_last"))
    assert listed[-1][0] == f"object: {spec.source.colour} {spec.source.shape}"
