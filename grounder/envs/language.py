"""Grounded language built from an episode's ground truth.

Two users: the embedded VLA's training data (Bridge-like templated instructions that
describe targets by colour, position and simple shape words and never name the abstract
concepts) and the evaluator's ``oracle`` policy (the ceiling of language-space
optimisation: a command built from the ground truth).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from grounder.envs.spec import EpisodeSpec, SceneItem

POSITION_WORDS = {"left": ("left",), "center": ("middle", "center"), "right": ("right",)}

# Bridge-style phrasings; {src} is the source phrase, {tgt} the target phrase.
TEMPLATES: tuple[str, ...] = (
    "put {src} on {tgt}",
    "put {src} on {tgt}",
    "place {src} on {tgt}",
    "move {src} to {tgt}",
    "pick up {src} and put it on {tgt}",
    "put {src} onto {tgt}",
)


def _position_word(position: str, rng: np.random.Generator | None) -> str:
    words = POSITION_WORDS[position]
    return words[0] if rng is None else words[int(rng.integers(len(words)))]


def place_phrase(position: str, word: str | None = None) -> str:
    """'on the left', 'in the middle' (or 'in the center'), 'on the right': the centre
    takes 'in', as in Bridge's instructions and the training language."""
    word = word or POSITION_WORDS[position][0]
    return f"{'in' if position == 'center' else 'on'} the {word}"


def _unique(items: Sequence[SceneItem], item: SceneItem, key) -> bool:
    return sum(key(i) == key(item) for i in items) == 1


def _receptacle_noun(item: SceneItem) -> str:
    return "board" if item.kind == "board" else item.name.split()[-1]


def target_phrases(spec: EpisodeSpec, rng: np.random.Generator | None = None) -> list[str]:
    """Grounded descriptions of the target that are unambiguous in this scene.

    Uses colour, position and shape words only (plus the receptacle's familiar noun for
    RL4VLA plates); never the concept name.
    """
    t = spec.target
    peers = [i for i in spec.items if i.kind == t.kind]
    noun = _receptacle_noun(t)
    word = _position_word(t.position, rng)
    place = place_phrase(t.position, word)
    out = [f"the {t.colour} {noun} {place}", f"the {noun} {place}"]
    if len(peers) == 1:
        out += [f"the {noun}", f"the {t.colour} {noun}"]
    if _unique(peers, t, lambda i: i.colour):
        out += [f"the {t.colour} {noun}"]
        if t.kind == "board":
            out += [f"the {t.colour} {t.shape}", f"the {t.colour} sign"]
    if t.kind == "board" and _unique(peers, t, lambda i: i.shape):
        out += [f"the {t.shape} {place}", f"the {t.colour} {t.shape} {place}"]
    if len(peers) > 1:
        out += [f"the {word} {noun}"]
    return list(dict.fromkeys(out))


def source_phrases(spec: EpisodeSpec, name_known: bool = True) -> list[str]:
    """Descriptions of the source object; its name only when ``name_known``."""
    s = spec.source
    objs = [i for i in spec.items if i.kind == "object"]
    out = [f"the {s.description}"]
    if _unique(objs, s, lambda i: i.colour):
        out.append(f"the {s.colour} object")
    if len(objs) > 1:
        out.append(f"the {s.description} {place_phrase(s.position)}")
    if name_known:
        out += [f"the {s.name}", s.name]
    return list(dict.fromkeys(out))


def names_position(phrase: str) -> bool:
    """Whether a phrase uses a position word (left / middle / center / right)."""
    words = set(phrase.split())
    return any(w in words for ws in POSITION_WORDS.values() for w in ws)


def oracle_command(spec: EpisodeSpec) -> str:
    """The ground-truth grounded command: colour + position of the target (and of the
    source when a distractor object is present)."""
    t = spec.target
    noun = _receptacle_noun(t)
    objs = [i for i in spec.items if i.kind == "object"]
    src = "the carrot" if spec.family == "vl_think" else f"the {spec.source.description}"
    if len(objs) > 1:
        src = f"{src} {place_phrase(spec.source.position)}"
    return f"put {src} on the {t.colour} {noun} {place_phrase(t.position)}"


# ---- the language-following profile: commands that use only the asked dimensions --------
TRUTH_DIMENSIONS: tuple[str, ...] = (
    "colour", "shape", "place", "colour+shape", "colour+place", "description", "name",
    "concept",
)
"""Dimensions of ``truth:<dims>`` commands. ``colour``, ``shape`` and ``place`` combine
with ``+`` in any order; ``description`` is the item's visual description, ``name`` its
own name (RL4VLA objects and receptacles; VL-Think boards have none but their concept)
and ``concept`` the benchmark's name for it (what the raw instruction says)."""
ATTRIBUTES: tuple[str, ...] = ("colour", "shape", "place")
# Shape labels that are geometric words (every other label, e.g. a laundry 'tub' or a
# weather 'cloud', names what is drawn and is a visual description, not a shape).
GEOMETRIC_SHAPES = frozenset("""
    circle square rectangle triangle star heart diamond pentagon hexagon octagon cross
    crescent arrow round long oval curved cube cylinder dome wedge ring
    """.split())
# Object shape labels that read as adjectives ('the long object'); the others are nouns.
_SHAPE_ADJECTIVES = frozenset({"round", "long", "oval", "curved"})
PLACE_PHRASES: dict[str, str] = {p: place_phrase(p) for p in POSITION_WORDS}


class UnknownDimensionError(ValueError):
    """A ``truth:`` dimension that the profile does not define."""


def parse_dimensions(text: str) -> tuple[str, ...]:
    """``"colour+place"`` -> ``("colour", "place")``: a :data:`TRUTH_DIMENSIONS` entry or
    any ``+`` combination of :data:`ATTRIBUTES`, in canonical order.

    Raises:
        UnknownDimensionError: one line listing the dimensions.
    """
    parts = [p.strip() for p in text.replace("color", "colour").split("+") if p.strip()]
    ok = bool(parts) and (
        (len(parts) == 1 and parts[0] in TRUTH_DIMENSIONS)
        or all(p in ATTRIBUTES for p in parts) and len(set(parts)) == len(parts))
    if not ok:
        raise UnknownDimensionError(
            f"unknown truth dimension {text!r}; choose {', '.join(TRUTH_DIMENSIONS)} "
            f"(or a '+' combination of {', '.join(ATTRIBUTES)})")
    return tuple(p for p in (*ATTRIBUTES, "description", "name", "concept") if p in parts)


def _peers(spec: EpisodeSpec, item: SceneItem) -> list[SceneItem]:
    return [i for i in spec.items if i.kind == item.kind]


def _concept_phrase(spec: EpisodeSpec) -> str:
    """The target as the benchmark's instruction names it ('the stop sign')."""
    from grounder.envs.tasks import task_info

    t = spec.target
    if spec.family != "vl_think":
        return f"the {t.name}"
    tail = task_info(spec.task).template.split(" on ", 1)[1].format(target=t.name)
    return f"the {tail} board" if spec.task == "color" else f"the {tail}"


def describe_item(spec: EpisodeSpec, item: SceneItem, dims: Sequence[str]) -> str | None:
    """A phrase naming ``item`` by ``dims`` only (see :func:`parse_dimensions`), or None
    when those dimensions do not single it out among the scene's items of its kind.

    Attribute phrases use a generic noun (``board``, ``object``, ``one`` for receptacles)
    so they carry no name: ``the red board``, ``the triangle on the left``, ``the long
    object``, ``the blue one in the middle``.
    """
    dims = tuple(dims)
    peers = _peers(spec, item)
    if dims == ("concept",):
        if item.role == "target":
            return _concept_phrase(spec)
        return f"the {item.name}"
    if dims == ("name",):
        return None if item.kind == "board" else f"the {item.name}"
    if dims == ("description",):
        return f"the {item.description}" if _unique(
            peers, item, lambda i: i.description) else None
    if "shape" in dims and (item.shape not in GEOMETRIC_SHAPES
                            or (item.kind != "board" and item.shape == item.name)):
        # a pictorial label, or an object whose shape word is its name ('cube'); a Shape
        # task board is named by its shape, which is what it looks like
        return None
    keys = {"colour": lambda i: i.colour, "shape": lambda i: i.shape,
            "place": lambda i: i.position}
    if not _unique(peers, item, lambda i: tuple(keys[d](i) for d in dims)):
        return None
    generic = {"board": "board", "plate": "one", "object": "object"}[item.kind]
    words = ["the"]
    if "colour" in dims:
        words.append(item.colour)
    if "shape" in dims:
        if item.kind == "board":
            words.append(item.shape)  # 'the red triangle'
        elif item.shape in _SHAPE_ADJECTIVES:
            words += [item.shape, generic]  # 'the long object', 'the round one'
        else:
            words.append(item.shape)  # 'the blue cube'
    else:
        words.append(generic)
    if "place" in dims:
        words.append(PLACE_PHRASES[item.position])
    return " ".join(words)


def truth_command(spec: EpisodeSpec, dims: str | Sequence[str]) -> str | None:
    """The ground-truth command naming the target (and, in RL4VLA, the source object)
    by ``dims`` only, e.g. ``truth_command(spec, "colour")`` -> ``put the carrot on the
    red board``; None when the dimensions cannot single them out in this scene (the
    evaluator counts such episodes in its notes instead of running another command).
    VL-Think's source is always the carrot, named as such."""
    dims = parse_dimensions(dims) if isinstance(dims, str) else tuple(dims)
    tgt = describe_item(spec, spec.target, dims)
    if spec.family == "vl_think":
        src = "the carrot"
    else:
        src = describe_item(spec, spec.source, dims)
    if tgt is None or src is None:
        return None
    return f"put {src} on {tgt}"


# ---- Bridge-like training language (the embedded MiniVLA's demonstrations) -------------
# How often each way of naming the target is drawn (among those that single it out in the
# scene). Place words are a minority, as in Bridge; colour and shape must each carry the
# instruction on their own often enough that neither can be ignored.
TRAINING_TARGET_WEIGHTS: dict[tuple[str, ...], float] = {
    ("colour",): 0.26, ("shape",): 0.20, ("colour", "shape"): 0.14, ("description",): 0.08,
    ("name",): 0.12, ("place",): 0.10, ("colour", "place"): 0.06, ("shape", "place"): 0.04,
}
TRAINING_SOURCE_WEIGHTS: dict[tuple[str, ...], float] = {
    ("name",): 0.40, ("colour",): 0.20, ("shape",): 0.12, ("colour", "shape"): 0.10,
    ("description",): 0.10, ("place",): 0.05, ("colour", "place"): 0.03,
}


def _draw(spec: EpisodeSpec, item: SceneItem, weights: dict[tuple[str, ...], float],
          rng: np.random.Generator, allowed=lambda dims: True) -> str:
    alone = len(_peers(spec, item)) == 1  # a place word says nothing about a lone item
    options = [(describe_item(spec, item, d), w) for d, w in weights.items()
               if allowed(d) and not (alone and "place" in d)]
    options = [(p, w) for p, w in options if p is not None]
    if not options:  # place always singles an item out of the suite's scenes
        return describe_item(spec, item, ("colour", "shape", "place")) or f"the {item.name}"
    w = np.array([o[1] for o in options])
    return options[int(rng.choice(len(options), p=w / w.sum()))][0]


def training_instruction(spec: EpisodeSpec, rng: np.random.Generator,
                         known_object_names: frozenset[str] = frozenset()) -> str:
    """One random Bridge-like instruction for a demonstration of ``spec``.

    The target is named by colour, shape, colour + shape, its visual description, its
    own name (receptacles only) or, in a minority of instructions, its place, each drawn
    by :data:`TRAINING_TARGET_WEIGHTS` among the phrases that single it out in this scene;
    boards are never named by their concept. The source object is named only when it is
    in ``known_object_names`` (the objects a real robot dataset would name), otherwise
    described; VL-Think's carrot is named or described.
    """
    tgt = _draw(spec, spec.target, TRAINING_TARGET_WEIGHTS, rng)
    src = _draw(spec, spec.source, TRAINING_SOURCE_WEIGHTS, rng,
                allowed=lambda d: d != ("name",) or spec.source.name in known_object_names)
    template = TEMPLATES[int(rng.integers(len(TEMPLATES)))]
    return template.format(src=src, tgt=tgt)
