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


def _position_phrase(position: str, rng: np.random.Generator | None) -> str:
    words = POSITION_WORDS[position]
    return words[0] if rng is None else words[int(rng.integers(len(words)))]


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
    pos = _position_phrase(t.position, rng)
    out = [f"the {t.colour} {noun} on the {pos}", f"the {noun} on the {pos}"]
    if len(peers) == 1:
        out += [f"the {noun}", f"the {t.colour} {noun}"]
    if _unique(peers, t, lambda i: i.colour):
        out += [f"the {t.colour} {noun}"]
        if t.kind == "board":
            out += [f"the {t.colour} {t.shape}", f"the {t.colour} sign"]
    if t.kind == "board" and _unique(peers, t, lambda i: i.shape):
        out += [f"the {t.shape} on the {pos}", f"the {t.colour} {t.shape} on the {pos}"]
    if len(peers) > 1:
        out += [f"the {pos} {noun}"]
    return list(dict.fromkeys(out))


def source_phrases(spec: EpisodeSpec, name_known: bool = True) -> list[str]:
    """Descriptions of the source object; its name only when ``name_known``."""
    s = spec.source
    objs = [i for i in spec.items if i.kind == "object"]
    out = [f"the {s.description}"]
    if _unique(objs, s, lambda i: i.colour):
        out.append(f"the {s.colour} object")
    if len(objs) > 1:
        out.append(f"the {s.description} on the {_position_phrase(s.position, None)}")
    if name_known:
        out += [f"the {s.name}", s.name]
    return list(dict.fromkeys(out))


def names_position(phrase: str) -> bool:
    """Whether a phrase uses a position word (left / middle / center / right)."""
    words = set(phrase.split())
    return any(w in words for ws in POSITION_WORDS.values() for w in ws)


def training_instruction(spec: EpisodeSpec, rng: np.random.Generator,
                         known_object_names: frozenset[str] = frozenset(),
                         position_free: bool = False) -> str:
    """One random Bridge-like instruction for a demonstration of ``spec``.

    Object names are used only for objects in ``known_object_names`` (the ones a real
    robot dataset would name); boards are never named by their concept. With
    ``position_free`` the target is described without a position word where the scene
    allows it (by colour or colour + shape), so the policy must find it in the image.
    """
    tgt = target_phrases(spec, rng)
    if position_free:
        tgt = [t for t in tgt if not names_position(t)] or tgt
    src = source_phrases(spec, name_known=spec.source.name in known_object_names)
    template = TEMPLATES[int(rng.integers(len(TEMPLATES)))]
    return template.format(src=src[int(rng.integers(len(src)))],
                           tgt=tgt[int(rng.integers(len(tgt)))])


def oracle_command(spec: EpisodeSpec) -> str:
    """The ground-truth grounded command: colour + position of the target (and of the
    source when a distractor object is present)."""
    t = spec.target
    noun = _receptacle_noun(t)
    objs = [i for i in spec.items if i.kind == "object"]
    src = "the carrot" if spec.family == "vl_think" else f"the {spec.source.description}"
    if len(objs) > 1:
        src = f"{src} on the {_position_phrase(spec.source.position, None)}"
    return f"put {src} on the {t.colour} {noun} on the {_position_phrase(t.position, None)}"
