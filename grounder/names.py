"""Comma-separated name lists, as ``--tasks`` and ``--layers`` take them (no imports: any
module can use it, the light task registry included)."""

from __future__ import annotations

from collections.abc import Callable, Iterable


def expand_names(spec: str | Iterable[str], expand: Callable[[str], Iterable[str]]
                 ) -> list[str]:
    """The names a list stands for, in order and each once.

    ``spec`` is a comma-separated string or a sequence of names; blank items are skipped
    and every other item (stripped) goes through ``expand``, which returns the names it
    stands for (a group its members, a plain name itself) and raises on an unknown one.
    """
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    out: list[str] = []
    for raw in items:
        name = raw.strip()
        if not name:
            continue
        for n in expand(name):
            if n not in out:
                out.append(n)
    return out
