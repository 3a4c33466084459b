"""The ``<answer>`` contract: only the command inside ``<answer>…</answer>`` reaches the VLA.

:func:`parse_completion` never raises. It takes, in order (the paper's reference implementation's
fallbacks):

1. ``answer`` — the last non-empty ``<answer>…</answer>`` (nested opening tags: the
   innermost text);
2. ``unclosed_answer`` — text after the last ``<answer>`` when the closing tag is missing
   (a generation cut by ``max_new_tokens``);
3. ``after_think`` — text after the last ``</think>``;
4. ``tail`` — the last 200 characters (training) / 150 (evaluation) of the completion;
5. ``instruction`` — the raw human instruction, when all of the above are empty or
   invalid (no letter left after cleaning).

:func:`next_tags` is the same contract as a grammar for decoding: the tags a completion may
write next, given the tags it has written (``CommandPolicy`` masks the others, so a
completion cannot close its answer before it has opened it).

Every result says which rule produced it (``fallback``: None for ``answer``) and whether
the per-VLA length limit truncated it; :class:`FallbackCounter` tallies them by kind so
reports show how often the contract was broken.
"""

from __future__ import annotations

import re
import unicodedata
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass

TAIL_CHARS = {"train": 200, "eval": 150}
# Command token limits of VLAs that truncate their prompt (pi0 tokenises to 48 tokens).
VLA_TOKEN_LIMITS: dict[str, int] = {"pi0": 48, "pi05": 48}
MAX_COMMAND_CHARS = 400  # a hard cap whatever the VLA: commands are one short sentence
FALLBACK_KINDS = ("unclosed_answer", "after_think", "tail", "instruction")

MAX_ANSWER_BLOCKS = 8
_TAG = re.compile(r"</?\s*(answer|think)\s*>", re.IGNORECASE)
_SPECIAL = re.compile(r"<\|[^|>]{0,40}\|>")  # chat-template tokens (<|im_end|> ...)
_WORD = re.compile(r"\w+|[^\w\s]", re.UNICODE)


@dataclass(frozen=True)
class ParsedCommand:
    """A command extracted from a completion.

    Attributes:
        command: the text for the VLA.
        fallback: None when a proper ``<answer>`` was found, else the rule used
            (one of :data:`FALLBACK_KINDS`).
        truncated: the per-VLA length limit cut the command.
        well_formed: ``<think>…</think>\\n\\n<answer>…</answer>`` (thinking on) or a
            single answer block (thinking off) — the format reward's test.
    """

    command: str
    fallback: str | None
    truncated: bool = False
    well_formed: bool = False


def clean_command(text: str) -> str:
    """Normalise a candidate: NFKC, no tags / special tokens / control chars, one line,
    collapsed spaces, no wrapping quotes."""
    text = unicodedata.normalize("NFKC", text).replace("\ufffd", " ")
    text = _SPECIAL.sub(" ", _TAG.sub(" ", text))
    text = "".join(ch if unicodedata.category(ch)[0] != "C" else " " for ch in text)
    text = " ".join(text.split())
    return text.strip(" \"'`*").strip()


def is_valid(command: str) -> bool:
    """A usable command has at least one letter."""
    return any(ch.isalpha() for ch in command)


def approx_tokens(text: str) -> list[str]:
    """Word / punctuation pieces, a tokenizer-free stand-in for a VLA's token count."""
    return _WORD.findall(text)


def limit_length(command: str, max_tokens: int | None,
                 count: Callable[[str], int] | None = None) -> tuple[str, bool]:
    """Cut ``command`` to ``max_tokens`` (by ``count``, else :func:`approx_tokens`) and
    to :data:`MAX_COMMAND_CHARS`; returns (command, truncated)."""
    truncated = False
    if len(command) > MAX_COMMAND_CHARS:
        command, truncated = command[:MAX_COMMAND_CHARS].rstrip(), True
    if max_tokens is None:
        return command, truncated
    if count is None:
        pieces = list(_WORD.finditer(command))
        if len(pieces) > max_tokens:
            command, truncated = command[: pieces[max_tokens - 1].end()].rstrip(), True
        return command, truncated
    if count(command) <= max_tokens:
        return command, truncated
    words = command.split()
    lo, hi = 0, len(words)
    while lo < hi:  # longest word prefix that fits
        mid = (lo + hi + 1) // 2
        if count(" ".join(words[:mid])) <= max_tokens:
            lo = mid
        else:
            hi = mid - 1
    return " ".join(words[:lo]), True


def is_well_formed(text: str, thinking: bool) -> bool:
    """The format reward's check (1/0 in training)."""
    body = text.strip()
    if thinking:
        return re.fullmatch(r"<think>.*?</think>\s*<answer>(?:(?!</?answer>).)+</answer>",
                            body, re.DOTALL) is not None
    return re.fullmatch(r"<answer>(?:(?!</?answer>).)+</answer>", body, re.DOTALL) is not None


def parse_completion(text: str | None, instruction: str, *, mode: str = "eval",
                     max_tokens: int | None = None,
                     count_tokens: Callable[[str], int] | None = None,
                     thinking: bool = False) -> ParsedCommand:
    """Extract the command of a completion (see the module docstring); never raises."""
    if not isinstance(text, str):
        text = "" if text is None else str(text)
    tail = TAIL_CHARS.get(mode, TAIL_CHARS["eval"])
    candidates: list[tuple[str, str | None]] = []
    low = text.lower()
    # Scan closing tags from the end with rfind (linear; a regex over a huge completion
    # full of opening tags is quadratic). '<answer>a <answer>b</answer>' -> 'b', the
    # innermost block; at most MAX_ANSWER_BLOCKS blocks are tried.
    close = len(low)
    for _ in range(MAX_ANSWER_BLOCKS):
        close = low.rfind("</answer>", 0, close)
        if close < 0:
            break
        open_ = low.rfind("<answer>", 0, close)
        if open_ < 0:
            break
        candidates.append((text[open_ + len("<answer>"): close], None))
    last_open = low.rfind("<answer>")
    if last_open >= 0 and "</answer>" not in low[last_open:]:
        candidates.append((text[last_open + len("<answer>"):], "unclosed_answer"))
    think_end = low.rfind("</think>")
    if think_end >= 0:
        candidates.append((text[think_end + len("</think>"):], "after_think"))
    candidates.append((text[-tail:] if text else "", "tail"))
    for raw, kind in candidates:
        command = clean_command(raw[: 10 * MAX_COMMAND_CHARS])  # the cap cuts it anyway
        if kind == "tail":
            # A tail must not be half a word of the thinking: drop a cut first word.
            if len(text) > tail and " " in command:
                command = command.split(" ", 1)[1]
        if is_valid(command):
            command, cut = limit_length(command, max_tokens, count_tokens)
            if is_valid(command):
                return ParsedCommand(command, kind, cut, is_well_formed(text, thinking))
    command, cut = limit_length(clean_command(instruction) or instruction, max_tokens,
                                count_tokens)
    return ParsedCommand(command, "instruction", cut, False)


class FallbackCounter:
    """Counts parses by outcome: ``answer`` plus each fallback kind and ``truncated``."""

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()

    def add(self, parsed: ParsedCommand) -> ParsedCommand:
        """Tally one parse (returns it, for chaining)."""
        self.counts["total"] += 1
        self.counts[parsed.fallback or "answer"] += 1
        if parsed.truncated:
            self.counts["truncated"] += 1
        return parsed

    @property
    def fallbacks(self) -> int:
        """Parses that did not find a proper ``<answer>``."""
        return sum(self.counts[k] for k in FALLBACK_KINDS)

    def summary(self) -> str:
        """One line, e.g. ``fallbacks 60/64 (tail 50, instruction 10); truncated 2``."""
        total = self.counts["total"]
        kinds = ", ".join(f"{k} {self.counts[k]}" for k in FALLBACK_KINDS if self.counts[k])
        out = f"fallbacks {self.fallbacks}/{total}" + (f" ({kinds})" if kinds else "")
        if self.counts["truncated"]:
            out += f"; truncated {self.counts['truncated']}"
        return out

    def as_dict(self) -> dict[str, int]:
        """Counts as a plain dict."""
        return dict(self.counts)


TAG_ORDER = {True: ("<think>", "</think>", "<answer>", "</answer>"),
             False: ("<answer>", "</answer>")}
"""The tags of a well-formed completion, in order, with thinking on (True) or off."""
TAGS = TAG_ORDER[True]


def next_tags(written: Sequence[str], thinking: bool) -> frozenset[str]:
    """The tags a completion may write next, having written the tags ``written`` in
    order: the next one of :data:`TAG_ORDER` only, and none once it is complete (or once
    it has broken the order, which decoding under the mask never does)."""
    order = TAG_ORDER[bool(thinking)]
    if tuple(written) != order[: len(written)] or len(written) >= len(order):
        return frozenset()
    return frozenset({order[len(written)]})


def token_limit(vla_name: str | None) -> int | None:
    """The command token limit of a VLA backend name (None = unlimited)."""
    return VLA_TOKEN_LIMITS.get(vla_name or "")
