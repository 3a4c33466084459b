"""TextGrad's ``EngineLM`` over a reflection-LM callable.

Importing this module imports ``textgrad``, which opens a log file in
``$TEXTGRAD_LOG_DIR`` (default ``./logs``) at import time; import it through
:func:`grounder.baselines.textgrad_adapter.import_textgrad`, which points that folder at
the run's output (and keeps litellm, imported by textgrad, from fetching its model-price
map over the network).
"""

from __future__ import annotations

from typing import Any

from textgrad import EngineLM

from grounder.baselines.lm import call_lm


class CallableEngine(EngineLM):
    """A TextGrad engine that answers with a local ``str -> str`` reflection LM.

    TextGrad calls engines as ``engine(prompt, system_prompt=...)`` for both the backward
    pass (textual gradients) and the optimizer step; the last reply is kept in
    :attr:`last_response` so the adapter can apply the ``<answer>`` contract when TextGrad's
    own ``<IMPROVED_VARIABLE>`` tags are missing.
    """

    def __init__(self, lm: Any, model_string: str = "reflection-lm") -> None:
        self.lm = lm
        self.model_string = model_string
        self.last_response = ""
        self.calls = 0

    def generate(self, content: Any, system_prompt: str | None = None, **kwargs: Any) -> str:
        """One completion (multimodal content lists keep their text parts)."""
        if isinstance(content, list):
            content = "\n".join(c for c in content if isinstance(c, str))
        reply = call_lm(self.lm, content, system_prompt or self.system_prompt)
        self.last_response = reply
        self.calls += 1
        return reply

    def __call__(self, *args: Any, **kwargs: Any) -> str:
        return self.generate(*args, **kwargs)
