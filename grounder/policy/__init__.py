"""The command policy: prompts with the command-space prior, the ``<answer>`` contract,
the VLM wrapper and the failure-derived prior.

Public face::

    from grounder.policy import PolicyConfig, load_policy, parse_completion
    policy = load_policy(PolicyConfig(model="embedded", prompt_set="guided"))  # the default
    outs = policy.generate(first_frames, instructions)      # -> [PolicyOutput]
    print(policy.counter.summary())                         # fallbacks by kind

``model="embedded"`` is the shipped tiny grounder (:data:`EMBEDDED_DIR`), warm-started on
the command-space prior (:mod:`.prior_commands`) by ``python -m grounder.recipes.warm_start``;
``tiny=True`` builds a random-init model of the same class (tests).

Importing this package is cheap; torch / transformers load on first use.
"""

from __future__ import annotations

from grounder.policy.contract import (
    FALLBACK_KINDS,
    VLA_TOKEN_LIMITS,
    FallbackCounter,
    ParsedCommand,
    parse_completion,
    token_limit,
)
from grounder.policy.prompts import (
    PROMPT_SETS,
    UnknownPromptError,
    build_messages,
    load_prior_rules,
    system_prompt,
)

__all__ = [
    "EMBEDDED_DIR", "FALLBACK_KINDS", "PROMPT_SETS", "VLA_TOKEN_LIMITS", "CommandPolicy",
    "FallbackCounter", "ParsedCommand", "PolicyConfig", "PolicyLoadError", "PolicyOutput",
    "UnknownPromptError", "build_messages", "load_embedded", "load_policy", "load_prior_rules",
    "parse_completion", "system_prompt", "token_limit",
]


def __getattr__(name: str):
    # The VLM wrapper imports numpy/PIL and, on use, torch; keep CLI arg parsing light.
    if name in ("CommandPolicy", "EMBEDDED_DIR", "PolicyConfig", "PolicyLoadError",
                "PolicyOutput", "load_embedded", "load_policy"):
        from grounder.policy import vlm

        return getattr(vlm, name)
    raise AttributeError(name)
