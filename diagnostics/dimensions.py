"""Grounding-dimension tagger: which visual cues a command uses, and which names it keeps.

Multi-label tags of one command (:data:`DIMENSIONS`):

- attribute cues: ``colour``, ``shape``, ``size``, ``material``, ``position_absolute``
  (left / middle / right ...), ``position_relative`` (next to, left of, between ...),
  ``visual_description`` (what a pictogram or object looks like: rays, a white rim,
  crossed out, pointing left, green leaves ...);
- names, from the episode's ground truth (the log's ``spec``): ``object_name_kept`` /
  ``object_name_replaced`` (the source object's name), ``target_name_kept`` /
  ``target_name_replaced`` (the board's concept or the receptacle's name), and
  ``distractor_named`` (the command names another item of the scene).

Plus the command's length in words and in VLA tokens (the shipped MiniVLA's BPE when its
``tokenizer.json`` is present, else :func:`grounder.policy.contract.approx_tokens`).

The lexicons are built from the suite's own vocabulary (``grounder.envs.icons`` concept
colours, shapes and descriptions; ``grounder.envs.objects`` object and receptacle
colours, shapes and descriptions) plus general English word lists, so a new concept or
object joins them without editing this file.

Tagging is lexical, in one left-to-right pass over lower-cased word tokens (hyphens split
words, so ``x-shaped`` is ``x shaped``):

1. names of the scene's items are matched longest first (so ``blue plate`` wins over
   ``plate``) and their words are taken out of the attribute count: ``put the orange on
   the bowl`` names the fruit, it does not use colour. The exception is a board whose name
   *is* a colour or shape word (the Color and Shape tasks: ``put carrot on red``): there
   the name is the visual cue and counts for both. An object named by a colour word
   (``orange``) is its name only when no content word follows (``the orange ball`` and
   ``the orange object`` are colours);
2. Arrow-task boards are named by direction words, so their names only match next to
   ``arrow`` (``arrow left``, ``left arrow``); ``pointing left`` is a visual description of
   the arrow, not a position;
3. relative-position phrases (``left of``, ``in front of``, ``next to``) are taken before
   single words, so ``left of`` is not an absolute position;
4. every remaining word is looked up in the lexicons.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

ATTRIBUTE_DIMENSIONS: tuple[str, ...] = (
    "colour", "shape", "size", "material", "position_absolute", "position_relative",
    "visual_description",
)
NAME_DIMENSIONS: tuple[str, ...] = (
    "object_name_kept", "object_name_replaced", "target_name_kept", "target_name_replaced",
    "distractor_named",
)
DIMENSIONS: tuple[str, ...] = ATTRIBUTE_DIMENSIONS + NAME_DIMENSIONS
LENGTH_COLUMNS: tuple[str, ...] = ("words", "tokens")

# Short labels for tables and figure axes.
DIMENSION_LABELS: dict[str, str] = {
    "colour": "colour", "shape": "shape", "size": "size", "material": "material",
    "position_absolute": "abs. position", "position_relative": "rel. position",
    "visual_description": "visual descr.", "object_name_kept": "object name kept",
    "object_name_replaced": "object renamed", "target_name_kept": "target name kept",
    "target_name_replaced": "target renamed", "distractor_named": "names a distractor",
}

# ---- general word lists (the suite's vocabulary is added in build_lexicon) ---------------
GENERAL_COLOURS = frozenset("""
    red green blue yellow orange purple pink brown white black grey gray silver gold golden
    beige tan cyan magenta violet turquoise navy maroon crimson scarlet lime indigo amber
    cream ivory khaki teal olive peach lavender colorful colourful multicolored
    multicoloured reddish greenish bluish yellowish pinkish purplish brownish
    """.split())
GENERAL_SHAPES = frozenset("""
    round circle circular square rectangle rectangular triangle triangular oval star heart
    diamond pentagon hexagon octagon octagonal hexagonal pentagonal polygon rhombus cross
    crescent arrow disc disk ring cube cubic block cylinder cylindrical sphere spherical
    ball cone conical dome wedge oblong elongated long flat curved shaped shape sided
    cornered bottomed semicircle semicircular spiral
    """.split())
GENERAL_SIZES = frozenset("""
    small smaller smallest large larger largest big bigger biggest tiny little huge giant
    tall taller tallest short shorter wide wider narrow thick thin thinner medium mini
    miniature deep shallow low high
    """.split())
GENERAL_MATERIALS = frozenset("""
    wood wooden metal metallic steel plastic glass ceramic porcelain cloth fabric cotton
    paper cardboard rubber woven wicker leather stone marble foam silicone aluminium
    aluminum clear transparent
    """.split())
ABSOLUTE_POSITIONS = frozenset("""
    left right middle center centre central leftmost rightmost centermost front back rear
    top bottom corner
    """.split())
# Words of pictures in general (the suite's descriptions add theirs).
GENERAL_VISUAL = frozenset("""
    picture drawing image pictogram logo pattern patterned stripes striped stripe dots
    dotted dot spots spotted letter lines line outline border rim frame crossed slash
    silhouette figure person man woman arrows pointing upward upwards downward downwards
    sideways horizontal vertical diagonal upright zigzag wavy
    """.split())
# Suite shape labels that are nouns of the pictogram rather than geometric shapes: they
# describe what is drawn (a tub, a fan of bars), so they count as visual description.
NOT_SHAPES = frozenset("""
    tub iron figures figure fan cloud snowflake streaks bars glass duck loaf cluster stack
    stick bell
    """.split())
# Never a grounding cue: function words, numbers, generic nouns for boards, receptacles and
# objects (what the raw instruction says anyway), and colour modifiers without a colour.
STOP = frozenset("""
    a an the and or but of on in onto into to at by for from with without over it its
    their each one other out up down this that these those is are be then please can you
    i p x put place move set pick grab take drop lay get leave transfer relocate position
    board boards sign signs icon icons symbol symbols object objects thing item items
    container dish tool panel plain dark light half two three four five six seven eight
    side sides robot table carefully gently
    """.split())
# Nouns that stand for any item: after a colour word they make it a colour ('the orange
# object' is orange, not the fruit), though they are no cue themselves (they are in STOP).
GENERIC_NOUNS = frozenset("object objects thing things item items one ones board sign".split())
DIRECTION_WORDS = frozenset({"left", "right", "up", "down", "upward", "upwards", "downward",
                             "downwards", "sideways"})
_POINTING = ("pointing", "points", "point", "facing", "faces", "aimed", "aiming",
             "directed", "heading")

# Relative-position phrases (token sequences; '?' marks an optional token).
RELATIVE_PHRASES: tuple[tuple[str, ...], ...] = (
    ("to", "the", "left", "of"), ("to", "the", "right", "of"), ("left", "of"),
    ("right", "of"), ("in", "front", "of"), ("next", "to"), ("close", "to"),
    ("closer", "to"), ("closest", "to"), ("far", "from"), ("farther", "from"),
    ("farthest", "from"), ("furthest", "from"), ("across", "from"), ("beside",),
    ("besides",), ("between",), ("near",), ("nearer",), ("nearest",), ("nearby",),
    ("closest",), ("behind",), ("opposite",), ("adjacent",), ("above",), ("below",),
    ("under",), ("underneath",), ("beneath",),
)
# Placement phrases that look like positions but say where the object goes.
PLACEMENT_PHRASES: tuple[tuple[str, ...], ...] = (("on", "top", "of"), ("top", "of"))

_WORD = re.compile(r"[a-z0-9]+")


def words_of(text: str) -> list[str]:
    """Lower-cased word tokens; hyphens, slashes and apostrophes split words."""
    return _WORD.findall(text.lower())


@dataclass(frozen=True)
class Lexicon:
    """Word sets of the attribute dimensions (all lower-case single words)."""

    colour: frozenset[str]
    shape: frozenset[str]
    size: frozenset[str]
    material: frozenset[str]
    position_absolute: frozenset[str]
    visual_description: frozenset[str]

    def lookup(self, word: str) -> str | None:
        """The attribute dimension of one word (plural ``-s``/``-es`` tried), or None."""
        for form in (word, word[:-1] if word.endswith("s") else None,
                     word[:-2] if word.endswith("es") else None):
            if not form:
                continue
            for dim in ("colour", "shape", "size", "material", "position_absolute",
                        "visual_description"):
                if form in getattr(self, dim):
                    return dim
        return None

    def sizes(self) -> dict[str, int]:
        """Number of words per dimension."""
        return {d: len(getattr(self, d)) for d in ("colour", "shape", "size", "material",
                                                    "position_absolute",
                                                    "visual_description")}


@lru_cache(maxsize=1)
def build_lexicon() -> Lexicon:
    """The lexicons: general word lists plus the suite's colours, shapes and the content
    words of its concept, object and receptacle descriptions."""
    from grounder.envs import icons, objects

    concepts = [c for t in icons.TASKS for c in icons.concepts(t)]
    colours = set(GENERAL_COLOURS) | set(icons.COLOURS)
    for c in concepts:
        colours |= set(words_of(c.colour)) - STOP
    for o in objects.OBJECTS:
        colours |= set(words_of(o.colour))
    for p in objects.PLATES:
        colours |= set(words_of(p.colour))
    shapes = set(GENERAL_SHAPES)
    for c in concepts:
        shapes |= set(words_of(c.shape))
    for o in objects.OBJECTS:
        shapes |= set(words_of(o.shape))
    shapes -= NOT_SHAPES
    sizes, materials = set(GENERAL_SIZES), set(GENERAL_MATERIALS)
    positions = set(ABSOLUTE_POSITIONS)
    taken = colours | shapes | sizes | materials | positions | STOP
    visual = set(GENERAL_VISUAL) | set(NOT_SHAPES)
    descriptions = [c.description for c in concepts] + [o.description for o in objects.OBJECTS]
    descriptions += [p.description for p in objects.PLATES]
    for text in descriptions:
        visual |= {w for w in words_of(text) if len(w) > 1 and not w.isdigit()}
    visual -= taken
    # Shape suffixes, relative-position words and plain container words are not
    # descriptions of a picture, even where a suite description uses them.
    visual -= {"shaped", "sided", "cornered", "bottomed", "faces", "equal", "above", "behind",
               "inside", "open", "cup", "empty"}
    return Lexicon(frozenset(colours), frozenset(shapes), frozenset(sizes),
                   frozenset(materials), frozenset(positions), frozenset(visual))


# ---- tokens ------------------------------------------------------------------------------
def default_token_counter() -> tuple[str, Callable[[str], int]]:
    """(name, counter) of VLA tokens: the shipped MiniVLA's BPE when present (no special
    tokens), else the tokenizer-free word/punctuation count of the answer contract."""
    from grounder.policy.contract import approx_tokens

    try:
        from tokenizers import Tokenizer

        from grounder.vla.minivla import WEIGHTS_DIR

        path = Path(WEIGHTS_DIR) / "tokenizer.json"
        tok = Tokenizer.from_file(str(path))
    except Exception:  # no weights shipped / no tokenizers: the stand-in is documented
        return "approx", lambda text: len(approx_tokens(text))
    return "minivla", lambda text: len(tok.encode(text, add_special_tokens=False).ids)


# ---- tagging -----------------------------------------------------------------------------
@dataclass
class CommandTags:
    """The tags of one command.

    Attributes:
        command: the command as given.
        dims: dimension -> bool, for every name in :data:`DIMENSIONS` (name dimensions
            are False when no ground truth was given).
        words / tokens: length in whitespace words and in VLA tokens (-1 = not counted).
        evidence: dimension -> the words that set it.
        delexicalised: the command with its cue words replaced by their dimension
            (``put item on the colour board on the position``), the clustering input.
    """

    command: str
    dims: dict[str, bool]
    words: int
    tokens: int = -1
    evidence: dict[str, list[str]] = field(default_factory=dict)
    delexicalised: str = ""

    @property
    def active(self) -> list[str]:
        """The dimensions that are set, in :data:`DIMENSIONS` order."""
        return [d for d in DIMENSIONS if self.dims[d]]

    def as_row(self) -> dict[str, Any]:
        """A flat dict (one DataFrame row)."""
        return {**self.dims, "words": self.words, "tokens": self.tokens,
                "dimensions": ",".join(self.active), "delexicalised": self.delexicalised}


def _get(obj: Any, key: str) -> Any:
    return obj.get(key) if isinstance(obj, dict) else getattr(obj, key, None)


def _items(spec: Any) -> list[tuple[str, dict[str, Any]]]:
    """(role, item) pairs: source, target, then distractors, as plain dicts."""
    def as_dict(item: Any) -> dict[str, Any]:
        return {k: _get(item, k) for k in ("role", "kind", "name", "colour", "shape")}

    source, target = as_dict(_get(spec, "source")), as_dict(_get(spec, "target"))
    others = []
    for it in _get(spec, "items") or ():
        d = as_dict(it)
        if d["role"] not in ("source", "target"):
            others.append(("distractor", d))
    return [("source", source), ("target", target), *others]


def _find(tokens: Sequence[str], phrase: Sequence[str], taken: Sequence[str | None]
          ) -> list[int]:
    """Start indices of ``phrase`` in ``tokens`` over untaken tokens (last word may carry a
    plural ``s``/``es``)."""
    n = len(phrase)
    out = []
    for i in range(len(tokens) - n + 1):
        if any(taken[i + k] is not None for k in range(n)):
            continue
        if list(tokens[i:i + n - 1]) != list(phrase[:-1]):
            continue
        last, want = tokens[i + n - 1], phrase[-1]
        if last in (want, want + "s", want + "es"):
            out.append(i)
    return out


class DimensionTagger:
    """Tags commands with grounding dimensions (scikit-learn-style transformer).

    Args:
        count_tokens: ``"auto"`` (MiniVLA BPE if shipped, else approximate), ``"approx"``,
            ``None`` (no token count), or a callable ``text -> int``.

    Attributes (after :meth:`fit`):
        lexicon_: the :class:`Lexicon` in use.
        tokenizer_: the token counter's name (``minivla``, ``approx``, ``callable``, ``none``).
    """

    def __init__(self, count_tokens: str | Callable[[str], int] | None = "auto") -> None:
        self.count_tokens = count_tokens

    def fit(self, commands: Iterable[str] | None = None, specs: Any = None) -> DimensionTagger:
        """Build the lexicons and the token counter (the data is not needed)."""
        self.lexicon_ = build_lexicon()
        if callable(self.count_tokens):
            self.tokenizer_, self._count = "callable", self.count_tokens
        elif self.count_tokens is None:
            self.tokenizer_, self._count = "none", None
        elif self.count_tokens == "approx":
            from grounder.policy.contract import approx_tokens

            self.tokenizer_, self._count = "approx", lambda t: len(approx_tokens(t))
        elif self.count_tokens == "auto":
            self.tokenizer_, self._count = default_token_counter()
        else:
            raise ValueError(f"count_tokens must be 'auto', 'approx', None or a callable, "
                             f"got {self.count_tokens!r}")
        return self

    def _check(self) -> None:
        if not hasattr(self, "lexicon_"):
            self.fit()

    # -- one command
    def tag(self, command: str, spec: Any = None) -> CommandTags:
        """Tag one command; ``spec`` (an ``EpisodeSpec`` or its dict) enables the name
        dimensions."""
        self._check()
        lex = self.lexicon_
        tokens = words_of(command or "")
        labels: list[str | None] = [None] * len(tokens)
        dims = dict.fromkeys(DIMENSIONS, False)
        evidence: dict[str, list[str]] = {}

        def mark(start: int, n: int, label: str, dim: str | None) -> None:
            for k in range(start, start + n):
                labels[k] = label
            if dim:
                dims[dim] = True
                evidence.setdefault(dim, []).append(" ".join(tokens[start:start + n]))

        # 1. placement phrases ('on top of the plate' says where to put it, not a cue)
        for phrase in PLACEMENT_PHRASES:
            for i in _find(tokens, phrase, labels):
                mark(i, len(phrase), "placement", None)
        # 2. names, longest first
        if spec is not None:
            self._names(tokens, labels, dims, evidence, spec, mark)
        # 3. directions ('pointing left', 'left-pointing')
        for i in range(len(tokens)):
            if labels[i] is not None:
                continue
            if tokens[i] in _POINTING:
                j = i + 1
                while j < len(tokens) and tokens[j] in ("to", "towards", "toward", "the"):
                    j += 1
                if j < len(tokens) and tokens[j] in DIRECTION_WORDS and labels[j] is None:
                    mark(i, j - i + 1, "visual_description", "visual_description")
            elif (tokens[i] in DIRECTION_WORDS and i + 1 < len(tokens)
                  and tokens[i + 1] in ("pointing", "facing") and labels[i + 1] is None):
                mark(i, 2, "visual_description", "visual_description")
        # 4. relative positions (before single words: 'left of' is not absolute)
        for phrase in RELATIVE_PHRASES:
            for i in _find(tokens, phrase, labels):
                mark(i, len(phrase), "position_relative", "position_relative")
        # 5. single words
        for i, w in enumerate(tokens):
            if labels[i] is not None or w in STOP:
                continue
            dim = lex.lookup(w)
            if dim:
                mark(i, 1, dim, dim)
        if spec is not None:
            dims["object_name_replaced"] = not dims["object_name_kept"]
            dims["target_name_replaced"] = not dims["target_name_kept"]
        tok = -1 if self._count is None else (self._count(command) if command else 0)
        return CommandTags(command=command, dims=dims, words=len((command or "").split()),
                           tokens=int(tok), evidence=evidence,
                           delexicalised=_delexicalise(tokens, labels))

    def _names(self, tokens, labels, dims, evidence, spec, mark) -> None:
        lex = self.lexicon_
        arrow_task = _get(spec, "task") == "arrow"
        entries = []
        for role, item in _items(spec):
            name = words_of(item.get("name") or "")
            if name:
                entries.append((role, item, name))
        # Longest names first so 'blue plate' is not read as 'plate'.
        for role, item, name in sorted(entries, key=lambda e: -len(e[2])):
            visual_name = item.get("kind") == "board" and all(
                lex.lookup(w) in ("colour", "shape") for w in name)
            if arrow_task and item.get("kind") == "board" and len(name) == 1 and (
                    name[0] in DIRECTION_WORDS):
                hits = [(i, 2) for i in _find(tokens, ["arrow", name[0]], labels)]
                hits += [(i, 2) for i in _find(tokens, [name[0], "arrow"], labels)]
            else:
                hits = [(i, len(name)) for i in _find(tokens, name, labels)]
                if len(name) == 1 and item.get("kind") != "board" and (
                        name[0] in lex.colour):
                    # An object named by a colour word ('orange'): followed by a content
                    # word it is the colour ('the orange ball'), not the name.
                    hits = [(i, n) for i, n in hits
                            if i + 1 >= len(tokens) or (tokens[i + 1] in STOP
                                                         and tokens[i + 1] not in GENERIC_NOUNS)]
            if not hits:
                continue
            dim = {"source": "object_name_kept", "target": "target_name_kept"}.get(
                role, "distractor_named")
            dims[dim] = True
            for i, n in hits:
                evidence.setdefault(dim, []).append(" ".join(tokens[i:i + n]))
                if visual_name:
                    # The board's name is its colour / shape: it stays a visual cue too.
                    continue
                for k in range(i, i + n):
                    labels[k] = f"name_{role}"

    # -- many commands
    def transform(self, commands: Sequence[str], specs: Sequence[Any] | None = None):
        """A DataFrame (one row per command) of the dimensions, ``words``, ``tokens``,
        ``dimensions`` (active ones, comma-joined) and ``delexicalised``."""
        import pandas as pd

        self._check()
        specs = list(specs) if specs is not None else [None] * len(commands)
        if len(specs) != len(commands):
            raise ValueError(f"{len(commands)} commands but {len(specs)} specs")
        rows = [self.tag(c, s).as_row() for c, s in zip(commands, specs)]
        cols = [*DIMENSIONS, *LENGTH_COLUMNS, "dimensions", "delexicalised"]
        return pd.DataFrame(rows, columns=cols)

    def fit_transform(self, commands: Sequence[str], specs: Sequence[Any] | None = None):
        """:meth:`fit` then :meth:`transform`."""
        return self.fit().transform(commands, specs)


PLACEHOLDERS: dict[str, str] = {
    "colour": "colour", "shape": "shape", "size": "size", "material": "material",
    "position_absolute": "position", "visual_description": "pattern",
    "name_source": "item", "name_target": "name", "name_distractor": "other",
}


def _delexicalise(tokens: Sequence[str], labels: Sequence[str | None]) -> str:
    """Cue words -> their dimension's placeholder, one placeholder per run of a label (so
    'the red and white board' and 'the red board' read alike)."""
    out: list[str] = []
    prev = None
    for w, lab in zip(tokens, labels):
        ph = PLACEHOLDERS.get(lab or "")
        if ph is None:
            out.append(w)
            prev = None
            continue
        if lab != prev:
            out.append(ph)
        prev = lab
    return " ".join(out)


def tag_command(command: str, spec: Any = None) -> CommandTags:
    """Tag one command with a default :class:`DimensionTagger` (module-level cache)."""
    return _default_tagger().tag(command, spec)


@lru_cache(maxsize=1)
def _default_tagger() -> DimensionTagger:
    return DimensionTagger().fit()


def tag_frame(frame, command_col: str = "command", spec_col: str = "spec",
              tagger: DimensionTagger | None = None):
    """Tags of every row of ``frame`` (a DataFrame with a command and a spec column),
    as a DataFrame with the same index; distinct (command, episode) pairs are tagged once."""
    import pandas as pd

    tagger = tagger or _default_tagger()
    cache: dict[tuple[str, str], dict[str, Any]] = {}
    rows = []
    has_spec = spec_col in frame.columns
    for command, spec in zip(frame[command_col], frame[spec_col] if has_spec
                             else [None] * len(frame)):
        key = (command, _spec_key(spec))
        if key not in cache:
            cache[key] = tagger.tag(command, spec).as_row()
        rows.append(cache[key])
    cols = [*DIMENSIONS, *LENGTH_COLUMNS, "dimensions", "delexicalised"]
    return pd.DataFrame(rows, columns=cols, index=frame.index)


def _spec_key(spec: Any) -> str:
    if spec is None:
        return ""
    # Names decide the name tags; (task, source name, target name, other names) is enough.
    items = _items(spec)
    return "|".join([str(_get(spec, "task"))] + [str(i.get("name")) for _, i in items])


def dimension_summary(tags, success=None):
    """Frequency of each dimension, and the success rate with / without it when
    ``success`` (per row, bool or float) is given. One row per dimension."""
    import numpy as np
    import pandas as pd

    rows = []
    for d in DIMENSIONS:
        on = tags[d].astype(bool).to_numpy()
        row = {"dimension": d, "label": DIMENSION_LABELS[d], "share": float(on.mean())
               if len(on) else np.nan, "n": int(on.sum())}
        if success is not None:
            s = np.asarray(success, float)
            row["success_with"] = float(s[on].mean()) if on.any() else np.nan
            row["success_without"] = float(s[~on].mean()) if (~on).any() else np.nan
        rows.append(row)
    return pd.DataFrame(rows)
