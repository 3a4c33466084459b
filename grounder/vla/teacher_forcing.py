"""Inputs of the teacher-forced MiniVLA comparisons: checkpoints side by side on the
expert's demonstration frames (``benchmarks/minivla_lateral.py``,
``benchmarks/minivla_release_timing.py``), and :func:`load_demos`, the one reader of the
demonstration shards (``{task}_{start}.npz`` + ``.jsonl``) that the demonstration recipe
writes and the MiniVLA training recipe trains on."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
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


def load_demos(folder: str | Path, pattern: str = "*.npz"
               ) -> tuple[dict[str, np.ndarray], list[dict]]:
    """Concatenate every shard matching ``pattern`` (e.g. ``*_grasped.npz``) under
    ``folder`` (or several, comma-separated); episode ids become global and ``folder``
    holds each frame's folder index."""
    from grounder.envs.spec import EpisodeSpec

    folders = [folder] if isinstance(folder, Path) else str(folder).split(",")
    shards = [(k, s) for k, f in enumerate(folders) for s in sorted(Path(f).glob(pattern))]
    if not shards:
        raise FileNotFoundError(f"no demonstration shards ({pattern}) in {folder}; run "
                                "python -m grounder.recipes.demos first")
    frames, actions, episode, step, source, specs = [], [], [], [], [], []
    for k, shard in shards:
        data = np.load(shard)
        with open(shard.with_suffix(".jsonl")) as f:
            ep_specs = [EpisodeSpec.from_dict(json.loads(line)) for line in f]
        frames.append(data["frames"])
        actions.append(data["actions"])
        episode.append(data["episode"] + len(specs))
        step.append(data["step"])
        source.append(np.full(len(data["step"]), k, np.int16))
        specs += ep_specs
    return ({"frames": np.concatenate(frames), "actions": np.concatenate(actions),
             "episode": np.concatenate(episode), "step": np.concatenate(step),
             "folder": np.concatenate(source)}, specs)


def comparison_inputs(checkpoints: str, demos: str
                      ) -> tuple[list[tuple[str, str | None]], dict[str, np.ndarray], list[Any]]:
    """(:func:`named_checkpoints` of ``checkpoints``, then the frames and specs of the
    VL-Think ``grasped`` demonstrations under ``demos``, as :func:`load_demos` reads them).

    Raises:
        ValueError: a bad checkpoint list.
        FileNotFoundError: no demonstrations under ``demos``.
    """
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
