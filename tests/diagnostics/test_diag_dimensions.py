"""The grounding-dimension tagger on hand-labelled commands."""

from __future__ import annotations

import pytest

from diagnostics.dimensions import (
    DIMENSIONS,
    DimensionTagger,
    build_lexicon,
    dimension_summary,
    tag_command,
    tag_frame,
)


def _item(role, kind, name, colour="", shape=""):
    return {"role": role, "kind": kind, "name": name, "colour": colour, "shape": shape,
            "position": "left", "description": "", "xy": [0.0, 0.0], "yaw": 0.0}


def _scene(task, source, target, *others):
    """A hand-made spec dict (what the log's ``spec`` holds), independent of the RNG."""
    src, tgt = _item("source", "object", *source), _item("target", *target)
    rest = [_item(*o) for o in others]
    return {"task": task, "source": src, "target": tgt, "items": [src, tgt, *rest],
            "instruction": "", "seed": 0, "split": "train", "start": "pick", "table": "grey"}


CARROT = ("carrot", "orange", "long")
TRAFFIC = _scene("traffic", CARROT, ("board", "stop", "red", "octagon"),
                 ("distractor", "board", "yield"), ("distractor", "board", "no entry"))
ARROW = _scene("arrow", CARROT, ("board", "left", "green", "arrow"),
               ("distractor", "board", "up"), ("distractor", "board", "right"))
COLOR = _scene("color", CARROT, ("board", "red", "red", "square"),
               ("distractor", "board", "green"), ("distractor", "board", "blue"))
SHAPE = _scene("shape", CARROT, ("board", "star", "yellow", "star"),
               ("distractor", "board", "circle"), ("distractor", "board", "heart"))
MULTI_CARROT = _scene("multi_carrot", ("eggplant", "purple", "long"),
                      ("plate", "blue plate", "blue", "round"),
                      ("distractor_object", "object", "banana"))
MULTI_PLATE = _scene("multi_plate", ("lemon", "yellow", "oval"), ("plate", "plate", "white"),
                     ("distractor", "plate", "blue bowl"))
PEPPER = _scene("pepper", ("pepper", "red", "bell"), ("plate", "red towel", "red"))
LAUNDRY = _scene("laundry", CARROT, ("board", "do not bleach", "black", "triangle"),
                 ("distractor", "board", "iron"), ("distractor", "board", "wash"))
PUBLIC = _scene("public_info", CARROT, ("board", "wifi", "black", "fan"),
                ("distractor", "board", "parking"), ("distractor", "board", "toilet"))
WEATHER = _scene("weather", CARROT, ("board", "sunny", "yellow", "circle"),
                 ("distractor", "board", "rainy"), ("distractor", "board", "snowy"))
ORANGES = _scene("multi_plate", ("orange", "orange", "round"),
                 ("plate", "orange bowl", "orange"), ("distractor", "plate", "plate"))

K, R = "object_name_kept", "object_name_replaced"
TK, TR, D = "target_name_kept", "target_name_replaced", "distractor_named"
COL, SHP, SIZ, MAT = "colour", "shape", "size", "material"
ABS, REL, VIS = "position_absolute", "position_relative", "visual_description"

# (command, scene, every dimension that must be set; all others must be unset)
LABELLED = [
    ("put carrot on stop sign", TRAFFIC, {K, TK}),
    ("put the carrot on the red octagon on the left", TRAFFIC, {COL, SHP, ABS, K, TR}),
    ("put the carrot on the red sign with a white rim", TRAFFIC, {COL, VIS, K, TR}),
    ("put the orange object on the board in the middle", TRAFFIC, {COL, ABS, R, TR}),
    ("put the carrot on the stop sign, not the yield sign", TRAFFIC, {K, TK, D}),
    ("put carrot on the sign next to the triangle", TRAFFIC, {REL, SHP, K, TR}),
    ("position the carrot on top of the stop sign", TRAFFIC, {K, TK}),
    ("put carrot on the large red and white sign", TRAFFIC, {SIZ, COL, K, TR}),
    ("put carrot on arrow left sign", ARROW, {K, TK}),
    ("put the carrot on the green arrow pointing left", ARROW, {COL, SHP, VIS, K, TR}),
    ("put the carrot on the board on the left", ARROW, {ABS, K, TR}),
    ("place carrot to the left of the up arrow", ARROW, {REL, K, TR, D}),
    ("put carrot on red", COLOR, {COL, K, TK}),
    ("put the carrot on the red board on the right", COLOR, {COL, ABS, K, TK}),
    ("put the carrot on the green board", COLOR, {COL, K, TR, D}),
    ("put carrot on star", SHAPE, {SHP, K, TK}),
    ("put the carrot on the yellow star", SHAPE, {COL, SHP, K, TK}),
    ("put the carrot on the yellow five-pointed figure", SHAPE, {COL, VIS, K, TR}),
    ("put eggplant on blue plate", MULTI_CARROT, {K, TK}),
    ("put the purple long object on the left on the blue plate", MULTI_CARROT,
     {COL, SHP, ABS, R, TK}),
    ("put the eggplant, not the banana, on the plate", MULTI_CARROT, {K, TR, D}),
    ("put the small purple vegetable on the blue plate", MULTI_CARROT, {SIZ, COL, R, TK}),
    ("put lemon on plate", MULTI_PLATE, {K, TK}),
    ("put the lemon on the white plate on the right", MULTI_PLATE, {COL, ABS, K, TK}),
    ("put the yellow oval fruit on the dish next to the blue bowl", MULTI_PLATE,
     {COL, SHP, REL, R, TR, D}),
    ("set the lemon down on the plate in front of you", MULTI_PLATE, {REL, K, TK}),
    ("put the red bell-shaped object with a green stem on the red towel", PEPPER,
     {COL, SHP, VIS, R, TK}),
    ("put pepper on the striped cloth", PEPPER, {VIS, MAT, K, TR}),
    ("put carrot on do not bleach icon", LAUNDRY, {K, TK}),
    ("put the carrot on the black triangle crossed out with a red X", LAUNDRY,
     {COL, SHP, VIS, K, TR}),
    ("put carrot on the black fan of curved bars above a dot", PUBLIC,
     {COL, VIS, SHP, REL, K, TR}),
    ("move the carrot onto the yellow circle with rays at the top", WEATHER,
     {COL, SHP, VIS, ABS, K, TR}),
    ("put the orange on the orange bowl", ORANGES, {K, TK}),
    ("put the round orange ball on the left on the plate", ORANGES, {SHP, COL, ABS, R, TR, D}),
    ("put the big wooden block behind the cup", None, {SIZ, MAT, SHP, REL}),
    ("put it on the left", None, {ABS}),
]


@pytest.mark.parametrize(("command", "scene", "expected"), LABELLED,
                         ids=[c for c, _, _ in LABELLED])
def test_tagger_matches_hand_labels(command, scene, expected):
    tags = tag_command(command, scene)
    got = {d for d in DIMENSIONS if tags.dims[d]}
    assert got == expected, f"{command!r}: extra {got - expected}, missing {expected - got}"


def test_hand_labelled_set_is_large_and_covers_every_dimension():
    assert len(LABELLED) >= 25
    covered = set().union(*(e for _, _, e in LABELLED))
    assert covered == set(DIMENSIONS)


def test_lexicons_include_the_suite_vocabulary():
    from grounder.envs import icons, objects

    lex = build_lexicon()
    assert set(icons.COLOURS) <= lex.colour
    assert {o.colour for o in objects.OBJECTS} <= lex.colour
    assert {"octagon", "crescent", "diamond", "cylinder"} <= lex.shape
    # Pictogram nouns of the suite describe what is drawn, not a geometric shape.
    assert "cloud" in lex.visual_description and "cloud" not in lex.shape
    assert {"rays", "rim", "cigarette", "leaves"} <= lex.visual_description


def test_length_in_words_and_tokens():
    approx = DimensionTagger(count_tokens="approx").fit()
    tags = approx.tag("put the carrot on the red board, on the left")
    assert tags.words == 10 and tags.tokens == 11  # the comma is a token of its own
    bpe = DimensionTagger().fit()
    assert bpe.tokenizer_ in ("minivla", "approx")
    assert bpe.tag("put carrot on stop sign").tokens >= 5
    assert DimensionTagger(count_tokens=lambda t: 42).fit().tag("go").tokens == 42
    assert DimensionTagger(count_tokens=None).fit().tag("go").tokens == -1


def test_delexicalised_text_keeps_the_structure_not_the_words():
    a = tag_command("put the carrot on the red board on the left", TRAFFIC)
    b = tag_command("put the carrot on the blue board on the right", TRAFFIC)
    assert a.delexicalised == b.delexicalised == "put the item on the colour board on the position"


def test_real_specs_and_frames():
    import pandas as pd

    from grounder.envs import sample_spec

    spec = sample_spec("traffic", 4, "train", "grasped")
    frame = pd.DataFrame({"command": [spec.instruction, "put carrot on the board"],
                          "spec": [spec.to_dict(), spec.to_dict()]})
    tags = tag_frame(frame)
    assert list(tags.index) == list(frame.index)
    assert tags.loc[0, TK] and tags.loc[1, TR]
    # An EpisodeSpec works as well as its dict.
    assert tag_command(spec.instruction, spec).dims[TK]
    summary = dimension_summary(tags, [0.0, 1.0])
    row = summary.set_index("dimension").loc[TR]
    assert row["share"] == 0.5 and row["success_with"] == 1.0 and row["success_without"] == 0.0


def test_without_ground_truth_name_dimensions_are_off():
    tags = tag_command("put carrot on stop sign")
    assert not any(tags.dims[d] for d in (K, R, TK, TR, D))
