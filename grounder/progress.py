"""Progress bars that reach a log file too.

tqdm redraws a terminal line in place; into a file (``python -m … 2> run.log``, a job
scheduler) that is one unreadable line, or nothing for a long run. :func:`progress_bar`
keeps tqdm's bar on a terminal and writes a plain line every 30 s otherwise.
"""

from __future__ import annotations

import sys
from typing import Any

LOG_INTERVAL_S = 30.0


def progress_bar(iterable: Any = None, **kwargs: Any) -> Any:
    """``tqdm(iterable, **kwargs)``, redrawn at most every 30 s when stderr is not a
    terminal (so a log gets a line per half minute)."""
    from tqdm.auto import tqdm

    if not sys.stderr.isatty():
        kwargs.setdefault("mininterval", LOG_INTERVAL_S)
        kwargs.setdefault("ascii", True)
    return tqdm(iterable, **kwargs)
