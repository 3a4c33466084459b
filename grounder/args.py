"""Shared run arguments: the argument groups every entry point composes, and its parser.

Each group is a dataclass whose fields carry ``metadata={"help": ...}``; an entry point's
``Config`` inherits the groups it needs and adds its own fields, and :func:`parse_config`
turns ``argv`` into that ``Config`` with :class:`transformers.HfArgumentParser` (every
``--help`` lists every flag with its default; ``--flag_name`` and ``--flag-name`` both
work). Input errors print ``prog: error: <one line>`` and exit 2, before any work.

- :class:`VLAArgs` — which frozen VLA: ``check_vla()`` validates, ``build_vla()`` loads it
  through the one registry loader (:func:`grounder.vla.base.load_vla`);
- :class:`EpisodeArgs` — which episodes, and in which words (``--phrasing``):
  ``episode_specs()`` decodes them;
- :class:`WorkerArgs` — how rollouts run;
- :class:`ThreadArgs` — torch's CPU threads (``set_threads()``);
- :class:`CameraArgs` — the VLA camera's side (``check_camera()``);
- :class:`SceneArgs` — one task's episodes (``scene_spec()``), for the entry points that
  look at one scene at a time; :func:`with_default` gives a group's field another default;
- :class:`SceneVLAArgs` — scene, VLA and threads together, for those that look inside the
  VLA on one scene (``check_scene_vla()``);
- :class:`MiniVLAsArgs` — several MiniVLA checkpoints side by side (``named_minivlas()``).

A list flag that repeats is :func:`repeated`; the ``benchmarks/`` scripts parse with
:func:`parse_benchmark` (headless matplotlib, torch's threads set).

Outputs are checked before any work: :func:`check_out_dir`, :func:`check_out_file`; numeric
minimums with :func:`check_minimums`; the values other modules own (task lists, MiniVLA
checkpoints, prior rules) with :func:`check_tasks`, :func:`check_minivla_checkpoint` and
:func:`check_prior_rules`, in one wording whichever entry point takes them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn, TypeVar

# The task registry and the phrasing splits are plain data (no simulator): their names
# are choices, and task lists resolve without loading anything.
from grounder.envs.phrasing import EVAL_PHRASINGS
from grounder.envs.tasks import SPLITS, STARTS, UnknownTaskError, resolve_tasks

C = TypeVar("C")


class ArgsError(ValueError):
    """Bad run arguments (one line; the CLI exits 2)."""


def arg(default: Any, help: str, **metadata: Any) -> Any:
    """A dataclass field with a default and its ``--help`` text."""
    if isinstance(default, (list, dict, set)):
        return field(default_factory=lambda: type(default)(default),
                     metadata={"help": help, **metadata})
    return field(default=default, metadata={"help": help, **metadata})


def repeated(help: str, metavar: str | None = None) -> Any:
    """A required list field whose flag repeats (each ``--flag VALUE`` adds to the list)."""
    metadata = {"help": help, "action": "extend"}
    if metavar is not None:
        metadata["metavar"] = metavar
    return field(metadata=metadata)


# ---- the groups --------------------------------------------------------------------------
@dataclass
class VLAArgs:
    """Which frozen VLA runs."""

    vla: str = arg("minivla", "frozen VLA backend: minivla (embedded default), openvla, "
                   "pi0, pi05 or remote (a grounder.vla.serve server)")
    checkpoint: str | None = arg(
        None, "weights: a folder or hub name; minivla: a shipped version by name "
        "(minivla, minivla-v1, minivla-v2, minivla-v3) or a folder; 'tiny' = a random-init "
        "tiny model of the backend's class (asked for by name only); remote: ws://host:port or host:port; "
        "default: the backend's own (minivla: the shipped weights)")
    device: str = arg("cpu", "torch device of the VLA (cpu, cuda, cuda:1)")

    def check_vla(self) -> None:
        """Validate the choice without loading anything heavy.

        Raises:
            ArgsError: one line.
        """
        from grounder.vla.base import available_backends

        if self.vla not in available_backends():
            raise ArgsError(f"unknown VLA backend {self.vla!r}; choose one of "
                            f"{', '.join(available_backends())}")
        ckpt = self.checkpoint
        if self.vla == "remote" or ckpt == "tiny":
            return
        if self.vla == "minivla":
            check_minivla_checkpoint(ckpt)
        elif ckpt is not None and ckpt.startswith((".", "/", "~")) and not Path(
                ckpt).expanduser().exists():
            raise ArgsError(f"no VLA checkpoint at {ckpt}")

    def build_vla(self, **kwargs: Any) -> Any:
        """The VLA (raises :class:`grounder.vla.base.VLAError` with one line)."""
        from grounder.vla.base import load_vla

        if self.device != "cpu":
            kwargs.setdefault("device", self.device)
        return load_vla(self.vla, self.checkpoint, **kwargs)


@dataclass
class EpisodeArgs:
    """Which episodes run."""

    tasks: str = arg("vl_think", "comma-separated tasks and/or groups (vl_think, rl4vla)")
    split: str = arg("test", "episode split: train or test (held out)")
    start: str = arg("auto", "auto (each task's default: grasped for VL-Think, pick for "
                     "RL4VLA), pick, grasped, or family=start pairs "
                     "(vl_think=pick,rl4vla=pick)")
    seeds: str = arg("0,1,2", "evaluation seeds; seed s uses episode seeds 10000*s + i")
    episodes: int = arg(64, "episodes per task per seed")
    phrasing: str = arg("suite", "instruction wording: suite (the benchmark's own) or "
                        "heldout (phrasings and synonyms never used in training, drawn "
                        "from each episode's seed; see grounder.envs.phrasing); the scenes "
                        "are the same", choices=EVAL_PHRASINGS)

    def task_names(self) -> tuple[str, ...]:
        """The tasks, groups expanded (raises :class:`ArgsError`)."""
        return check_tasks(self.tasks)

    def seed_list(self) -> list[int]:
        """The evaluation seeds (raises :class:`ArgsError`)."""
        try:
            seeds = [int(s) for s in str(self.seeds).split(",") if s.strip()]
        except ValueError:
            raise ArgsError(f"--seeds must be comma-separated integers, got {self.seeds!r}"
                            ) from None
        if not seeds or min(seeds) < 0:
            raise ArgsError("--seeds must be non-negative integers")
        return seeds

    def starts(self) -> dict[str, str]:
        """``{family: start}`` (raises :class:`ArgsError`)."""
        from grounder.envs.tasks import FAMILY_DEFAULT_START, STARTS

        out = dict(FAMILY_DEFAULT_START)
        text = (self.start or "auto").strip()
        if text == "auto":
            return out
        if text in STARTS:
            return dict.fromkeys(out, text)
        for part in text.split(","):
            fam, _, start = part.partition("=")
            if fam not in out or start not in STARTS:
                raise ArgsError(f"bad --start {text!r}; use auto, pick, grasped or "
                                "vl_think=START,rl4vla=START")
            out[fam] = start
        return out

    def check_episodes(self) -> None:
        """Validate every episode field (raises :class:`ArgsError`)."""
        from grounder.envs.tasks import SPLITS

        self.task_names()
        self.seed_list()
        self.starts()
        if self.episodes < 1:
            raise ArgsError("--episodes must be >= 1")
        if self.split not in SPLITS:
            raise ArgsError(f"unknown split {self.split!r}; choose {', '.join(SPLITS)}")
        if self.phrasing not in EVAL_PHRASINGS:
            raise ArgsError(f"unknown phrasing {self.phrasing!r}; choose "
                            f"{', '.join(EVAL_PHRASINGS)}")

    def episode_specs(self, task: str, seed: int) -> list[Any]:
        """The episodes of one task and evaluation seed (seeds ``10000*seed + i``), their
        instructions worded by ``phrasing``."""
        from grounder.envs import sample_spec, task_info
        from grounder.envs.phrasing import phrase_spec

        start = self.starts()[task_info(task).family]
        return [phrase_spec(sample_spec(task, 10_000 * seed + i, self.split, start),
                            self.phrasing)
                for i in range(self.episodes)]


@dataclass
class WorkerArgs:
    """How rollouts run."""

    workers: str = arg("2", "simulator workers: N processes, ray, ray:N, or inline")
    max_steps: int | None = arg(None, "cap on control steps per episode (default: the "
                                "task's limit)")

    def worker_backend(self) -> tuple[str, int]:
        """``(backend, n)`` of the rollout engine (raises :class:`ArgsError`)."""
        from grounder.rollout import parse_workers

        try:
            backend, n = parse_workers(self.workers)
        except ValueError as err:
            raise ArgsError(str(err)) from None
        if n < 1:
            raise ArgsError(f"--workers must be >= 1, got {self.workers!r}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ArgsError("--max_steps must be >= 1")
        return backend, n


@dataclass
class ThreadArgs:
    """How many CPU threads torch runs on."""

    threads: int = arg(1, "torch CPU threads")

    def set_threads(self) -> None:
        """``torch.set_num_threads(threads)`` (``check()`` bounds it first where it runs)."""
        import torch

        torch.set_num_threads(self.threads)


@dataclass
class CameraArgs:
    """The side of the VLA's camera (the simulator renders 16 to 2048 px)."""

    camera_size: int = arg(128, "VLA camera side in pixels (16 to 2048)")

    def check_camera(self) -> None:
        """Raises :class:`ArgsError` when ``camera_size`` is out of [16, 2048]."""
        if not 16 <= self.camera_size <= 2048:
            raise ArgsError(f"--camera-size must be in [16, 2048], got {self.camera_size}")


@dataclass
class MiniVLAsArgs:
    """Several MiniVLA checkpoints compared one after the other (the ``benchmarks/`` that
    set checkpoints side by side)."""

    checkpoints: str = arg("v2=minivla", "NAME=CHECKPOINT pairs (a shipped name or a folder), "
                           "comma-separated")

    def check(self) -> None:
        """Every checkpoint exists and is OpenVLA-format, checked before any work (raises
        :class:`ArgsError`, one line)."""
        for item in self.checkpoints.split(","):
            check_minivla_checkpoint(item.split("=", 1)[-1], "--checkpoints")

    def named_minivlas(self) -> Iterator[tuple[str, Any]]:
        """``(name, vla)`` per checkpoint, each loaded when reached
        (:func:`grounder.vla.minivla.load_named_minivlas`)."""
        from grounder.vla.minivla import load_named_minivlas

        return load_named_minivlas(self.checkpoints)


def with_default(group: type, name: str, default: Any) -> Any:
    """Field ``name`` of ``group`` (its help and choices) with another default, for an entry
    point whose config inherits the group but starts elsewhere::

        split: str = with_default(SceneArgs, "split", "train")
    """
    f = group.__dataclass_fields__[name]
    return arg(default, **dict(f.metadata))


@dataclass
class SceneArgs:
    """Which episodes of one task: seed ``seed`` (and the ones after it, for entry points
    that take several)."""

    task: str = arg("public_info", "suite task (a group name takes its first task)")
    seed: int = arg(0, "episode seed (the first one where several episodes run)")
    split: str = arg("test", "episode split: train or test (held out)", choices=SPLITS)
    start: str = arg("auto", "auto (the task's default: grasped for VL-Think, pick for "
                     "RL4VLA), pick or grasped", choices=("auto", *STARTS))

    def task_name(self) -> str:
        """The task (raises :class:`ArgsError` naming the known ones)."""
        from grounder.envs.tasks import UnknownTaskError, resolve_tasks

        try:
            return resolve_tasks(self.task)[0]
        except (UnknownTaskError, IndexError) as err:
            raise ArgsError(str(err) or f"no task in {self.task!r}") from None

    def start_name(self) -> str:
        """The episode start, ``auto`` resolved to the task's default."""
        from grounder.envs.tasks import task_info

        return task_info(self.task_name()).default_start if self.start == "auto" else self.start

    def check_scene(self) -> None:
        """Validate every scene field (raises :class:`ArgsError`)."""
        self.task_name()
        if self.seed < 0:
            raise ArgsError(f"--seed must be >= 0, got {self.seed}")
        if self.split not in SPLITS:
            raise ArgsError(f"unknown split {self.split!r}; choose {', '.join(SPLITS)}")
        if self.start not in ("auto", *STARTS):
            raise ArgsError(f"unknown start {self.start!r}; choose auto, {', '.join(STARTS)}")

    def scene_spec(self, offset: int = 0) -> Any:
        """The :class:`~grounder.envs.spec.EpisodeSpec` of episode seed ``seed + offset``."""
        from grounder.envs import sample_spec

        return sample_spec(self.task_name(), self.seed + offset, self.split, self.start_name())


@dataclass
class SceneVLAArgs(SceneArgs, VLAArgs, ThreadArgs):
    """One task's episodes (:class:`SceneArgs`) through one frozen VLA (:class:`VLAArgs`) on
    torch's CPU threads (:class:`ThreadArgs`): the groups of the entry points that look
    inside the VLA on one scene (probing, patching, erasure)."""

    def check(self) -> None:
        """Validate the scene, the VLA and ``--threads`` (entry points add their own fields'
        checks; raises :class:`ArgsError`)."""
        self.check_scene_vla()

    def start_run(self) -> float:
        """A run's first step: ``check()`` (raises :class:`ArgsError`), then torch's threads;
        returns ``time.perf_counter()`` between the two, where the run's timings start (a
        run may be called without the CLI, so it checks its config itself)."""
        self.check()
        t0 = time.perf_counter()
        self.set_threads()
        return t0

    def check_scene_vla(self, *bounds: tuple[str, float, float]) -> None:
        """Validate the scene, then the VLA, then each ``(flag, value, low)`` of ``bounds``
        and ``--threads >= 1`` (:func:`check_minimums`; raises :class:`ArgsError`)."""
        self.check_scene()
        self.check_vla()
        check_minimums(*bounds, ("--threads", self.threads, 1))


# ---- numbers -----------------------------------------------------------------------------
def check_minimums(*bounds: tuple[str, float, float]) -> None:
    """Check each ``(flag, value, low)``: ``value >= low``.

    Raises:
        ArgsError: one line, ``{flag} must be >= {low}, got {value}``, for the first
            value below its minimum.
    """
    for flag, value, low in bounds:
        if value < low:
            raise ArgsError(f"{flag} must be >= {low}, got {value}")


# ---- values other modules own ------------------------------------------------------------
# Each entry point reports bad input through its own one-line error class (ArgsError or a
# subclass, or one of its own); these checks take that class as ``error`` so that the same
# mistake reads the same in every entry point, and the owner's traceback is not chained on.
@contextlib.contextmanager
def _reraised(caught: type[BaseException], error: type[Exception], flag: str = ""
              ) -> Iterator[None]:
    """Turn ``caught`` raised in the block into ``error`` with its one line (after
    ``{flag}: `` when a flag is given)."""
    try:
        yield
    except caught as err:
        raise error(f"{flag}: {err}" if flag else str(err)) from None


def check_tasks(tasks: str, flag: str = "", error: type[Exception] = ArgsError
                ) -> tuple[str, ...]:
    """Comma-separated tasks and groups, expanded in order
    (:func:`grounder.envs.tasks.resolve_tasks`).

    Raises:
        error: one line naming the known tasks.
    """
    with _reraised(UnknownTaskError, error, flag):
        return resolve_tasks(tasks)


def check_minivla_checkpoint(checkpoint: str | None, flag: str = "",
                             error: type[Exception] = ArgsError) -> Path:
    """The folder of a MiniVLA checkpoint (a shipped version by name, or a folder; None: the
    shipped weights), checked without loading it
    (:func:`grounder.vla.minivla.resolve_checkpoint`).

    Raises:
        error: one line naming what is missing.
    """
    from grounder.vla.base import VLAError
    from grounder.vla.minivla import resolve_checkpoint

    with _reraised(VLAError, error, flag):
        return resolve_checkpoint(checkpoint)


def check_prior_rules(name: str | None, error: type[Exception] = ArgsError) -> str:
    """The text of the prior rules ``name`` (:func:`grounder.policy.prompts.load_prior_rules`:
    a shipped name, a file, or None / ``none``).

    Raises:
        error: one line, an unknown name or a missing file.
    """
    from grounder.policy.prompts import UnknownPromptError, load_prior_rules

    with _reraised(UnknownPromptError, error):
        return load_prior_rules(name)


# ---- output folders ----------------------------------------------------------------------
def check_out_dir(path: str | Path, flag: str = "--out") -> Path:
    """A folder the run can write into, checked before any work: it may exist (as a
    folder) or be creatable; a file in its place or an unwritable parent is an error.

    Raises:
        ArgsError: one line.
    """
    import os

    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ArgsError(f"{flag} {path} is a file, not a folder")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ArgsError(f"{flag} {path} cannot be written ({parent} is not a writable folder)")
    return out


def check_out_file(path: str | Path, flag: str = "--out") -> Path:
    """A file the run can write, checked before any work: not a folder, and its folder
    may exist or be creatable (:func:`check_out_dir`).

    Raises:
        ArgsError: one line.
    """
    out = Path(path)
    if out.is_dir():
        raise ArgsError(f"{flag} {path} is a folder, not a file")
    check_out_dir(out.parent, flag)
    return out


# ---- the parser --------------------------------------------------------------------------
def exit_with_error(prog: str, message: str) -> NoReturn:
    """Print ``prog: error: <first line of message>`` alone and exit 2 (argparse's code)."""
    sys.stderr.write(f"{prog}: error: {str(message).splitlines()[0] if message else ''}\n")
    sys.exit(2)


def _parser_class(base: type | None = None) -> type:
    from transformers import HfArgumentParser

    class OneLineErrorParser(base or HfArgumentParser):
        """``prog: error: <message>`` alone (no usage block), exit 2; a field whose
        metadata has ``positional=True`` is a positional argument (its other metadata,
        e.g. ``nargs``, passed to ``add_argument``)."""

        def error(self, message: str) -> NoReturn:
            exit_with_error(self.prog, message)

        @staticmethod
        def _parse_dataclass_field(parser: Any, field: dataclasses.Field) -> None:
            if field.metadata.get("positional"):
                parser.add_argument(field.name, **{k: v for k, v in field.metadata.items()
                                                   if k != "positional"})
            else:
                (base or HfArgumentParser)._parse_dataclass_field(parser, field)

    return OneLineErrorParser


def build_parser(config_cls: type, prog: str, description: str | None = None,
                 base: type | None = None) -> Any:
    """The ``HfArgumentParser`` of ``config_cls`` (one dataclass: its groups are bases).

    ``base``: a subclass of ``HfArgumentParser`` to build on instead (``grounder.train``
    passes TRL's ``TrlParser`` for its ``--config`` YAML files); the errors, the defaults in
    ``--help`` and the ``--flag-name`` spellings are the same."""
    import argparse

    parser = _parser_class(base)(config_cls, prog=prog, description=description,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    for action in parser._actions:
        # HfArgumentParser sets ArgumentDefaultsHelpFormatter per action's help only when
        # the formatter is its own; add the defaults to each help text ourselves.
        if action.help and action.help != argparse.SUPPRESS and action.dest != "help" \
                and not action.required and "(default" not in action.help:
            action.help = f"{action.help} (default: {action.default})"
        # --flag-name beside --flag_name (and --no-flag beside --no_flag) where the
        # installed HfArgumentParser does not add it (older transformers, e.g. 4.40 of the
        # pinned OpenVLA environment that runs grounder.vla.serve)
        for option in list(action.option_strings):
            hyphen = "--" + option[2:].replace("_", "-")
            if option.startswith("--") and hyphen not in parser._option_string_actions:
                action.option_strings.append(hyphen)
                parser._option_string_actions[hyphen] = action
    return parser


def parse_config(config_cls: type[C], argv: Sequence[str] | None, prog: str,
                 description: str | None = None) -> C:
    """``argv`` -> a checked ``config_cls`` instance; bad input exits 2 with one line.

    The config's ``check()`` (when it has one) runs here, before any work, and may raise
    :class:`ArgsError`.
    """
    parser = build_parser(config_cls, prog, description)
    try:
        cfg, remaining = parser.parse_args_into_dataclasses(
            args=list(sys.argv[1:] if argv is None else argv), return_remaining_strings=True)
    except ValueError as err:  # HfArgumentParser's own checks
        parser.error(str(err).splitlines()[0])
    if remaining:
        parser.error(f"unrecognized arguments: {' '.join(remaining)}")
    check = getattr(cfg, "check", None)
    if check is not None:
        try:
            check()
        except ArgsError as err:
            parser.error(str(err))
    return cfg


def parse_benchmark(config_cls: type[C], argv: Sequence[str] | None, prog: str,
                    description: str | None = None, threads: int | None = 1) -> C:
    """:func:`parse_config`, then what every ``benchmarks/`` script runs under: matplotlib
    without a display (``Agg``) and torch on ``threads`` CPU threads (the machine is shared
    with other runs; ``None`` leaves torch as it is)."""
    cfg = parse_config(config_cls, argv, prog, description)
    import matplotlib

    matplotlib.use("Agg")
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    return cfg


def parse_resolved(config_cls: type[C], argv: Sequence[str] | None, prog: str,
                   description: str | None, resolve: Any,
                   errors: tuple[type[BaseException], ...] = (ArgsError,)) -> tuple[C, Any]:
    """:func:`parse_config`, then ``resolve(cfg)``: the checks that read more than the
    config (tasks, files, models) and return what they resolved. A ``resolve`` error of
    one of ``errors`` exits 2 with one line, before any work. Returns
    ``(cfg, resolve(cfg))``."""
    cfg = parse_config(config_cls, argv, prog, description)
    try:
        return cfg, resolve(cfg)
    except errors as err:
        exit_with_error(prog, str(err))


def group_values(cfg: Any, *groups: type) -> dict[str, Any]:
    """``cfg``'s values of the fields the ``groups`` declare, as keyword arguments of another
    config that composes the same groups (an entry point that runs another one's
    ``Config`` passes its groups through whole)."""
    return {f.name: getattr(cfg, f.name) for group in groups
            for f in dataclasses.fields(group)}


def config_dict(cfg: Any) -> dict[str, Any]:
    """A config as a JSON-ready dict (for run records)."""
    return dataclasses.asdict(cfg)


def cli_main(config_cls: type[C], run: Any, argv: Sequence[str] | None, prog: str,
             description: str | None, errors: tuple[type[BaseException], ...] = (),
             report: Any = None) -> int:
    """The whole ``main(argv)`` of an entry point: parse and check ``argv`` into
    ``config_cls`` (bad input exits 2 with one line, before any work), ``run(cfg)``, turn
    the run's own input errors (``errors``) into one line and exit code 2, then
    ``report(cfg, result)`` (what the entry point prints). Returns 0."""
    cfg = parse_config(config_cls, argv, prog, description)
    try:
        result = run(cfg)
    except errors as err:
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        sys.stderr.write(f"{prog}: error: {message}\n")
        return 2
    if report is not None:
        report(cfg, result)
    return 0

