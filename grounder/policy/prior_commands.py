"""The command-space prior as a sampler: grounded commands for one episode's scene.

The guided prompt set (:mod:`.prompts`) asks a VLM to ground the target in what can be
seen. :func:`sample_prior_command` writes the commands a capable VLM following that prior
would write, from the scene's ground truth (:class:`~grounder.envs.spec.EpisodeSpec`), one
**grounding dimension** at a time:

- ``concept``: keep the benchmark's name ("put the carrot on the stop sign");
- ``colour``: the target's colour, only when no other peer shares it ("the red board");
- ``position``: where it is as the camera sees it ("the board on the left");
- ``colour_position``: both ("the red board on the left");
- ``shape``: colour + shape noun, with position when that pair is not unique ("the red
  octagon"); boards only — every plate is round;
- ``description``: what is drawn on it ("the board showing a yellow disc with rays").

Verbs are paraphrased (put / place / move ... onto ...). In the VL-Think family the source
is always the carrot; in the RL4VLA family the source object is named or described along
the same dimension (half the time by its name, which a VLA may know) and the receptacle
by its familiar noun.

The ``simple`` prompt set (the paper's "no reasoning" ablation) gets surface paraphrases
of the instruction that keep every name: dimension ``paraphrase``.

Dimensions are drawn with fixed weights (:data:`DIMENSION_WEIGHTS`, uniform) among those
available in the scene, so the warm-started policy spreads its mass over all of them and
GRPO has something to select among. Everything is a pure function of ``(spec, rng)``.

:func:`classify_command` and :func:`grounding_check` read commands back with the same
vocabulary (the benchmark of the warm-started policy uses them).
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from grounder.envs import icons, objects
from grounder.envs.language import (
    POSITION_WORDS,
    _position_word,
    _receptacle_noun,
    _unique,
    place_phrase,
)
from grounder.envs.spec import EpisodeSpec, SceneItem
from grounder.envs.tasks import RL4VLA_TEMPLATES, task_info

DIMENSIONS: tuple[str, ...] = ("concept", "colour", "position", "colour_position", "shape",
                               "description")
SIMPLE_DIMENSIONS: tuple[str, ...] = ("paraphrase",)
PROMPT_SET_DIMENSIONS: dict[str, tuple[str, ...]] = {"guided": DIMENSIONS,
                                                     "simple": SIMPLE_DIMENSIONS}
# Roughly uniform on purpose: the prior should not prefer a dimension; GRPO selects.
DIMENSION_WEIGHTS: dict[str, float] = {d: 1.0 for d in DIMENSIONS}

# Bridge-like verb frames of the guided commands. Every frame ends in "<prep> {tgt}" with
# prep in on/onto/to, which is how :func:`split_command` finds the target phrase.
VERB_FRAMES: tuple[str, ...] = (
    "put {src} on {tgt}",
    "place {src} on {tgt}",
    "move {src} onto {tgt}",
    "put {src} onto {tgt}",
    "set {src} down on {tgt}",
    "move {src} to {tgt}",
)
# A source named in the command (not only described), as often as not.
SOURCE_NAME_PROB = 0.5


class UnknownPromptSetError(ValueError):
    """A prompt set the sampler does not know."""


# ---- small phrase helpers ----------------------------------------------------------------
def _pick(rng: np.random.Generator, options: Sequence[str]) -> str:
    return options[int(rng.integers(len(options)))]


def _pos(position: str, rng: np.random.Generator) -> str:
    return _position_word(position, rng)


def _place(position: str, rng: np.random.Generator) -> str:
    """'on the left' / 'in the middle' / 'in the center' / 'on the right', drawn."""
    return place_phrase(position, _pos(position, rng))


def _article(phrase: str) -> str:
    """'a' / 'an' before a description, none before a count or 'plain'."""
    first = phrase.split()[0]
    if first in ("two", "three", "four", "five", "plain"):
        return phrase
    return ("an " if first[0] in "aeiou" else "a ") + phrase


def _peers(spec: EpisodeSpec, item: SceneItem) -> list[SceneItem]:
    """Items of the same kind as ``item`` (boards, plates, or objects)."""
    return [i for i in spec.items if i.kind == item.kind]


def _concept_tail(spec: EpisodeSpec) -> str:
    """The target's name as the benchmark's template writes it, e.g. 'stop sign'."""
    t = spec.target
    if spec.family != "vl_think":
        return t.name
    tail = task_info(spec.task).template.split(" on ", 1)[1].format(target=t.name)
    if tail == t.name and spec.task == "color":
        tail = f"{t.name} board"  # 'put the carrot on the red' is not English
    return tail


def concept_phrases(spec: EpisodeSpec) -> list[str]:
    """Every way :func:`concept_phrase` names the target by its concept."""
    options = [f"the {_concept_tail(spec)}"]
    if spec.task == "arrow":
        options.append(f"the arrow pointing {spec.target.name}")
    elif spec.task in ("weather", "laundry"):
        options.append(f"the {spec.target.name} symbol")
    return list(dict.fromkeys(options))


def concept_phrase(spec: EpisodeSpec, rng: np.random.Generator) -> str:
    """The target named by its concept (what the raw instruction does)."""
    return _pick(rng, concept_phrases(spec))


# ---- availability ------------------------------------------------------------------------
def colour_unique(spec: EpisodeSpec, item: SceneItem | None = None) -> bool:
    """``item`` (default: the target) is the only one of its kind with its colour."""
    item = item or spec.target
    return _unique(_peers(spec, item), item, lambda i: i.colour)


def available_dimensions(spec: EpisodeSpec, prompt_set: str = "guided") -> tuple[str, ...]:
    """The dimensions :func:`sample_prior_command` can use in this scene."""
    if prompt_set not in PROMPT_SET_DIMENSIONS:
        raise UnknownPromptSetError(f"unknown prompt set {prompt_set!r}; choose "
                                    f"{', '.join(PROMPT_SET_DIMENSIONS)}")
    if prompt_set == "simple":
        return SIMPLE_DIMENSIONS
    out = list(DIMENSIONS)
    if not colour_unique(spec):
        out.remove("colour")  # colour alone would not single the target out
    if spec.target.kind != "board":
        out.remove("shape")  # every receptacle is 'round': the shape word says nothing
    return tuple(out)


# ---- target and source phrases -----------------------------------------------------------
def target_phrase(spec: EpisodeSpec, dimension: str, rng: np.random.Generator) -> str:
    """The target described along one dimension (raises ValueError if unavailable)."""
    t = spec.target
    noun = _receptacle_noun(t)
    peers = _peers(spec, t)
    if dimension == "concept":
        return concept_phrase(spec, rng)
    if dimension == "colour":
        if not colour_unique(spec):
            raise ValueError(f"colour is not unique in {spec.episode_id}")
        options = [f"the {t.colour} {noun}"]
        if t.kind == "board":
            options.append(f"the {t.colour} sign")
        return _pick(rng, options)
    if dimension == "position":
        return _pick(rng, [f"the {noun} {_place(t.position, rng)}",
                           f"the {_pos(t.position, rng)} {noun}"])
    if dimension == "colour_position":
        return f"the {t.colour} {noun} {_place(t.position, rng)}"
    if dimension == "shape":
        if t.kind != "board":
            raise ValueError("shape is for boards only")
        if _unique(peers, t, lambda i: (i.colour, i.shape)):
            return f"the {t.colour} {t.shape}"
        return f"the {t.shape} {_place(t.position, rng)}"
    if dimension == "description":
        desc = t.description
        if t.kind != "board" or desc.startswith("plain"):
            return f"the {desc}"
        return _pick(rng, [f"the {desc}", f"the board showing {_article(desc)}",
                           f"the board with {_article(desc)} on it"])
    raise ValueError(f"unknown dimension {dimension!r}; choose {', '.join(DIMENSIONS)}")


def source_phrase(spec: EpisodeSpec, dimension: str, rng: np.random.Generator) -> str:
    """The object to move: the carrot in VL-Think; in RL4VLA named, or described along
    ``dimension`` (colour only when unique among the objects, position only when there is
    more than one object)."""
    s = spec.source
    if spec.family == "vl_think":
        return "the carrot"
    several = len(_peers(spec, s)) > 1
    if dimension == "concept" or rng.random() < SOURCE_NAME_PROB:
        base = f"the {s.name}"
        if several and dimension in ("position", "colour_position"):
            base += f" {_place(s.position, rng)}"
        return base
    if dimension == "description":
        return f"the {s.description}"
    if dimension in ("colour", "shape"):
        return f"the {s.colour} object" if colour_unique(spec, s) else f"the {s.colour} {s.name}"
    if dimension == "position":
        return f"the {s.name} {_place(s.position, rng)}" if several else f"the {s.name}"
    if dimension == "colour_position":
        if several:
            return f"the {s.colour} object {_place(s.position, rng)}"
        return f"the {s.colour} object" if colour_unique(spec, s) else f"the {s.name}"
    raise ValueError(f"unknown dimension {dimension!r}")


# ---- the sampler -------------------------------------------------------------------------
def sample_dimension(spec: EpisodeSpec, rng: np.random.Generator,
                     prompt_set: str = "guided") -> str:
    """One dimension, by :data:`DIMENSION_WEIGHTS` among the available ones."""
    dims = available_dimensions(spec, prompt_set)
    if prompt_set == "simple":
        return dims[0]
    w = np.array([DIMENSION_WEIGHTS[d] for d in dims], float)
    return dims[int(rng.choice(len(dims), p=w / w.sum()))]


def paraphrase_command(spec: EpisodeSpec, rng: np.random.Generator) -> str:
    """A surface paraphrase of the instruction that keeps every name (``simple`` set)."""
    src = spec.source.name
    template = _pick(rng, RL4VLA_TEMPLATES[1:])  # 'place the {object} on the {target}' ...
    return template.format(object=src, target=_concept_tail(spec))


def sample_prior_command(spec: EpisodeSpec, rng: np.random.Generator,
                         prompt_set: str = "guided") -> tuple[str, str]:
    """One command from the command-space prior for ``spec``: ``(command, dimension)``.

    ``prompt_set`` ``guided`` varies along :data:`DIMENSIONS`; ``simple`` returns
    ``(paraphrase, "paraphrase")``. Deterministic given the generator's state.

    Raises:
        UnknownPromptSetError: unknown ``prompt_set``.
    """
    dim = sample_dimension(spec, rng, prompt_set)
    if dim == "paraphrase":
        return paraphrase_command(spec, rng), dim
    frame = _pick(rng, VERB_FRAMES)
    src = source_phrase(spec, dim, rng)
    tgt = target_phrase(spec, dim, rng)
    return frame.format(src=src, tgt=tgt), dim


_LEFT_TO_RIGHT = {"left": 0, "center": 1, "right": 2}
# One token per place in the think block's layout (see scene_layout).
LAYOUT_PLACES = {"left": "left", "center": "middle", "right": "right"}
# Word orders of a layout entry (scene_layout): ``colour_shape`` always ("blue arrow
# middle"); ``key_last`` puts last, right before the place, the attribute that singles the
# listed item out ("arrow blue middle" among three arrows).
LAYOUT_ORDERS: tuple[str, ...] = ("colour_shape", "key_last")


class UnknownLayoutOrderError(ValueError):
    """A layout order that is not one of :data:`LAYOUT_ORDERS`."""


def _key_attribute(peers: Sequence[SceneItem], item: SceneItem | None) -> str:
    """``colour`` or ``shape``: the attribute a ``key_last`` listing puts before each place.

    With the item the line is about (the target, the object), colour when no peer shares
    its colour, else shape. Without one (the listing alone, what the image determines),
    colour when every peer's colour differs, else shape.
    """
    if item is not None:
        return "colour" if _unique(peers, item, lambda i: i.colour) else "shape"
    return "colour" if len({p.colour for p in peers}) == len(peers) else "shape"


def scene_layout(spec: EpisodeSpec, with_target: bool = True,
                 order: str = "colour_shape") -> str:
    """The grounding reasoning of a ``<think>`` block: the scene's items of the target's
    kind (and the objects, when there are several) left to right as the camera sees them,
    each as colour + shape + place word, then the object's (when there are several) and
    the target's, e.g. ``purple arrow left; blue arrow middle; green arrow right. target:
    blue arrow middle`` (``with_target=False``: the listing only, what the image alone
    determines).

    Reading each place's item is a local look-up. The place is one word right after the
    item so that naming the target's place is a plain induction copy (the token that
    followed the same words before), which small transformers learn early; with the
    three-word phrases of commands (``on the left`` / ``on the right`` share two tokens)
    the copy needed a four-token match and the grounders stayed near chance on it. The
    answer's place phrase then maps the last word of this text (:data:`LAYOUT_PLACES`).

    A small model copies the place after a one-token match on the word before it (the
    shipped grounder names the right place where the boards' shapes differ and at chance
    among three arrows). ``order="key_last"`` therefore writes, in every entry, the
    attribute that singles the target (or object) out right before the place: ``arrow
    purple left; arrow blue middle; arrow green right. target: arrow blue middle``.

    Raises:
        UnknownLayoutOrderError: ``order`` not in :data:`LAYOUT_ORDERS`.
    """
    if order not in LAYOUT_ORDERS:
        raise UnknownLayoutOrderError(f"unknown layout order {order!r}; choose "
                                      f"{', '.join(LAYOUT_ORDERS)}")

    # ``before_place``: the attribute ("colour" or "shape") each entry writes last.
    def entry(item: SceneItem, before_place: str) -> str:
        words = ((item.shape, item.colour) if before_place == "colour"
                 else (item.colour, item.shape))
        return f"{words[0]} {words[1]} {LAYOUT_PLACES[item.position]}"

    def listing(items: Sequence[SceneItem], item: SceneItem | None) -> tuple[str, str]:
        before_place = (_key_attribute(items, item if with_target else None)
                        if order == "key_last" else "shape")
        ordered = sorted(items, key=lambda i: _LEFT_TO_RIGHT[i.position])
        return "; ".join(entry(i, before_place) for i in ordered), before_place

    t = spec.target
    text, t_last = listing(_peers(spec, t), t)
    parts = [text]
    several = spec.source is not None and len(_peers(spec, spec.source)) > 1
    if several:
        text, s_last = listing(_peers(spec, spec.source), spec.source)
        parts.insert(0, text)
    if with_target:
        if several:
            parts.append(f"object: {entry(spec.source, s_last)}")
        parts.append(f"target: {entry(t, t_last)}")
    return ". ".join(parts)


def think_block(completion: str) -> str | None:
    """The text inside a completion's ``<think>…</think>`` (:func:`scene_layout`'s
    reasoning when the policy follows it), or None."""
    import re

    m = re.search(r"<think>(.*?)</think>", completion, re.S)
    return m.group(1) if m else None


def split_layout_entry(entry: str) -> tuple[str, str | None]:
    """A :func:`scene_layout` entry as (item, place word), the item always as ``colour
    shape`` whatever the layout's order, e.g. ``blue arrow middle`` and ``arrow blue
    middle`` -> ``("blue arrow", "middle")``; ``(item, None)`` when it ends in no place
    word."""
    item, place = entry, None
    for word in LAYOUT_PLACES.values():
        if entry.endswith(" " + word):
            item, place = entry[: -len(word) - 1], word
            break
    label, _, words = item.rpartition("object: ")  # the object line of a listing
    for colour in COLOUR_WORDS:  # a key_last entry: the colour after the shape
        if words.endswith(" " + colour) and not words.startswith(colour + " "):
            item = f"{label}{_}{colour} {words[: -len(colour) - 1]}"
            break
    return item, place


def canonical_entry(entry: str) -> str:
    """A layout entry in the ``colour_shape`` order (:func:`split_layout_entry`)."""
    item, place = split_layout_entry(entry.strip())
    return item if place is None else f"{item} {place}"


def read_think(think: str) -> tuple[list[tuple[str, str | None]], str] | None:
    """A ``<think>`` text in :func:`scene_layout`'s form read back: (every listing entry
    before the ``target:`` line as :func:`split_layout_entry` pairs, the ``target:``
    entry as written), or None when it has no ``target:`` line."""
    if "target: " not in think:
        return None
    listing, said = (part.strip() for part in think.rsplit("target: ", 1))
    entries = [split_layout_entry(e.strip()) for part in listing.rstrip(".").split(". ")
               for e in part.split(";")]
    return entries, said


def layout_accuracy(think: str, spec: EpisodeSpec) -> float | None:
    """Fraction of the scene's ``colour shape place-word`` entries (:func:`scene_layout`'s
    listing) that a generated ``think`` text states exactly, in either word order (None
    when the scene lists nothing).

    The direct measure of whether a thinking policy reads its image: the colour and shape
    at each place are in the frame, not in the instruction.
    """
    truth = [e.strip() for part in scene_layout(spec, with_target=False).split(". ")
             for e in part.split(";")]
    truth = [e for e in truth if e]
    said = {canonical_entry(e) for part in think.split(". ") for e in part.split(";")}
    return sum(e in said for e in truth) / len(truth) if truth else None


def prior_commands(spec: EpisodeSpec, n: int, seed: int = 0,
                   prompt_set: str = "guided") -> list[tuple[str, str]]:
    """``n`` samples for one episode from a generator seeded by ``(seed, episode)``."""
    import hashlib

    key = int.from_bytes(hashlib.sha1(spec.episode_id.encode()).digest()[:4], "little")
    rng = np.random.default_rng([seed, key])
    return [sample_prior_command(spec, rng, prompt_set) for _ in range(n)]


# ---- reading commands back ---------------------------------------------------------------
def _colour_words() -> tuple[str, ...]:
    names = set(icons.COLOURS)
    for task in icons.TASKS:
        names |= {c.colour for c in icons.concepts(task) if c.colour}
    names |= {p.colour for p in objects.PLATES}
    for split in ("train", "test"):
        names |= {o.colour for o in objects.objects_for_split(split)}
    # Longest first so 'light blue' wins over 'blue'.
    return tuple(sorted(names, key=lambda w: (-len(w), w)))


def _shape_words() -> tuple[str, ...]:
    names = {c.shape for task in icons.TASKS for c in icons.concepts(task)}
    return tuple(sorted(names, key=lambda w: (-len(w), w)))


COLOUR_WORDS = _colour_words()
# Descriptions long enough not to be mistaken for a 'colour + shape' phrase.
DESCRIPTIONS: frozenset[str] = frozenset(
    d.lower() for d in [c.description for task in icons.TASKS for c in icons.concepts(task)]
    + [p.description for p in objects.PLATES] if len(d.split()) >= 2)
SHAPE_WORDS = _shape_words()
# Words of a grounded target phrase that carry no attribute (nouns of the receptacles).
FILLER_WORDS: frozenset[str] = frozenset(
    {"the", "on", "in", "of", "a", "board", "sign", "one", "object"}
    | {p.name.split()[-1] for p in objects.PLATES})
POSITION_VOCAB: dict[str, str] = {w: pos for pos, words in POSITION_WORDS.items()
                                  for w in words}
# Targets always start with "the"; "on a large wheel" inside a description is no cut.
_SPLIT = re.compile(r"\b(?:on|onto|to|of)\s+(?=the\b)")
_BARE_POSITION = re.compile(r"^the\s+(?:left|right|middle|center)\b(?:\s+side)?\s*$")


def _find(words: Sequence[str], text: str) -> list[str]:
    """Vocabulary entries that occur in ``text`` as whole words (longest match wins)."""
    found, rest = [], f" {text} "
    for w in words:
        pat = re.compile(rf"(?<![\w-]){re.escape(w)}(?![\w-])")
        if pat.search(rest):
            found.append(w)
            rest = pat.sub(" ", rest)
    return found


def split_command(command: str) -> tuple[str, str]:
    """``(source part, target part)``: the target phrase follows the last on/onto/to
    that is not just a source's position ('the carrot on the left on the red board')."""
    text = " ".join(command.lower().split())
    cuts = [m for m in _SPLIT.finditer(text) if not _BARE_POSITION.match(text[m.end():])]
    if not cuts:
        return text, ""
    m = cuts[-1]
    return text[: m.start()].strip(), text[m.end():].strip()


def _names_concept(part: str, spec: EpisodeSpec) -> bool:
    name = spec.target.name.lower()
    return re.search(rf"(?<![\w-]){re.escape(name)}(?![\w-])", part) is not None


def attribute_words(item: SceneItem) -> set[str]:
    """The words a grounded phrase of ``item`` may use (colour, shape, position, noun,
    description): a concept name made only of these is not a leak of the concept."""
    words = {*item.colour.split(), *item.shape.split(), *POSITION_WORDS[item.position],
             _receptacle_noun(item), *re.findall(r"[\w-]+", item.description.lower())}
    return words


def _attributes(tgt: str) -> tuple[list[str], list[str], list[str], set[str]]:
    """(colours, positions, shapes, leftover words) of a target phrase."""
    colours = _find(COLOUR_WORDS, tgt)
    positions = _find(tuple(POSITION_VOCAB), tgt)
    shapes = [s for s in _find(SHAPE_WORDS, tgt) if s not in POSITION_VOCAB]
    known = {w for phrase in colours + positions + shapes for w in phrase.split()}
    rest = set(re.findall(r"[\w-]+", tgt)) - known - FILLER_WORDS
    return colours, positions, shapes, rest


def classify_command(command: str, spec: EpisodeSpec) -> str:
    """The grounding dimension of a command about ``spec`` (:data:`DIMENSIONS`, or
    ``other`` when the target phrase uses none of them, e.g. 'the board').

    A concept name made of attribute words reads as the attributes: the colour task's
    'red' and a 'blue plate' are colour, the shape task's 'the red star' is shape.
    Simple-set paraphrases read as ``concept``.
    """
    _, tgt = split_command(command)
    if not tgt:
        return "other"
    t = spec.target
    concept_words = set(re.findall(r"[\w-]+", t.name.lower()))
    colour_named = concept_words <= {*t.colour.split(), *FILLER_WORDS}
    if not colour_named and (tgt in concept_phrases(spec) or (
            _names_concept(tgt, spec) and not concept_words <= attribute_words(t))):
        return "concept"
    colours, positions, shapes, rest = _attributes(tgt)
    if rest and (t.description.lower() in tgt or "showing" in rest or tgt.endswith(" on it")
                 or any(d in tgt for d in DESCRIPTIONS)):
        return "description"
    if shapes and t.kind == "board":
        return "shape"
    if colours and positions:
        return "colour_position"
    if colours:
        return "colour"
    if positions:
        return "position"
    if _names_concept(tgt, spec):
        return "concept"
    return "other"


def grounding_check(command: str, spec: EpisodeSpec) -> dict[str, bool | None]:
    """Whether each grounding word of the command's target phrase matches the target.

    Keys ``colour``, ``position``, ``shape`` (and ``source_position`` when the scene has
    more than one object): None when the command does not use that attribute, else True
    when the word is the target's. Concept and description phrases are not read for
    attributes (an arrow named 'left' is not a position; a description lists several
    colours), so their attributes are None.
    """
    src, tgt = split_command(command)
    dim = classify_command(command, spec)
    t = spec.target
    out: dict[str, bool | None] = {"colour": None, "position": None, "shape": None}
    if dim not in ("concept", "description", "other"):
        colours = _find(COLOUR_WORDS, tgt)
        positions = [POSITION_VOCAB[w] for w in _find(tuple(POSITION_VOCAB), tgt)]
        shapes = [s for s in _find(SHAPE_WORDS, tgt) if s not in POSITION_VOCAB]
        if colours:
            out["colour"] = t.colour in colours and len(colours) == 1
        if positions:
            out["position"] = positions == [t.position]
        if shapes and t.kind == "board":
            out["shape"] = shapes == [t.shape]
    if len(_peers(spec, spec.source)) > 1:
        positions = [POSITION_VOCAB[w] for w in _find(tuple(POSITION_VOCAB), src)]
        out["source_position"] = (positions == [spec.source.position]) if positions else None
    return out


def names_target(command: str, spec: EpisodeSpec) -> bool:
    """Whether the command's target phrase is right as a whole: it names the concept, or
    states the target's description, or every colour / place / shape word it uses is the
    target's (:func:`grounding_check`; the source's place is not judged)."""
    dim = classify_command(command, spec)
    _, tgt = split_command(command)
    if dim == "concept":
        return spec.target.name.lower() in tgt
    if dim == "description":
        return spec.target.description.lower() in tgt
    if dim == "other":
        return False
    checks = grounding_check(command, spec)
    return all(v is not False for k, v in checks.items() if k != "source_position")


def chance_of(attribute: str, spec: EpisodeSpec) -> float:
    """Probability that the attribute of a uniformly drawn peer equals the target's
    (the accuracy of a policy that picks a scene item at random)."""
    item = spec.source if attribute == "source_position" else spec.target
    key = "position" if attribute == "source_position" else attribute
    peers = _peers(spec, item)
    return sum(getattr(p, key) == getattr(item, key) for p in peers) / len(peers)
