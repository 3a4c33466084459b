"""Phrasing splits: the same episode asked for in other words.

An episode's scene and ground truth never change with the phrasing; only its
instruction does. Three splits, pairwise disjoint in their instruction templates, their
target noun phrases and their synonyms, and one wider training split:

- ``suite``: the benchmark's own instruction (``spec.instruction``, unchanged): VL-Think's
  ``put carrot on <concept> sign`` templates and RL4VLA's 17 templates (train and test).
- ``train``: phrasings and synonyms a grounder's training data may draw from
  (``put the carrot on top of the restroom symbol``).
- ``heldout``: phrasings and synonyms never used in training, for the evaluator's
  ``--phrasing heldout`` (``could you set the carrot down onto the sign for wireless``).
- ``train_wide``: ``train`` and more of everything (32 templates instead of 12, five
  noun phrases per task instead of two or three, a second synonym for 50 VL-Think names),
  as disjoint from ``suite`` and ``heldout`` as ``train`` is. ``train`` stays as it was,
  so the grounders trained on it can be remade.

A ``train`` / ``heldout`` instruction is ``TEMPLATE.format(object=..., target=...)``: one
of :data:`INSTRUCTION_TEMPLATES`, the source object as ``the <term>`` and the target as
one of the task's :data:`TARGET_NOUNS` around a concept term. Terms come from
:data:`SYNONYMS` (concept, object and receptacle synonyms that keep the meaning: a user
reading either wording picks the same board or plate); a name without a synonym in the
split keeps its own name. The choice is drawn from its own stream of the episode seed,
so ``(spec, phrasing)`` always gives the same instruction and the scene's stream is
untouched. Beyond disjoint strings, no heldout term contains a train term (or the reverse)
and no heldout template or noun is a suite or VLA-training one
(:data:`grounder.envs.language.TEMPLATES`).

``python -m grounder.envs.phrasing`` prints an example of every task under every split.
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from grounder.envs import icons, objects
from grounder.envs.spec import EpisodeSpec
from grounder.envs.tasks import RL4VLA_TEMPLATES, VL_THINK, task_info

PHRASINGS: tuple[str, ...] = ("suite", "train", "train_wide", "heldout")
EVAL_PHRASINGS: tuple[str, ...] = ("suite", "heldout")
"""The splits an evaluation may run under (``train`` phrasings are for training data)."""
TRAIN_PHRASINGS: tuple[str, ...] = ("train", "train_wide")
"""The splits a grounder's training data may be reworded with."""
SPLIT_PHRASINGS: tuple[str, ...] = ("train", "train_wide", "heldout")
"""The splits that reword the suite's instruction (every split but ``suite``)."""

# {object} and {target} are full noun phrases ("the carrot", "the sign for wireless").
INSTRUCTION_TEMPLATES: dict[str, tuple[str, ...]] = {
    "train": (
        "put {object} on top of {target}",
        "place {object} onto {target}",
        "set {object} on {target}",
        "move {object} over to {target}",
        "carry {object} to {target} and put it down",
        "please place {object} on {target}",
        "{object} should go on {target}",
        "would you put {object} on {target}",
        "put {object} down on {target}",
        "take {object} over to {target}",
        "bring {object} to {target}",
        "lift {object} and set it on {target}",
    ),
    "heldout": (
        "could you set {object} down onto {target}",
        "I'd like {object} placed on {target}",
        "go ahead and put {object} on {target}",
        "{object} belongs on {target}, please put it there",
        "kindly move {object} so it rests on {target}",
        "rest {object} on {target}",
        "leave {object} on {target}",
        "use the gripper to put {object} on {target}",
        "deposit {object} onto {target}",
        "the task is to place {object} on {target}",
        "could you please drop {object} onto {target}",
        "your job: get {object} onto {target}",
    ),
}

# How each task's target is named around a concept term {c}; RL4VLA receptacles are
# "the {c}".
TARGET_NOUNS: dict[str, dict[str, tuple[str, ...]]] = {
    "train": {
        "arrow": ("the {c} arrow", "the {c} arrow sign", "the board with the {c} arrow"),
        "color": ("the {c} board", "the {c} square"),
        "laundry": ("the {c} symbol", "the {c} care label"),
        "public_info": ("the {c} symbol", "the {c} board"),
        "shape": ("the {c} shape", "the {c} board"),
        "traffic": ("the {c} road sign", "the {c} symbol"),
        "weather": ("the {c} weather icon", "the {c} symbol"),
        "rl4vla": ("the {c}",),
    },
    "heldout": {
        "arrow": ("the arrow pointing {c}", "the sign whose arrow points {c}"),
        "color": ("the {c} one", "the board coloured {c}", "the {c} tile"),
        "laundry": ("the care label that says {c}", "the laundry symbol meaning {c}"),
        "public_info": ("the {c} pictogram", "the sign for {c}"),
        "shape": ("the board with the {c}", "the board showing the {c}",
                  "the board that has the {c} on it"),
        "traffic": ("the traffic sign for {c}", "the road sign that means {c}"),
        "weather": ("the forecast symbol for {c}", "the {c} weather pictogram"),
        "rl4vla": ("the {c}",),
    },
}

# Synonyms per vocabulary (a VL-Think task, ``object`` or ``receptacle``) and name, as
# (train, heldout): a name's two splits side by side, so that a name is added to both at
# once and they are easy to keep disjoint. An empty tuple: no synonym in that split, the
# name keeps its own name there.
_SYNONYM_PAIRS: dict[str, dict[str, tuple[tuple[str, ...], tuple[str, ...]]]] = {
    "arrow": {
        "up": (("upward",), ("upwards",)),
        "down": (("downward",), ("downwards",)),
        "left": (("leftward",), ("leftwards",)),
        "right": (("rightward",), ("rightwards",)),
    },
    "color": {
        "red": (("scarlet",), ("cherry red",)),
        "green": (("grass green",), ("emerald green",)),
        "blue": (("royal blue",), ("cobalt blue",)),
        "yellow": (("lemon yellow",), ("canary yellow",)),
        "orange": (("tangerine",), ("pumpkin orange",)),
        "purple": (("violet",), ("plum",)),
        "pink": (("rose pink",), ("hot pink",)),
        "brown": (("chocolate brown",), ("chestnut brown",)),
    },
    "laundry": {
        "wash": (("washing",), ("machine washable",)),
        "do not wash": (("no washing",), ("not washable",)),
        "hand wash": (("hand washing",), ("hand wash only",)),
        "bleach": (("bleaching",), ("bleach safe",)),
        "do not bleach": (("no bleaching",), ("never bleach",)),
        "iron": (("ironing",), ("safe to iron",)),
        "do not iron": (("no ironing",), ("never iron",)),
        "tumble dry": (("tumble drying",), ("machine dry",)),
        "do not tumble dry": (("no tumble drying",), ("never tumble dry",)),
        "dry clean": (("dry cleaning",), ("dry clean only",)),
    },
    "public_info": {
        "toilet": (("restroom",), ("bathroom",)),
        "no smoking": (("smoking prohibited",), ("no cigarettes",)),
        "wifi": (("wi-fi",), ("wireless", "wireless internet")),
        "parking": (("car park",), ("parking lot",)),
        "information": (("info",), ("information point",)),
        "first aid": (("medical station",), ("first-aid post",)),
        "elevator": (("lift",), ("passenger elevator",)),
        "exit": (("way out",), ("emergency exit",)),
        "recycling": (("recycle",), ("recyclables",)),
        "wheelchair access": (("accessibility",), ("disabled access",)),
    },
    "shape": {
        "circle": (("disc",), ("round shape",)),
        "square": (("square shape",), ()),
        "rectangle": (("rectangular shape",), ("oblong",)),
        "triangle": (("three-sided shape",), ("triangular shape",)),
        "star": (("five-pointed star",), ("star shape",)),
        "heart": (("love heart",), ("valentine heart",)),
        "diamond": (("rhombus",), ("lozenge",)),
        "pentagon": (("five-sided shape",), ("pentagonal shape",)),
        "hexagon": (("six-sided shape",), ("hexagonal shape",)),
        "cross": (("plus sign",), ("cross shape",)),
        "crescent": (("crescent moon",), ("moon shape",)),
        "arrow": (("pointer",), ("arrow symbol",)),
    },
    "traffic": {
        "stop": (("halt",), ("come to a stop",)),
        "yield": (("give way",), ("yield to oncoming traffic",)),
        "no entry": (("do not enter",), ("entry forbidden",)),
        "no parking": (("parking prohibited",), ("parking not allowed",)),
        "no u-turn": (("u-turn prohibited",), ("no turning around",)),
        "roundabout": (("traffic circle",), ("rotary",)),
        "one way": (("one-way street",), ("one-way traffic",)),
        "pedestrian crossing": (("crosswalk",), ("zebra crossing",)),
        "danger": (("warning",), ("hazard",)),
        "railway crossing": (("railroad crossing",), ("level crossing",)),
        "traffic lights": (("traffic signals",), ("stoplights",)),
        "priority road": (("main road",), ("major road",)),
    },
    "weather": {
        "sunny": (("sunshine",), ("bright sun",)),
        "cloudy": (("overcast",), ("full cloud cover",)),
        "partly cloudy": (("partly sunny",), ("sunny intervals",)),
        "rainy": (("rain",), ("showers",)),
        "thunderstorm": (("storm",), ("thunder and lightning",)),
        "snowy": (("snow",), ("snowfall",)),
        "windy": (("wind",), ("breezy",)),
        "foggy": (("fog",), ("misty",)),
        "clear night": (("night",), ("nighttime",)),
    },
    "object": {
        "carrot": ((), ()),
        "eggplant": ((), ("aubergine",)),
        "banana": ((), ()),
        "corn": (("corn cob",), ("ear of corn",)),
        "cucumber": ((), ()),
        "lemon": ((), ()),
        "tomato": ((), ()),
        "sponge": (("kitchen sponge",), ("scrub sponge",)),
        "cube": (("block",), ("toy cube",)),
        "orange": ((), ()),
        "bread": (("loaf",), ()),
        "can": (("soda can",), ("drink can",)),
        "mushroom": ((), ()),
        "grapes": (("grape bunch",), ("bunch of grapes",)),
        "donut": (("doughnut",), ("frosted donut",)),
        "marker": (("marker pen",), ("felt-tip pen",)),
        "pepper": (("red pepper",), ("bell pepper",)),
        "potato": ((), ()),
        "champagne glass": (("stemmed glass",), ("champagne flute",)),
        "avocado": (("avocado half",), ("halved avocado",)),
        "watermelon slice": (("slice of watermelon",), ("watermelon wedge",)),
        "egg": ((), ()),
        "hamburger": (("burger",), ("beefburger",)),
        "rubber duck": (("toy duck",), ("rubber ducky",)),
        "mug": (("cup",), ("coffee mug",)),
    },
    "receptacle": {
        "plate": (("dish",), ("dinner plate",)),
        "blue plate": (("blue dish",), ("blue dinner plate",)),
        "green plate": (("green dish",), ("green dinner plate",)),
        "red plate": (("red dish",), ("red dinner plate",)),
        "yellow plate": (("yellow dish",), ("yellow dinner plate",)),
        "pink plate": (("pink dish",), ("pink dinner plate",)),
        "black plate": (("black dish",), ("black dinner plate",)),
        "bowl": (("serving bowl",), ("soup bowl",)),
        "blue bowl": (("blue serving bowl",), ("blue soup bowl",)),
        "orange bowl": (("orange serving bowl",), ("orange soup bowl",)),
        "tray": (("wooden tray",), ("serving tray",)),
        "metal tray": (("steel tray",), ("aluminium tray",)),
        "basket": (("wicker basket",), ("woven basket",)),
        "towel": (("cloth",), ("hand towel",)),
        "red towel": (("red cloth",), ("red hand towel",)),
        "placemat": (("table mat",), ("dining mat",)),
        "cutting board": (("chopping board",), ("carving board",)),
    },
}

# What train_wide adds to train. Nothing here may name a place (left / middle / right:
# the wording never points at a board by its place), equal a suite name, or contain or
# be contained in a heldout term (tests/envs/test_phrasing.py checks all of it).
_WIDE_TEMPLATES: tuple[str, ...] = (
    "place {object} on top of {target}",
    "now put {object} on {target}",
    "pick {object} up and place it on {target}",
    "grab {object} and set it on {target}",
    "get {object} and put it on {target}",
    "{object} needs to go on {target}",
    "put {object} onto {target} please",
    "I need {object} on {target}",
    "can you move {object} to {target}",
    "carefully put {object} on {target}",
    "first pick up {object}, then put it on {target}",
    "set {object} onto {target}",
    "place {object} down on {target}",
    "move {object} and put it on {target}",
    "put {object} on {target} for me",
    "bring {object} over to {target} and set it down",
    "pick up {object} and drop it on {target}",
    "make sure {object} ends up on {target}",
    "{object} on {target}, please",
    "try to put {object} on {target}",
)
_WIDE_NOUNS: dict[str, tuple[str, ...]] = {
    "arrow": ("the {c} arrow icon", "the board marked with the {c} arrow"),
    "color": ("the {c} colored board", "the {c} card", "the {c} panel"),
    "laundry": ("the {c} garment symbol", "the {c} fabric care sign", "the {c} clothing label"),
    "public_info": ("the {c} signboard", "the {c} notice", "the board marked {c}"),
    "shape": ("the {c} figure", "the {c} outline", "the {c} drawing"),
    "traffic": ("the {c} street sign", "the {c} signpost", "the {c} road symbol"),
    "weather": ("the {c} weather symbol", "the {c} weather board", "the {c} weather sign"),
    "rl4vla": (),
}
_WIDE_SYNONYMS: dict[str, dict[str, tuple[str, ...]]] = {
    "arrow": {"up": ("north",), "down": ("south",), "left": ("west",), "right": ("east",)},
    "color": {"red": ("crimson",), "green": ("lime green",), "blue": ("navy blue",),
              "yellow": ("golden yellow",), "orange": ("amber",), "purple": ("mauve",),
              "pink": ("salmon pink",), "brown": ("coffee brown",)},
    "laundry": {"iron": ("pressing",), "do not iron": ("no pressing",),
                "tumble dry": ("dryer",), "do not tumble dry": ("no dryer",),
                "dry clean": ("professional cleaning",)},
    "public_info": {"toilet": ("lavatory",), "no smoking": ("smoke-free",),
                    "wifi": ("internet access",), "parking": ("parking area",),
                    "information": ("help desk",), "first aid": ("first aid kit",),
                    "exit": ("exit door",), "recycling": ("recycling bin",),
                    "wheelchair access": ("step-free access",)},
    "shape": {"circle": ("circular shape",), "star": ("five-point star",),
              "heart": ("love symbol",), "pentagon": ("five-cornered shape",),
              "hexagon": ("six-cornered shape",), "crescent": ("half moon",)},
    "traffic": {"no entry": ("no way in",), "no parking": ("parking banned",),
                "roundabout": ("circular junction",), "one way": ("single direction",),
                "pedestrian crossing": ("people crossing",), "danger": ("caution",),
                "railway crossing": ("train crossing",), "traffic lights": ("signal lights",),
                "priority road": ("priority route",)},
    "weather": {"sunny": ("sunlight",), "cloudy": ("clouds",), "partly cloudy": ("some clouds",),
                "rainy": ("raining",), "thunderstorm": ("electrical storm",),
                "snowy": ("snowing",), "windy": ("gusty",), "foggy": ("haze",),
                "clear night": ("night sky",)},
}
INSTRUCTION_TEMPLATES["train_wide"] = INSTRUCTION_TEMPLATES["train"] + _WIDE_TEMPLATES
TARGET_NOUNS["train_wide"] = {task: nouns + _WIDE_NOUNS[task]
                              for task, nouns in TARGET_NOUNS["train"].items()}

SYNONYMS: dict[str, dict[str, dict[str, tuple[str, ...]]]] = {
    split: {vocabulary: {name: pair[i] for name, pair in table.items()}
            for vocabulary, table in _SYNONYM_PAIRS.items()}
    for i, split in enumerate(("train", "heldout"))}
SYNONYMS["train_wide"] = {
    vocabulary: {name: ts + _WIDE_SYNONYMS.get(vocabulary, {}).get(name, ())
                 for name, ts in table.items()}
    for vocabulary, table in SYNONYMS["train"].items()}
"""Synonyms per split (:data:`SPLIT_PHRASINGS`), vocabulary and name."""


class UnknownPhrasingError(ValueError):
    """A phrasing split that is not one of :data:`PHRASINGS` (one line)."""


@dataclass(frozen=True)
class Phrased:
    """One episode's instruction under one phrasing split.

    Attributes:
        phrasing: one of :data:`PHRASINGS`.
        instruction: the instruction a user gives.
        template: the instruction template (``{object}`` / ``{target}`` slots); for
            ``suite`` the benchmark's own.
        object_phrase: how the instruction names the source object (``the carrot``).
        target_phrase: how it names the target (``the sign for wireless``).
        object_term: the object's name or synonym inside ``object_phrase``.
        target_term: the concept's (receptacle's) name or synonym inside ``target_phrase``.
    """

    phrasing: str
    instruction: str
    template: str
    object_phrase: str
    target_phrase: str
    object_term: str
    target_term: str


def check_phrasing(phrasing: str, allowed: Sequence[str] = PHRASINGS) -> str:
    """``phrasing`` when it is one of ``allowed``.

    Raises:
        UnknownPhrasingError: one line naming the choices.
    """
    if phrasing not in allowed:
        raise UnknownPhrasingError(f"unknown phrasing {phrasing!r}; choose "
                                   f"{', '.join(allowed)}")
    return phrasing


def vocabulary_of(task: str, role: str = "target") -> str:
    """The :data:`SYNONYMS` key naming ``task``'s targets (``role="target"``) or its
    source objects (``role="object"``): the task itself for VL-Think boards, ``object``
    for objects, ``receptacle`` for RL4VLA plates."""
    if role == "object":
        return "object"
    return task if task in VL_THINK else "receptacle"


def names(vocabulary: str) -> tuple[str, ...]:
    """The suite's own names in one vocabulary (concept, object or receptacle names)."""
    if vocabulary == "object":
        return tuple(o.name for split in ("train", "test") for o in objects.objects_for_split(split))
    if vocabulary == "receptacle":
        return tuple(p.name for p in objects.PLATES)
    return tuple(c.name for c in icons.concepts(vocabulary))


def terms(phrasing: str, vocabulary: str, name: str) -> tuple[str, ...]:
    """The words ``phrasing`` may call ``name`` of ``vocabulary``: its synonyms in that
    split, or the name itself where it has none there (and always under ``suite``)."""
    check_phrasing(phrasing)
    if phrasing == "suite":
        return (name,)
    return SYNONYMS[phrasing][vocabulary].get(name) or (name,)


def suite_templates() -> tuple[str, ...]:
    """The benchmark's instruction templates in this module's form (VL-Think's
    ``put {object} on {target}`` and RL4VLA's templates, ``the`` before a slot dropped)."""
    return tuple(dict.fromkeys(skeleton(t) for t in ("put {object} on {target}",
                                                      *RL4VLA_TEMPLATES)))


def suite_nouns(task: str) -> tuple[str, ...]:
    """How the benchmark's instruction names ``task``'s target, ``{c}`` for the name."""
    if task not in VL_THINK:
        return ("{c}",)
    return (task_info(task).template.split(" on ", 1)[1].replace("{target}", "{c}"),)


def skeleton(template: str) -> str:
    """A template in canonical form for comparisons: ``{src}``/``{tgt}`` read as
    ``{object}``/``{target}``, ``the`` before a slot dropped, lower case."""
    t = template.replace("{src}", "{object}").replace("{tgt}", "{target}").lower()
    t = re.sub(r"\bthe (\{(object|target|c)\})", r"\1", t)
    return " ".join(t.split())


def _rng(spec: EpisodeSpec, phrasing: str) -> np.random.Generator:
    key = hashlib.sha1(f"phrasing/{phrasing}/{spec.task}/{spec.split}".encode()).digest()
    return np.random.default_rng([int.from_bytes(key[:4], "little"), int(spec.seed)])


def _pick(rng: np.random.Generator, options: Sequence[str]) -> str:
    return options[int(rng.integers(len(options)))]


def phrase(spec: EpisodeSpec, phrasing: str = "suite") -> Phrased:
    """``spec``'s instruction under ``phrasing`` (deterministic in the spec's task, split
    and seed; ``suite`` is the benchmark's instruction itself).

    Raises:
        UnknownPhrasingError: one line.
    """
    check_phrasing(phrasing)
    vl_think = spec.task in VL_THINK
    if phrasing == "suite":
        template = task_info(spec.task).template
        if not vl_think:
            template = next((t for t in RL4VLA_TEMPLATES if t.format(
                object=spec.source.name, target=spec.target.name) == spec.instruction),
                template)
        return Phrased("suite", spec.instruction, template,
                       "carrot" if vl_think else spec.source.name,
                       suite_nouns(spec.task)[0].format(c=spec.target.name),
                       spec.source.name, spec.target.name)
    rng = _rng(spec, phrasing)
    template = _pick(rng, INSTRUCTION_TEMPLATES[phrasing])
    noun = _pick(rng, TARGET_NOUNS[phrasing][spec.task if vl_think else "rl4vla"])
    target_term = _pick(rng, terms(phrasing, vocabulary_of(spec.task), spec.target.name))
    object_term = _pick(rng, terms(phrasing, "object", spec.source.name))
    object_phrase = f"the {object_term}"
    target_phrase = noun.format(c=target_term)
    instruction = template.format(object=object_phrase, target=target_phrase)
    return Phrased(phrasing, instruction, template, object_phrase, target_phrase,
                   object_term, target_term)


def phrase_spec(spec: EpisodeSpec, phrasing: str = "suite") -> EpisodeSpec:
    """``spec`` with its instruction under ``phrasing`` (the scene is unchanged; ``suite``
    returns ``spec`` itself)."""
    if check_phrasing(phrasing) == "suite":
        return spec
    return dataclasses.replace(spec, instruction=phrase(spec, phrasing).instruction)


def _pattern(term: str) -> re.Pattern[str]:
    return re.compile(r"(?<![\w-])" + re.escape(term) + r"(?![\w-])", re.IGNORECASE)


def resolve(text: str, vocabulary: str) -> set[str]:
    """The names of ``vocabulary`` that ``text`` mentions, by their names or any split's
    synonyms; a mention inside a longer one (``wash`` in ``do not wash``) counts only as
    the longer one. A phrase that keeps its meaning resolves to exactly its own name."""
    found: list[tuple[int, int, str]] = []
    for name in names(vocabulary):
        words = {name, *(t for p in SPLIT_PHRASINGS
                         for t in SYNONYMS[p][vocabulary].get(name, ()))}
        for w in words:
            found += [(m.start(), m.end(), name) for m in _pattern(w).finditer(text)]
    return {n for s, e, n in found
            if not any(s2 <= s and e <= e2 and (s2, e2) != (s, e) for s2, e2, _ in found)}
