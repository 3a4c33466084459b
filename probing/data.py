"""Probing data: episodes of a task -> frames, the two prompts, ground-truth labels, groups.

Each episode (``task``, ``seed``, ``split``, ``start``) gives its first frame (and
optionally later frames of the scripted expert's trajectory), its default instruction and
a rewritten command from a selectable source, the labels read from the episode spec's
ground truth, and its group (the episode seed: probes split by episode, never by frame)::

    from probing.data import load_probe_data
    data = load_probe_data("public_info", episodes=120, rewrite_source="oracle")
    data.images.shape, data.meta[["seed", "instruction", "rewritten", "position"]]

Ground-truth labels (:data:`LABELS`) come from :func:`grounder.envs.sample_spec` alone, so
they can be validated (:func:`check_label`) before the simulator starts. The action labels
(:data:`ACTION_LABELS`) are the probed VLA's own greedy action on each (frame, command) row
(:func:`action_labels`): does the state encode what the model is about to do.

Rewrite sources ``truth:<dims>`` (``truth:colour``, ``truth:shape``, ``truth:colour+shape``,
any :data:`grounder.envs.language.TRUTH_DIMENSIONS`) name the target by those dimensions
only (:func:`grounder.envs.language.truth_command`); episodes where they cannot single the
target out have no such command and are dropped (:func:`named_episodes` says how many).
"""

from __future__ import annotations

import importlib.util
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from grounder.envs import EpisodeSpec, sample_spec, task_info
from grounder.envs.language import (
    UnknownDimensionError,
    oracle_command,
    parse_dimensions,
    truth_command,
)

LABELS: tuple[str, ...] = ("target", "position", "colour", "shape")
"""Ground-truth labels: the target's concept name, its position as the camera sees it
(left / center / right), its colour and its shape label."""
ACTION_LABELS: tuple[str, ...] = ("action_lateral", "action_gripper")
"""The VLA's own upcoming action on the row's (frame, command): ``action_lateral`` the sign
of its lateral (world y) move, ``left`` / ``right`` (image left is world -y) or ``still``
(the zero bin); ``action_gripper`` its gripper bin, ``open`` (> 0) or ``close``."""
ALL_LABELS: tuple[str, ...] = LABELS + ACTION_LABELS
REWRITE_SOURCES: tuple[str, ...] = ("oracle", "prior", "grounder")
TRUTH_PREFIX = "truth:"
"""``truth:<dims>`` rewrite sources: the target named by ``dims`` only."""


class ProbeDataError(ValueError):
    """Bad probing input (label, rewrite source, episode count); the message is one line."""


def episode_specs(task: str, episodes: int, seed: int = 0, split: str = "test",
                  start: str | None = None) -> list[EpisodeSpec]:
    """Specs of episodes ``seed .. seed + episodes - 1`` (no simulator)."""
    start = start or task_info(task).default_start
    return [sample_spec(task, s, split, start) for s in range(seed, seed + episodes)]


def label_of(spec: EpisodeSpec, label: str) -> str:
    """One ground-truth label of an episode (see :data:`LABELS`)."""
    if label == "target":
        return spec.target.name
    if label == "position":
        return spec.target.position
    if label == "colour":
        return spec.target.colour
    if label == "shape":
        return spec.target.shape
    raise ProbeDataError(f"unknown label {label!r}; choose one of {', '.join(ALL_LABELS)}")


def check_label(specs: Sequence[EpisodeSpec], label: str, folds: int) -> None:
    """Fail early (one line) if ``label`` is unknown, has one class, or there are fewer
    episodes than cross-validation folds. Action labels need the VLA: only their name and
    the episode count are checked here (their classes by :func:`check_classes`)."""
    if label not in ALL_LABELS:
        raise ProbeDataError(f"unknown label {label!r}; choose one of {', '.join(ALL_LABELS)}")
    if len(specs) < folds:
        raise ProbeDataError(f"{len(specs)} episodes is fewer than the {folds} cross-validation "
                             "folds; pass more --episodes")
    if label in ACTION_LABELS:
        return
    task = specs[0].task if specs else "?"
    check_classes([label_of(s, label) for s in specs], label, folds,
                  f"{len(specs)} {task} episodes")


def check_classes(values: Sequence[str], label: str, folds: int, what: str) -> None:
    """Fail (one line) if ``values`` has one class or no class with ``folds`` members."""
    counts = Counter(values)
    if len(counts) < 2:
        raise ProbeDataError(f"label {label!r} has one class ({next(iter(counts), '')!r}) on "
                             f"{what}; nothing to probe")
    if max(counts.values()) < folds:
        raise ProbeDataError(f"label {label!r}: no class has {folds} of the {what}, too few "
                             f"for {folds} folds; pass more --episodes")


def control_types(specs: Sequence[EpisodeSpec]) -> np.ndarray:
    """The control task's types, one per episode: the target's (concept, position).

    Why not the concept alone (Hewitt & Liang's word type): the raw instruction names the
    concept, so a control keyed on it is read off the prompt; an oracle or ``truth:place``
    command names the position. No prompt names both, so memorising this type -> label
    map needs the image as well as the words.
    """
    return np.array([f"{s.target.name}@{s.target.position}" for s in specs])


def action_labels(vla: Any, images: np.ndarray, commands: Sequence[str], label: str,
                  batch_size: int = 16) -> np.ndarray:
    """The VLA's own greedy action on each (frame, command) row as an :data:`ACTION_LABELS`
    class (string array)."""
    if label not in ACTION_LABELS:
        raise ProbeDataError(f"unknown action label {label!r}; choose one of "
                             f"{', '.join(ACTION_LABELS)}")
    commands = list(commands)
    acts = np.concatenate([vla.act(images[i:i + batch_size], commands[i:i + batch_size])
                           for i in range(0, len(commands), batch_size)])
    if label == "action_gripper":
        return np.where(acts[:, 6] > 0, "open", "close")
    # greedy decoding lands on bin centres: the centre bin un-normalises to exactly 0 here
    dy = acts[:, 1]
    return np.where(dy > 1e-6, "right", np.where(dy < -1e-6, "left", "still"))


# ---- rewritten commands ---------------------------------------------------------------------
CommandSource = Callable[[Sequence[EpisodeSpec], np.ndarray], list[str]]
"""``source(specs, first_frames) -> one command per episode``."""


def _oracle(specs: Sequence[EpisodeSpec], images: np.ndarray) -> list[str]:
    del images  # the oracle reads the ground truth
    return [oracle_command(s) for s in specs]


def unavailable_reason(name: str) -> str | None:
    """Why rewrite source ``name`` cannot run yet (None when it can)."""
    needs = {"prior": ("grounder.policy", "the command policy", 4),
             "grounder": ("grounder.train", "the trained grounder", 5)}
    if name not in needs:
        return None
    module, what, issue = needs[name]
    try:
        spec = importlib.util.find_spec(module)
    except ModuleNotFoundError:
        spec = None
    # an empty folder imports as a namespace package (origin None): not the real thing yet
    if spec is None or spec.origin is None:
        return f"not available yet: needs {what} (issue {issue})"
    return None


_PLUGINS: dict[str, CommandSource] = {}


def register_command_source(name: str, source: CommandSource) -> None:
    """Plug in another rewrite source under ``name`` (selectable as ``--rewrite-source``)."""
    _PLUGINS[name] = source


def rewrite_source_names() -> tuple[str, ...]:
    """Names ``--rewrite-source`` accepts."""
    return REWRITE_SOURCES + tuple(n for n in _PLUGINS if n not in REWRITE_SOURCES)


def check_rewrite_source(name: str) -> None:
    """Fail early (one line) for an unknown or not-yet-available rewrite source."""
    if name.startswith(TRUTH_PREFIX):
        try:
            parse_dimensions(name[len(TRUTH_PREFIX):])
        except UnknownDimensionError as err:
            raise ProbeDataError(f"--rewrite-source {name}: {err}") from None
        return
    if name not in rewrite_source_names():
        raise ProbeDataError(f"unknown rewrite source {name!r}; choose one of "
                             f"{', '.join(rewrite_source_names())} or truth:<dims> "
                             "(truth:colour, truth:shape, ...)")
    reason = unavailable_reason(name)
    if reason:
        raise ProbeDataError(f"--rewrite-source {name}: {reason}")


def grounder_adapter(adapter: str | None, family: str = "vl_think") -> str:
    """The LoRA folder the ``grounder`` rewrite source loads: ``adapter``, else the one
    shipped for ``family`` (raises :class:`ProbeDataError` when none is shipped)."""
    if adapter is not None:
        return adapter
    from grounder.policy.vlm import SHIPPED_ADAPTERS

    shipped = SHIPPED_ADAPTERS[family]
    if not (shipped / "adapter_config.json").is_file():
        raise ProbeDataError("--rewrite-source grounder needs --adapter (the trained "
                             f"grounder's LoRA folder): none shipped at {shipped}")
    return str(shipped)


def make_command_source(name: str, *, policy: str | None = None, adapter: str | None = None,
                        vla_name: str | None = None, seed: int = 0,
                        family: str = "vl_think") -> CommandSource:
    """The rewrite source ``name``, ready to run (a policy model is loaded here, so that a
    bad path fails before the simulator starts).

    Args:
        name: ``oracle`` (target colour + position from the ground truth), ``prior`` (the
            command policy with the command-space prior, no training), ``grounder`` (the
            same policy with a trained LoRA ``adapter``) or a registered plug-in.
        policy: the policy VLM (hub id / folder; ``tiny`` = random-init tiny Qwen-VL;
            default: the policy's own default model).
        adapter: the trained grounder's LoRA folder (``grounder`` only; default: the
            adapter shipped for ``family``, :data:`grounder.policy.vlm.SHIPPED_ADAPTERS`).
        family: the probed task's family (``vl_think`` or ``rl4vla``).
        vla_name: the probed VLA's backend name (the policy's command length limit).
        seed: sampling seed of the policy.

    Raises:
        ProbeDataError: one line (unknown / unavailable source, policy that does not load).
    """
    check_rewrite_source(name)
    if name == "oracle":
        return _oracle
    if name.startswith(TRUTH_PREFIX):
        dims = parse_dimensions(name[len(TRUTH_PREFIX):])

        def truth(specs: Sequence[EpisodeSpec], images: np.ndarray) -> list[str | None]:
            del images  # built from the ground truth
            return [truth_command(s, dims) for s in specs]

        return truth  # type: ignore[return-value]
    if name in _PLUGINS:
        return _PLUGINS[name]
    from grounder.policy import PolicyConfig, PolicyLoadError, load_policy

    if name == "grounder":
        adapter = grounder_adapter(adapter, family)

    overrides: dict[str, Any] = {"vla_name": vla_name, "seed": seed,
                                 "adapter": adapter if name == "grounder" else None}
    if policy == "tiny":
        overrides["tiny"] = True
    elif policy is not None:
        overrides["model"] = policy
    try:
        model = load_policy(PolicyConfig(), **overrides)
    except PolicyLoadError as err:
        raise ProbeDataError(str(err).splitlines()[0]) from None

    def source(specs: Sequence[EpisodeSpec], images: np.ndarray) -> list[str]:
        out: list[str] = []
        for i in range(0, len(specs), 8):  # small generation batches bound memory
            outs = model.generate(images[i:i + 8], [s.instruction for s in specs[i:i + 8]],
                                  seed=seed)  # per-row sampling: batch-invariant
            out += [o.command for o in outs]
        return out

    return source


def named_episodes(specs: Sequence[EpisodeSpec], source: str
                   ) -> tuple[list[EpisodeSpec], int]:
    """The episodes rewrite source ``source`` has a command for, and how many it drops.

    ``truth:<dims>`` sources return None where ``dims`` cannot single the target out (two
    blue boards under ``truth:colour``; a pictorial shape under ``truth:shape``); those
    episodes are dropped before anything renders. Other sources keep every episode.
    """
    specs = list(specs)
    if not source.startswith(TRUTH_PREFIX):
        return specs, 0
    fn = make_command_source(source)
    kept = [s for s, c in zip(specs, fn(specs, np.zeros((len(specs), 1, 1, 3), np.uint8)))
            if c is not None]
    return kept, len(specs) - len(kept)


def rewrite_commands(specs: Sequence[EpisodeSpec], images: np.ndarray,
                     source: str | CommandSource = "oracle") -> list[str | None]:
    """One rewritten command per episode from ``source`` (a name or a ready source); None
    where a ``truth:`` source cannot name the target."""
    fn = make_command_source(source) if isinstance(source, str) else source
    commands = list(fn(specs, images))
    if len(commands) != len(specs):
        raise ProbeDataError(f"the rewrite source gave {len(commands)} commands for "
                             f"{len(specs)} episodes")
    return commands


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
    dropped: int = 0
    """Episodes dropped because the rewrite source had no command for them."""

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
    from grounder.envs.camera import camera_frame
    from grounder.envs.expert import expert_steps

    steps = sorted({int(s) for s in frame_steps})
    if not steps or steps[0] < 0:
        raise ProbeDataError(f"frame steps must be >= 0, got {list(frame_steps)}")
    first = specs[0]
    env = make_env(first.task, split=first.split, start=first.start)
    frames: list[np.ndarray] = []
    index: list[tuple[int, int]] = []
    try:
        for i, spec in enumerate(specs):
            # the expert's trajectory up to the last asked step, even past its release
            for st in expert_steps(env, spec, max_steps=max(steps[-1], 1), until_done=False):
                if st.step in steps:
                    frames.append(camera_frame(st.obs))
                    index.append((i, st.step))
                if st.step == steps[-1]:
                    break
            if progress is not None:
                progress.update(1)
    finally:
        env.close()
    return np.stack(frames).astype(np.uint8), index


def load_probe_data(task: str, episodes: int, *, seed: int = 0, split: str = "test",
                    start: str | None = None,
                    rewrite_source: str | CommandSource = "oracle",
                    frame_steps: Sequence[int] = (0,), progress: Any = None,
                    specs: Sequence[EpisodeSpec] | None = None) -> ProbeData:
    """Frames, prompts and labels of ``episodes`` episodes of ``task``.

    The rewritten command is computed once per episode, from its first frame, and kept for
    all of the episode's frames (the grounder writes one command per episode). Episodes the
    source has no command for (``truth:`` sources, see :func:`named_episodes`) are dropped
    and counted in :attr:`ProbeData.dropped`; pass ``specs`` already filtered by
    :func:`named_episodes` to skip rendering them.
    """
    import pandas as pd

    if isinstance(rewrite_source, str):
        rewrite_source = make_command_source(rewrite_source)
    specs = list(specs) if specs is not None else episode_specs(task, episodes, seed, split,
                                                                start)
    images, index = render_frames(specs, frame_steps, progress)
    first = np.stack([images[k] for k, (_, t) in enumerate(index)
                      if t == min(frame_steps)])
    rewritten = rewrite_commands(specs, first, rewrite_source)
    rows, keep = [], []
    for k, (i, t) in enumerate(index):
        s = specs[i]
        if rewritten[i] is None:
            continue
        keep.append(k)
        rows.append({"task": s.task, "seed": s.seed, "split": s.split, "start": s.start,
                     "frame": t, "group": s.seed, "instruction": s.instruction,
                     "rewritten": rewritten[i], "control_type": control_types([s])[0],
                     **{lab: label_of(s, lab) for lab in LABELS}})
    dropped = sum(c is None for c in rewritten)
    if not rows:
        raise ProbeDataError(f"the rewrite source named the target in none of the "
                             f"{len(specs)} episodes")
    return ProbeData(images=images[keep], meta=pd.DataFrame(rows), dropped=dropped)
