"""What a command policy is to its callers: a source of one command per episode.

The evaluator's policies (``raw``, ``oracle``, ``truth:<dims>``, the VLM policies in
:mod:`grounder.evaluate`) and the language-space baselines' (:mod:`grounder.baselines.policy`)
implement :class:`CommandSource`; it lives here, below both, so neither imports the other
for it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


class CommandSource:
    """A policy of the evaluator: one command per episode.

    Subclasses set ``needs_frames`` when they read the first camera frame and implement
    :meth:`commands`; :meth:`fallbacks` returns the contract outcome per command (None
    for policies without a contract).
    """

    name: str = "policy"
    needs_frames: bool = False

    def commands(self, specs: Sequence[Any], frames: Any, seed: int) -> list[str]:
        """Commands for ``specs`` (``frames``: first frames, or None)."""
        raise NotImplementedError

    def fallbacks(self) -> list[str | None] | None:
        """The ``<answer>`` fallback kind of each command of the last call (None = ok)."""
        return None

    def describe(self) -> dict[str, Any]:
        """For ``eval.json``."""
        return {"name": self.name}
