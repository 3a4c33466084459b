"""Inputs of the teacher-forced MiniVLA comparisons: checkpoints side by side on the
expert's demonstration frames (``benchmarks/minivla_lateral.py``,
``benchmarks/minivla_release_timing.py``)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

import numpy as np


def named_checkpoints(text: str) -> list[tuple[str, str | None]]:
    """``NAME=PATH,...`` -> ``[(name, path)]``, a PATH of ``default`` -> None (the shipped
    weights, as :func:`grounder.vla.minivla.load_minivla` takes them).

    Raises:
        ValueError: an entry is not ``NAME=PATH``.
    """
    pairs = [c.split("=", 1) for c in text.split(",")]
    if any(len(c) != 2 for c in pairs):
        raise ValueError(f"checkpoints take NAME=PATH pairs, got {text!r}")
    return [(name, None if path == "default" else path) for name, path in pairs]


def comparison_inputs(checkpoints: str, demos: str
                      ) -> tuple[list[tuple[str, str | None]], dict[str, np.ndarray], list[Any]]:
    """(:func:`named_checkpoints` of ``checkpoints``, then the frames and specs of the
    VL-Think ``grasped`` demonstrations under ``demos``, as
    :func:`grounder.vla.train_minivla.load_demos` reads them).

    Raises:
        ValueError: a bad checkpoint list.
        FileNotFoundError: no demonstrations under ``demos``.
    """
    from grounder.vla.train_minivla import load_demos

    pairs = named_checkpoints(checkpoints)
    data, specs = load_demos(demos, "*_grasped.npz")
    return pairs, data, specs


def comparison_parser(description: str, demos: str) -> argparse.ArgumentParser:
    """A parser with the comparisons' ``--checkpoints`` and ``--demos`` (default
    ``demos``) and ``--out``; a script adds its own flags."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--checkpoints", default="shipped=default",
                   help="comma-separated NAME=PATH; PATH 'default' is the shipped weights")
    p.add_argument("--demos", default=demos)
    p.add_argument("--out", default="benchmarks/results")
    return p


def parse_comparison(p: argparse.ArgumentParser, argv: Sequence[str] | None = None
                     ) -> tuple[argparse.Namespace, list[tuple[str, str | None]],
                                dict[str, np.ndarray], list[Any]]:
    """``(args, checkpoints, frames, specs)`` of a :func:`comparison_parser` command line
    (:func:`comparison_inputs`); bad input is ``p.error`` (one line, exit 2)."""
    a = p.parse_args(argv)
    try:
        return (a, *comparison_inputs(a.checkpoints, a.demos))
    except (ValueError, FileNotFoundError) as err:
        p.error(str(err))
