"""Progress bars that reach a log file too.

tqdm redraws a terminal line in place; into a file (``python -m … 2> run.log``, a job
scheduler) that is one unreadable line, or nothing for a long run. :func:`progress_bar`
keeps tqdm's bar on a terminal and writes a plain line every 30 s otherwise.
"""

from __future__ import annotations

import sys
from typing import Any

LOG_INTERVAL_S = 30.0


class _LineWriter:
    """A stream that turns tqdm's in-place redraws (``\\r``) into log lines."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream

    def write(self, text: str) -> None:
        for line in text.replace("\r", "\n").split("\n"):
            if line.strip():
                self.stream.write(line + "\n")

    def flush(self) -> None:
        self.stream.flush()


def progress_bar(iterable: Any = None, **kwargs: Any) -> Any:
    """``tqdm(iterable, **kwargs)``; when stderr is not a terminal, one plain line at most
    every 30 s (so a log file reads as a list of progress lines)."""
    from tqdm.auto import tqdm

    if not sys.stderr.isatty():
        kwargs.setdefault("mininterval", LOG_INTERVAL_S)
        kwargs.setdefault("ascii", True)
        kwargs.setdefault("file", _LineWriter(sys.stderr))
    return tqdm(iterable, **kwargs)
