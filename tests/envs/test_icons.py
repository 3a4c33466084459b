"""Fast tests of the procedural concept icons (grounder.envs.icons); no simulator needed."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from grounder.envs import icons

# The robot camera is 128 px and a board face spans ~20-30 px, so distinctness is checked at
# 24 px.  Metric: mean absolute RGB difference (0-255) between two renders.  Measured minima:
# ~10.7 for shapes in yellow or pink (the lowest-contrast fills on the white face; circle vs
# square), >= 23 for every other task (laundry "X" vs "do not X" pairs are the closest);
# thresholds leave headroom without admitting near-duplicates.
LOW_RES = 24
MIN_DIFF = {"shape": 8.0}
MIN_DIFF_DEFAULT = 15.0
MIN_SIZES = {"arrow": 4, "color": 8, "shape": 10, "laundry": 10, "traffic": 12,
             "public_info": 10, "weather": 8}
COLOUR_WORDS = ("red", "green", "blue", "yellow", "orange", "purple", "pink", "brown")


def _render(concept: icons.Concept, size: int = LOW_RES, colour: str | None = None) -> np.ndarray:
    img = icons.draw_concept(concept, size=size, colour=colour)
    assert img.mode == "RGB" and img.size == (size, size)
    return np.asarray(img, dtype=np.float32)


def _min_pairwise(arrays: dict[str, np.ndarray]) -> tuple[float, str, str]:
    return min(
        (float(np.abs(arrays[a] - arrays[b]).mean()), a, b)
        for a, b in itertools.combinations(arrays, 2)
    )


def test_tasks_and_vocabulary_sizes() -> None:
    assert set(icons.VOCABULARY) == set(icons.TASKS) == set(MIN_SIZES)
    for task, minimum in MIN_SIZES.items():
        vocab = icons.concepts(task)
        assert len(vocab) >= minimum, task
        names = [c.name for c in vocab]
        assert len(set(names)) == len(names), f"duplicate names in {task}"
        assert all(c.task == task and c.shape and c.description for c in vocab)


def test_colours_vocabulary() -> None:
    # Other modules take list(COLOURS)[:8] as the Color-task / shape-colour vocabulary.
    assert tuple(icons.COLOURS)[:8] == COLOUR_WORDS
    assert [c.name for c in icons.concepts("color")] == list(COLOUR_WORDS)
    for rgb in icons.COLOURS.values():
        assert len(rgb) == 3 and all(0 <= v <= 255 for v in rgb)
    rgbs = np.array([icons.COLOURS[w] for w in COLOUR_WORDS], dtype=float)
    gaps = [np.abs(a - b).mean() for a, b in itertools.combinations(rgbs, 2)]
    assert min(gaps) > 30  # well separated: orange/yellow is the closest pair


def test_concept_fields() -> None:
    for task in icons.TASKS:
        for c in icons.concepts(task):
            # Shapes get their colour per episode; everything else has an intrinsic colour.
            assert (c.colour == "") == (task == "shape"), c
            if task != "color":  # for plain colours the name *is* the description
                assert c.name not in c.description, c
    assert icons.get_concept("traffic", "stop").shape == "octagon"
    assert icons.get_concept("traffic", "stop").colour == "red"
    for task, name in (("public_info", "no smoking"), ("weather", "sunny"), ("arrow", "up"),
                       ("shape", "star"), ("color", "red"), ("laundry", "do not bleach")):
        assert icons.get_concept(task, name).name == name


def test_unknown_task_and_names_raise() -> None:
    with pytest.raises(ValueError, match="unknown task 'nope'") as err:
        icons.concepts("nope")
    message = str(err.value)
    assert "\n" not in message and all(t in message for t in icons.TASKS)
    with pytest.raises(ValueError, match="unknown task"):
        icons.get_concept("nope", "stop")
    with pytest.raises(ValueError, match="unknown concept 'stop'"):
        icons.get_concept("weather", "stop")
    with pytest.raises(ValueError, match="unknown colour"):
        icons.draw_concept(icons.get_concept("shape", "star"), colour="mauve")
    with pytest.raises(ValueError, match="not in VOCABULARY"):
        icons.draw_concept(icons.Concept("shape", "blob", "", "blob", "a blob"))
    with pytest.raises(ValueError):
        icons.contact_sheet("nope")


@pytest.mark.parametrize("size", [1, 24, 96, 256])
def test_sizes(size: int) -> None:
    img = icons.draw_concept(icons.get_concept("traffic", "yield"), size=size)
    assert img.mode == "RGB" and img.size == (size, size)


def test_deterministic() -> None:
    for task in icons.TASKS:
        for c in icons.concepts(task):
            a = icons.draw_concept(c, size=32, colour="green" if task == "shape" else None)
            b = icons.draw_concept(c, size=32, colour="green" if task == "shape" else None)
            assert a.tobytes() == b.tobytes(), c
    assert icons.contact_sheet("laundry").tobytes() == icons.contact_sheet("laundry").tobytes()


def test_colour_argument() -> None:
    star = icons.get_concept("shape", "star")
    red, blue = _render(star, 64, "red"), _render(star, 64, "blue")
    assert np.abs(red - blue).mean() > 10
    # Default colour for shapes, and intrinsic colours ignore the argument.
    assert np.array_equal(_render(star, 64), _render(star, 64, icons.DEFAULT_SHAPE_COLOUR))
    stop = icons.get_concept("traffic", "stop")
    assert np.array_equal(_render(stop, 64), _render(stop, 64, "blue"))
    # A plain colour board is (away from its thin border) the named colour.
    for word in COLOUR_WORDS:
        centre = _render(icons.get_concept("color", word), 64)[16:48, 16:48]
        assert np.abs(centre - np.array(icons.COLOURS[word])).max() <= 2, word


def test_icons_non_blank_with_visible_margin() -> None:
    for task in icons.TASKS:
        for c in icons.concepts(task):
            img = _render(c, 96, "red" if task == "shape" else None)
            centre = img[12:84, 12:84]
            if task == "color":
                continue
            # Pictogram present: a sizeable share of the inner face differs from the face.
            face = np.array(icons._FACE, dtype=np.float32)
            ink = (np.abs(centre - face).max(axis=2) > 60).mean()
            assert ink > 0.08, (c.name, ink)
            # Margin: the outermost ring of pixels stays light and grey (frame/face only), so
            # the board edge remains visible.
            ring = np.concatenate([img[:2].reshape(-1, 3), img[-2:].reshape(-1, 3),
                                   img[:, :2].reshape(-1, 3), img[:, -2:].reshape(-1, 3)])
            assert ring.min() > 140 and np.ptp(ring, axis=1).max() < 30, c.name


@pytest.mark.parametrize("task", icons.TASKS)
def test_concepts_distinct_at_low_resolution(task: str) -> None:
    threshold = MIN_DIFF.get(task, MIN_DIFF_DEFAULT)
    # Shapes must differ by silhouette alone, so compare them in one colour, for every colour.
    colours: tuple[str | None, ...] = COLOUR_WORDS if task == "shape" else (None,)
    for colour in colours:
        arrays = {c.name: _render(c, LOW_RES, colour) for c in icons.concepts(task)}
        diff, a, b = _min_pairwise(arrays)
        assert diff > threshold, f"{task}/{colour}: {a!r} vs {b!r} differ by only {diff:.1f}"


def test_contact_sheet_layout() -> None:
    sheet = icons.contact_sheet("traffic", size=32)
    n = len(icons.concepts("traffic"))
    assert sheet.mode == "RGB"
    # 5 columns of 128 px tiles (32 px upscaled x4) plus padding; enough rows for all.
    assert sheet.width == 5 * (128 + 6) + 6
    assert sheet.height >= -(-n // 5) * 128
    cycled = icons.contact_sheet("shape", size=24, colour_cycle=True)
    plain = icons.contact_sheet("shape", size=24, colour_cycle=False)
    assert cycled.size == plain.size and cycled.tobytes() != plain.tobytes()
