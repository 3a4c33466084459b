"""Fakes for the baselines' fast tests: a rollout function and scripted reflection LMs."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


@dataclass
class FakeResult:
    """The RolloutResult fields the baselines read."""

    spec: Any
    command: str
    success: bool
    success_any: bool
    grasped_any: bool = True
    on_wrong_target_any: bool = False
    grasped_wrong_object: bool = False


class FakeRun:
    """A rollout function: success iff the command contains ``word`` (or ``rule(spec,
    command)`` holds); wrong board else. Counts the rollouts it was asked for."""

    def __init__(self, word: str = "red", rule: Any = None) -> None:
        self.word = word
        self.rule = rule or (lambda spec, command: self.word in command)
        self.requested = 0

    def __call__(self, specs: Sequence[Any], commands: Sequence[str],
                 seeds: Any = None) -> list[FakeResult]:
        self.requested += len(specs)
        out = []
        for s, c in zip(specs, commands):
            ok = bool(self.rule(s, c))
            out.append(FakeResult(s, c, ok, ok, on_wrong_target_any=not ok))
        return out


class ScriptedLM:
    """Replies to proposal requests from a list (cycling its last entry); anything else
    (TextGrad's backward pass) gets a fixed critique."""

    def __init__(self, proposals: Sequence[str], marker: str) -> None:
        self.proposals = list(proposals)
        self.marker = marker
        self.calls = 0
        self.prompts: list[str] = []

    def __call__(self, prompt: str, system: str | None = None) -> str:
        self.calls += 1
        self.prompts.append(prompt)
        if self.marker in prompt or (system and self.marker in system):
            reply = self.proposals[0] if len(self.proposals) == 1 else self.proposals.pop(0)
            return reply
        return "The robot went to the wrong board: name the board by its colour."


STARTS = {"vl_think": "grasped", "rl4vla": "pick"}


def color_key(granularity: str = "template", episodes: int = 4, val: int = 2) -> Any:
    """The first key of the ``color`` task (as both adapters' tests use it)."""
    from grounder.baselines.common import build_keys

    return build_keys(["color"], granularity, STARTS, episodes=episodes, val_episodes=val)[0]
