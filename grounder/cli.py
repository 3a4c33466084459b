"""The parser of a config dataclass, for entry points not yet on :mod:`grounder.args`.

``dataclass_parser(Config, prog)`` is :func:`grounder.args.build_parser`: the one parser
builder (``transformers.HfArgumentParser``; ``--flag_name`` and ``--flag-name``; a bool
field takes ``--x``, ``--x true|false`` and, when it defaults to true, ``--no-x``; bad
values exit 2 with ``prog: error: <one line>``). New entry points call
:func:`grounder.args.parse_config`, which also builds the config and runs its ``check()``.
"""

from __future__ import annotations

from typing import Any


def dataclass_parser(config_cls: type, prog: str, description: str | None = None) -> Any:
    """An ``argparse.ArgumentParser`` with every field of ``config_cls`` as an option."""
    from grounder.args import build_parser

    return build_parser(config_cls, prog, description)
