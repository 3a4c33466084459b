"""Inputs of the teacher-forced MiniVLA comparisons: checkpoints side by side on the
expert's demonstration frames (``benchmarks/minivla_lateral.py``,
``benchmarks/minivla_release_timing.py``), and :func:`load_demos`, the one reader of the
demonstration shards (``{task}_{start}.npz`` + ``.jsonl``) that the demonstration recipe
writes and the MiniVLA training recipe trains on. A comparison script's ``Config``
inherits :class:`ComparisonArgs` and is parsed by :func:`parse_comparison` (the shared
builder, :mod:`grounder.args`)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from grounder.args import ArgsError, arg, check_out_dir, parse_resolved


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
    ``folder`` (or several, comma-separated); episode ids become global, ``folder`` holds
    each frame's folder index and ``states`` each frame's robot state (NaN rows for shards
    recorded before the demonstrations kept it)."""
    from grounder.envs.proprio import STATE_DIM
    from grounder.envs.spec import EpisodeSpec

    folders = [folder] if isinstance(folder, Path) else str(folder).split(",")
    shards = [(k, s) for k, f in enumerate(folders) for s in sorted(Path(f).glob(pattern))]
    if not shards:
        raise FileNotFoundError(f"no demonstration shards ({pattern}) in {folder}; run "
                                "python -m grounder.recipes.demos first")
    # Frames are most of the memory: fill one preallocated array shard by shard, so
    # loading peaks at the data's size plus one shard, not twice the data's size.
    lengths = []
    for _, shard in shards:
        with np.load(shard) as data:
            lengths.append(len(data["step"]))
    frames = None
    actions, states, episode, step, source, specs = [], [], [], [], [], []
    start = 0
    for (k, shard), n in zip(shards, lengths):
        with np.load(shard) as data:
            shard_frames = data["frames"]
            if frames is None:
                frames = np.empty((sum(lengths), *shard_frames.shape[1:]), shard_frames.dtype)
            frames[start:start + n] = shard_frames
            del shard_frames
            actions.append(data["actions"])
            states.append(data["states"] if "states" in data.files
                          else np.full((n, STATE_DIM), np.nan, np.float32))
            episode.append(data["episode"] + len(specs))
            step.append(data["step"])
        with open(shard.with_suffix(".jsonl")) as f:
            specs += [EpisodeSpec.from_dict(json.loads(line)) for line in f]
        source.append(np.full(n, k, np.int16))
        start += n
    return ({"frames": frames, "actions": np.concatenate(actions),
             "states": np.concatenate(states),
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


@dataclass
class ComparisonArgs:
    """The arguments every teacher-forced comparison takes; a script's ``Config``
    inherits them and adds its own fields (parsed by :func:`parse_comparison`)."""

    checkpoints: str = arg("shipped=default", "comma-separated NAME=PATH; PATH 'default' is "
                           "the shipped weights")
    demos: str = arg("data/demos", "folder(s) of demonstration shards (comma-separated); "
                     "the VL-Think grasped ones (*_grasped.npz) are compared on")
    out: str = arg("benchmarks/results", "output folder")

    def check(self) -> None:
        """The checkpoint list, the demonstrations and the output folder, before any work
        (raises :class:`grounder.args.ArgsError`, one line)."""
        try:
            named_checkpoints(self.checkpoints)
        except ValueError as err:
            raise ArgsError(str(err)) from None
        if not any(any(Path(f).glob("*_grasped.npz")) for f in self.demos.split(",")):
            raise ArgsError(f"no demonstration shards (*_grasped.npz) in {self.demos}; run "
                            "python -m grounder.recipes.demos first")
        check_out_dir(self.out)


C = TypeVar("C", bound=ComparisonArgs)


def parse_comparison(config_cls: type[C], argv: Sequence[str] | None, prog: str,
                     description: str | None = None
                     ) -> tuple[C, list[tuple[str, str | None]], dict[str, np.ndarray], list[Any]]:
    """``(cfg, checkpoints, frames, specs)`` of a comparison's command line: ``argv``
    parsed into ``config_cls`` (a :class:`ComparisonArgs`) by
    :func:`grounder.args.parse_resolved` with :func:`comparison_inputs`; bad input is one
    ``prog: error: ...`` line and exit 2."""
    cfg, inputs = parse_resolved(config_cls, argv, prog, description,
                                 lambda c: comparison_inputs(c.checkpoints, c.demos),
                                 (ValueError, FileNotFoundError))
    return (cfg, *inputs)
