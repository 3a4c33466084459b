"""Probing data: episodes of a task -> frames, the two prompts, ground-truth labels, groups.

Each episode (``task``, ``seed``, ``split``, ``start``) gives its first frame (and
optionally later frames of the scripted expert's trajectory), its default instruction and
a rewritten command from a selectable source, the labels read from the episode spec's
ground truth, and its group (the episode seed: probes split by episode, never by frame)::

    from probing.data import load_probe_data
    data = load_probe_data("public_info", episodes=120, rewrite_source="oracle")
    data.images.shape, data.meta[["seed", "instruction", "rewritten", "position"]]

Labels come from :func:`grounder.envs.sample_spec` alone, so they can be validated
(:func:`check_label`) before the simulator starts.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from grounder.envs import VL_THINK, EpisodeSpec, sample_spec, task_info
from grounder.envs.language import oracle_command

LABELS: tuple[str, ...] = ("target", "position", "colour")
"""Ground-truth labels: the target's concept name, its position as the camera sees it
(left / center / right) and its colour."""
REWRITE_SOURCES: tuple[str, ...] = ("oracle", "prior", "grounder")


class ProbeDataError(ValueError):
    """Bad probing input (label, rewrite source, episode count); the message is one line."""


def default_start(task: str) -> str:
    """The episode start the embedded MiniVLA is trained on: ``grasped`` for VL-Think tasks
    (the source already in the gripper), ``pick`` for RL4VLA tasks."""
    return "grasped" if task_info(task).name in VL_THINK else "pick"


def episode_specs(task: str, episodes: int, seed: int = 0, split: str = "test",
                  start: str | None = None) -> list[EpisodeSpec]:
    """Specs of episodes ``seed .. seed + episodes - 1`` (no simulator)."""
    start = start or default_start(task)
    return [sample_spec(task, s, split, start) for s in range(seed, seed + episodes)]


def label_of(spec: EpisodeSpec, label: str) -> str:
    """One ground-truth label of an episode (see :data:`LABELS`)."""
    if label == "target":
        return spec.target.name
    if label == "position":
        return spec.target.position
    if label == "colour":
        return spec.target.colour
    raise ProbeDataError(f"unknown label {label!r}; choose one of {', '.join(LABELS)}")


def check_label(specs: Sequence[EpisodeSpec], label: str, folds: int) -> None:
    """Fail early (one line) if ``label`` is unknown, has one class, or there are fewer
    episodes than cross-validation folds."""
    if label not in LABELS:
        raise ProbeDataError(f"unknown label {label!r}; choose one of {', '.join(LABELS)}")
    if len(specs) < folds:
        raise ProbeDataError(f"{len(specs)} episodes is fewer than the {folds} cross-validation "
                             "folds; pass more --episodes")
    values = {label_of(s, label) for s in specs}
    if len(values) < 2:
        task = specs[0].task if specs else "?"
        raise ProbeDataError(f"label {label!r} has one class ({next(iter(values), '')!r}) on "
                             f"{len(specs)} {task} episodes; nothing to probe")


# ---- rewritten commands ---------------------------------------------------------------------
CommandSource = Callable[[Sequence[EpisodeSpec], np.ndarray], list[str]]


def _oracle(specs: Sequence[EpisodeSpec], images: np.ndarray) -> list[str]:
    del images  # the oracle reads the ground truth
    return [oracle_command(s) for s in specs]


def _needs(module: str, what: str, issue: int) -> CommandSource:
    """A source that exists only once ``module`` lands."""

    def source(specs: Sequence[EpisodeSpec], images: np.ndarray) -> list[str]:
        raise ProbeDataError(unavailable_reason(module, what, issue) or
                             f"--rewrite-source needs {what}, whose probing adapter is not "
                             "written yet")

    return source


def unavailable_reason(module: str, what: str, issue: int) -> str | None:
    """Why a rewrite source cannot run yet (None once ``module`` is a real package)."""
    spec = importlib.util.find_spec(module.split(".")[0])
    if spec is not None:
        try:
            spec = importlib.util.find_spec(module)
        except ModuleNotFoundError:
            spec = None
    # an empty folder imports as a namespace package (origin None): not the real thing yet
    if spec is None or spec.origin is None:
        return f"not available yet: needs {what} (issue {issue})"
    return None


_SOURCES: dict[str, CommandSource] = {
    "oracle": _oracle,
    "prior": _needs("grounder.policy", "the command policy", 4),
    "grounder": _needs("grounder.train", "the trained grounder", 5),
}


def register_command_source(name: str, source: CommandSource) -> None:
    """Plug in a rewrite source: ``source(specs, first_frames) -> one command per spec``
    (the policy and trainer issues register ``prior`` and ``grounder`` here)."""
    _SOURCES[name] = source


def check_rewrite_source(name: str) -> None:
    """Fail early (one line) for an unknown or not-yet-available rewrite source."""
    if name not in _SOURCES:
        raise ProbeDataError(f"unknown rewrite source {name!r}; choose one of "
                             f"{', '.join(_SOURCES)}")
    if name == "prior":
        reason = unavailable_reason("grounder.policy", "the command policy", 4)
    elif name == "grounder":
        reason = unavailable_reason("grounder.train", "the trained grounder", 5)
    else:
        reason = None
    if reason:
        raise ProbeDataError(f"--rewrite-source {name}: {reason}")


def rewrite_commands(specs: Sequence[EpisodeSpec], images: np.ndarray,
                     source: str = "oracle") -> list[str]:
    """One rewritten command per episode from ``source`` (``oracle``: colour + position of
    the target, :func:`grounder.envs.language.oracle_command`)."""
    check_rewrite_source(source)
    commands = _SOURCES[source](specs, images)
    if len(commands) != len(specs):
        raise ProbeDataError(f"rewrite source {source!r} gave {len(commands)} commands for "
                             f"{len(specs)} episodes")
    return list(commands)


# ---- frames ---------------------------------------------------------------------------------
@dataclass
class ProbeData:
    """Frames and metadata of a probing set.

    Attributes:
        images: uint8 (N, H, W, 3), one row per (episode, frame).
        meta: DataFrame with ``task, seed, split, start, frame, group, instruction,
            rewritten`` and one column per label of :data:`LABELS`.
    """

    images: np.ndarray
    meta: Any

    def labels(self, label: str) -> np.ndarray:
        """The label column as a numpy array of strings."""
        return self.meta[label].to_numpy(dtype=str)

    @property
    def groups(self) -> np.ndarray:
        """Cross-validation groups (the episode seed)."""
        return self.meta["group"].to_numpy()


def render_frames(specs: Sequence[EpisodeSpec], frame_steps: Sequence[int] = (0,),
                  progress: Any = None) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Frames of each episode at ``frame_steps`` (0 = after ``env.reset``; later steps follow
    the scripted expert). One env for all episodes (one simulator process).

    Returns:
        ``(images uint8 (N, H, W, 3), [(episode index, step), ...])``.
    """
    from grounder.envs import make_env
    from grounder.envs.scene import CAMERA_NAME

    steps = sorted({int(s) for s in frame_steps})
    if not steps or steps[0] < 0:
        raise ProbeDataError(f"frame steps must be >= 0, got {list(frame_steps)}")
    first = specs[0]
    env = make_env(first.task, split=first.split, start=first.start)
    frames: list[np.ndarray] = []
    index: list[tuple[int, int]] = []
    try:
        for i, spec in enumerate(specs):
            obs, _ = env.reset(options={"spec": spec})
            expert = None
            for t in range(steps[-1] + 1):
                if t in steps:
                    frames.append(obs["sensor_data"][CAMERA_NAME]["rgb"][0].cpu().numpy())
                    index.append((i, t))
                if t == steps[-1]:
                    break
                if expert is None:
                    from grounder.envs.expert import ScriptedExpert

                    expert = ScriptedExpert(env)
                obs, *_ = env.step(expert.act(obs))
            if progress is not None:
                progress.update(1)
    finally:
        env.close()
    return np.stack(frames).astype(np.uint8), index


def load_probe_data(task: str, episodes: int, *, seed: int = 0, split: str = "test",
                    start: str | None = None, rewrite_source: str = "oracle",
                    frame_steps: Sequence[int] = (0,), progress: Any = None,
                    specs: Sequence[EpisodeSpec] | None = None) -> ProbeData:
    """Frames, prompts and labels of ``episodes`` episodes of ``task``.

    The rewritten command is computed once per episode, from its first frame, and kept for
    all of the episode's frames (the grounder writes one command per episode).
    """
    import pandas as pd

    check_rewrite_source(rewrite_source)
    specs = list(specs) if specs is not None else episode_specs(task, episodes, seed, split,
                                                                start)
    images, index = render_frames(specs, frame_steps, progress)
    first = np.stack([images[k] for k, (_, t) in enumerate(index)
                      if t == min(frame_steps)])
    rewritten = rewrite_commands(specs, first, rewrite_source)
    rows = []
    for i, t in index:
        s = specs[i]
        rows.append({"task": s.task, "seed": s.seed, "split": s.split, "start": s.start,
                     "frame": t, "group": s.seed, "instruction": s.instruction,
                     "rewritten": rewritten[i], **{lab: label_of(s, lab) for lab in LABELS}})
    return ProbeData(images=images, meta=pd.DataFrame(rows))
