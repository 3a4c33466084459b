"""Command sets for aliasing measurements, built from an episode's ground truth.

Families (the ``family`` column of every table downstream):

- ``base``: the ground-truth grounded command (:func:`grounder.envs.language.oracle_command`),
  the reference every other command is compared with.
- ``shallow``: surface rewrites of ``base`` that keep every grounding word: punctuation,
  dropped articles, verb/noun synonyms, word order, letter case. The paper's claim is that
  these *alias* (the frozen VLA acts the same).
- ``grounding``: dimension-controlled rewrites of ``base`` that change exactly one grounding
  attribute to the value of another board in the scene: only the colour word, only the
  position word, or only the shape word. Plus ``colour_only`` (another board by its colour
  alone) and ``board`` rewrites (the oracle command of another board, all attributes
  coherent). These should *not* alias.
- ``grounder``: any list of strings (the grounder's samples), via :func:`grounder_samples`.

Each command is a :class:`Command` carrying its family, its kind (which edit) and the board
it points to (``None`` when the edit is self-contradictory, e.g. a colour of one board with
the position of another).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass

from grounder.envs.language import PLACE_PHRASES, POSITION_WORDS, _receptacle_noun, oracle_command
from grounder.envs.spec import EpisodeSpec, SceneItem

FAMILIES = ("base", "shallow", "grounding", "grounder")


@dataclass(frozen=True)
class Command:
    """One candidate command.

    Attributes:
        text: the command string the VLA sees.
        family: ``base``, ``shallow``, ``grounding`` or ``grounder``.
        kind: the edit (``oracle``, ``punctuation``, ``colour``, ``position``, ...).
        refers_to: name of the board the command unambiguously points to, or ``None``.
    """

    text: str
    family: str
    kind: str
    refers_to: str | None = None

    def to_dict(self) -> dict:
        """A flat dict (for DataFrame rows)."""
        return asdict(self)


def _boards(spec: EpisodeSpec) -> list[SceneItem]:
    return [i for i in spec.items if i.kind in ("board", "plate")]


def _pos_word(item: SceneItem) -> str:
    return POSITION_WORDS[item.position][0]


def _base_parts(spec: EpisodeSpec) -> tuple[str, str]:
    """(``put <source>``, ``<colour> <noun> <place phrase>``) of the oracle command."""
    cmd = oracle_command(spec)
    t = spec.target
    tail = f"{t.colour} {_receptacle_noun(t)} {PLACE_PHRASES[t.position]}"
    head = cmd[: cmd.index(f" on the {tail}")]
    return head, tail


def shallow_paraphrases(spec: EpisodeSpec) -> list[Command]:
    """Surface rewrites of the oracle command that keep every grounding word."""
    base = oracle_command(spec)
    t = spec.target
    noun = _receptacle_noun(t)  # 'board' / 'plate' / ...
    pos = _pos_word(t)
    head, tail = _base_parts(spec)
    out: list[tuple[str, str]] = [
        ("punctuation", base + "."),
        ("punctuation", base.capitalize() + "!"),
        ("articles", base.replace("the ", "")),
        ("synonym", base.replace("put ", "place ", 1)),
        ("synonym", base.replace("put ", "move ", 1).replace(f" on the {t.colour} {noun}",
                                                             f" to the {t.colour} {noun}", 1)),
        ("word_order", f"on the {tail}, {head}"),
        ("case", base.upper()),
        ("case", base.title()),
        ("filler", "please " + base),
    ]
    if pos == "left" or pos == "right":
        out.append(("word_order", base.replace(f"the {t.colour} {noun} {PLACE_PHRASES[t.position]}",
                                               f"the {pos} {t.colour} {noun}")))
    else:  # the training data says both 'middle' and 'center'
        out.append(("synonym", base.replace(" in the middle", " in the center")))
    unique = {text: kind for kind, text in reversed(out) if text != base}  # first kind wins
    return [Command(text, "shallow", kind, t.name) for text, kind in reversed(unique.items())]


def grounding_rewrites(spec: EpisodeSpec, dims: Sequence[str] = ("colour", "position", "shape",
                                                                "colour_only", "board")
                       ) -> list[Command]:
    """Rewrites of the oracle command that change one grounding attribute to another
    board's value (``colour``, ``position``, ``shape``: the rest of the command still
    describes the target, so these are self-contradictory and show which word the VLA
    follows), name another board by colour alone (``colour_only``), or name another board
    coherently (``board``: that board's oracle command)."""
    t = spec.target
    base = oracle_command(spec)
    head, tail = _base_parts(spec)
    boards = _boards(spec)
    others = [b for b in boards if b.name != t.name]
    out: list[Command] = []

    def refers(changed: str, value: str) -> str | None:
        # The rewrite points to a board only if every attribute it states matches one board.
        keep = {"colour": t.colour, "position": t.position, "shape": t.shape}
        keep[changed] = value
        stated = ("colour", "position") if changed != "shape" else ("colour", "position",
                                                                    "shape")
        hits = [b for b in boards if all(getattr(b, k) == keep[k] for k in stated)]
        return hits[0].name if len(hits) == 1 else None

    for o in others:
        if "colour" in dims and o.colour != t.colour:
            text = f"{head} on the " + tail.replace(f"{t.colour} ", f"{o.colour} ", 1)
            out.append(Command(text, "grounding", "colour", refers("colour", o.colour)))
        if "position" in dims and o.position != t.position:
            text = f"{head} on the " + tail.replace(PLACE_PHRASES[t.position], PLACE_PHRASES[o.position])
            out.append(Command(text, "grounding", "position", refers("position", o.position)))
        if "shape" in dims and t.kind == "board" and o.shape != t.shape:
            # Shape-worded form of the target phrase: 'the <colour> <shape> on the <pos>'.
            text = f"{head} on the {t.colour} {o.shape} {PLACE_PHRASES[t.position]}"
            out.append(Command(text, "grounding", "shape", refers("shape", o.shape)))
        if "colour_only" in dims and o.colour != t.colour:
            # Another board by its colour alone (no position to fall back on).
            same = [b for b in boards if b.colour == o.colour]
            out.append(Command(f"{head} on the {o.colour} {_receptacle_noun(o)}", "grounding",
                               "colour_only", o.name if len(same) == 1 else None))
        if "board" in dims:
            moved = EpisodeSpec(**{**spec.__dict__, "target": o})
            out.append(Command(oracle_command(moved), "grounding", "board", o.name))
    seen = {base}
    uniq = []
    for c in out:
        if c.text not in seen:
            seen.add(c.text)
            uniq.append(c)
    return uniq


def grounder_samples(texts: Iterable[str], kind: str = "sample") -> list[Command]:
    """Wrap arbitrary strings (the grounder's samples) as ``grounder`` commands."""
    return [Command(str(t), "grounder", kind, None) for t in texts]


def build_command_set(spec: EpisodeSpec, families: Sequence[str] = ("base", "shallow",
                                                                   "grounding"),
                      samples: Iterable[str] = ()) -> list[Command]:
    """The reference command first, then the requested families (duplicates dropped)."""
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        raise ValueError(f"unknown command family {unknown[0]!r}; choose from "
                         f"{', '.join(FAMILIES)}")
    out = [Command(oracle_command(spec), "base", "oracle", spec.target.name)]
    if "shallow" in families:
        out += shallow_paraphrases(spec)
    if "grounding" in families:
        out += grounding_rewrites(spec)
    if "grounder" in families or samples:
        out += grounder_samples(samples)
    seen: set[str] = set()
    uniq = []
    for c in out:
        if c.text not in seen:
            seen.add(c.text)
            uniq.append(c)
    if "base" not in families:
        uniq = uniq[1:]
    return uniq
