"""Command-line arguments from a config dataclass (the entry scripts' shared parser).

Every field becomes ``--field-name`` with the field's type and default; a bool field
accepts ``--x`` (true), ``--x true|false`` and ``--no-x``. Bad values exit 2 with one
line, as argparse does.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from typing import Any


def parse_bool(text: str) -> bool:
    """``true/false`` (also 1/0, yes/no, on/off) -> bool; anything else is an argparse error."""
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {text!r}")


def _scalar_type(hint: Any) -> Any:
    """``int | None`` -> int; a plain scalar type unchanged; anything else -> str."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        hint = args[0] if len(args) == 1 else str
    return hint if hint in (bool, int, float, str) else str


def add_dataclass_arguments(parser: argparse.ArgumentParser, config_cls: type,
                            skip: tuple[str, ...] = ()) -> argparse.ArgumentParser:
    """Add one option per field of ``config_cls`` (except ``skip``) to ``parser``."""
    hints = typing.get_type_hints(config_cls)
    for f in dataclasses.fields(config_cls):
        if f.name in skip:
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        flag = "--" + f.name.replace("_", "-")
        kind = _scalar_type(hints[f.name])
        if kind is bool:
            parser.add_argument(flag, dest=f.name, type=parse_bool, nargs="?", const=True,
                                default=default, metavar="BOOL")
            parser.add_argument("--no-" + f.name.replace("_", "-"), dest=f.name,
                                action="store_false", help=argparse.SUPPRESS)
        else:
            parser.add_argument(flag, dest=f.name, type=kind, default=default)
    return parser


def dataclass_parser(config_cls: type, prog: str, description: str | None = None
                     ) -> argparse.ArgumentParser:
    """An ``ArgumentParser`` with every field of ``config_cls`` as an option."""
    parser = argparse.ArgumentParser(prog=prog, description=description,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    return add_dataclass_arguments(parser, config_cls)
