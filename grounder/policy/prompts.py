"""Prompt sets of the command policy and the prior rules they include.

- ``guided``: the structured command-space prior (the paper's guided prompt, paraphrased): the robot
  sees only pixels and reads words literally, so ground the target and the object in
  what is visible; plus a block of *prior rules* (derived from the frozen VLA's failures
  by :mod:`grounder.recipes.derive_prior`, or the reference's hand-written ones).
- ``simple``: a generic rewrite request with no structure and no rules — the paper's
  "no reasoning" ablation.

Both take a thinking switch: on, the model reasons in ``<think>…</think>`` first; off,
it answers directly. Either way only ``<answer>…</answer>`` reaches the VLA.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

PRIORS_DIR = Path(__file__).parent / "priors"
DEFAULT_PRIOR = "derived"  # the rules derived on the embedded world (shipped file)
# derived: from the first MiniVLA's failures (the shipped grounder's prompt); derived_v3:
# from MiniVLA v3's (python -m grounder.recipes.derive_prior --checkpoint minivla-v3
# --episodes 16 --workers inline:8 --out grounder/policy/priors/derived_minivla_v3.json).
PRIOR_FILES = {"derived": PRIORS_DIR / "derived_embedded.json",
               "derived_v3": PRIORS_DIR / "derived_minivla_v3.json",
               "reference": PRIORS_DIR / "reference.txt"}


@dataclass(frozen=True)
class PromptSet:
    """A system prompt and whether the prior rules are appended to it."""

    name: str
    system: str
    uses_prior: bool


GUIDED_SYSTEM = (
    "You turn a person's request into a command for a robot arm driven by a "
    "vision-language-action model. That model only looks at the camera image and takes "
    "your words literally; it may not recognise things the way you do.\n"
    "How to write the command:\n"
    "- Keep the name of an object when a robot would know it; replace it only when it "
    "would not.\n"
    "- Write a single short sentence in plain, everyday words.\n"
    "- Pin down the object and the destination with what can be seen: where it is "
    "(left, middle, right, near what), its colour, size and shape. Use several cues "
    "together when one is not enough.\n"
    "- When the destination looks like something simpler, call it by that simpler name.\n"
    "- Never rely on what a logo, brand, icon or symbol means; say what it looks like."
)

SIMPLE_SYSTEM = (
    "Rewrite the instruction below as a clear command for a robot. Keep it short."
)

PROMPT_SETS: dict[str, PromptSet] = {
    "guided": PromptSet("guided", GUIDED_SYSTEM, True),
    "simple": PromptSet("simple", SIMPLE_SYSTEM, False),
}

THINKING_ON = ("First reason briefly inside <think> and </think>, then write only the "
               "command inside <answer> and </answer>.")
THINKING_OFF = "Do not explain. Reply with only the command inside <answer> and </answer>."


class UnknownPromptError(ValueError):
    """A prompt set or prior-rules name that does not exist."""


def reference_rules() -> str:
    """The reference implementation's hand-written rules (paraphrased), one per line."""
    return (PRIORS_DIR / "reference.txt").read_text().strip()


def load_prior_rules(name_or_path: str | None = DEFAULT_PRIOR) -> str:
    """Prior rules as text: ``derived`` (shipped, from the embedded world's failures),
    ``reference`` (hand-written), a path to a ``.txt`` / derive_prior ``.json`` file,
    or None / ``none`` (no rules).

    Raises:
        UnknownPromptError: an unknown name or a missing file.
    """
    if name_or_path in (None, "", "none"):
        return ""
    path = PRIOR_FILES.get(name_or_path, Path(name_or_path))
    if not path.is_file():
        raise UnknownPromptError(
            f"unknown prior rules {name_or_path!r}; choose {', '.join(PRIOR_FILES)}, none, "
            "or a file written by python -m grounder.recipes.derive_prior")
    if path.suffix == ".json":
        data = json.loads(path.read_text())
        return "\n".join(f"- {r['rule']}" if isinstance(r, dict) else f"- {r}"
                         for r in data.get("rules", []))
    return path.read_text().strip()


def system_prompt(prompt_set: str, thinking: bool, prior_rules: str = "") -> str:
    """The full system prompt of a prompt set.

    Raises:
        UnknownPromptError: unknown ``prompt_set``.
    """
    if prompt_set not in PROMPT_SETS:
        raise UnknownPromptError(f"unknown prompt set {prompt_set!r}; choose "
                                 f"{', '.join(PROMPT_SETS)}")
    p = PROMPT_SETS[prompt_set]
    parts = [p.system]
    if p.uses_prior and prior_rules.strip():
        parts.append("What is known about this robot's failures:\n" + prior_rules.strip())
    parts.append(THINKING_ON if thinking else THINKING_OFF)
    return "\n\n".join(parts)


def build_messages(instruction: str, *, prompt_set: str = "guided", thinking: bool = False,
                   prior_rules: str = "", with_image: bool = True) -> list[dict]:
    """Chat messages: system prompt, then the first frame and the instruction."""
    content: list[dict] = [{"type": "image"}] if with_image else []
    content.append({"type": "text", "text": f"Instruction: {instruction}"})
    # Content is a list of parts in every message: Arrow (TRL's datasets) cannot store a
    # column that mixes strings and lists.
    return [{"role": "system",
             "content": [{"type": "text", "text": system_prompt(prompt_set, thinking,
                                                                prior_rules)}]},
            {"role": "user", "content": content}]
