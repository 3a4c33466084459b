"""Rollouts: a frozen VLA executes episodes, each under one fixed command.

Two layers share one step loop (:class:`EpisodeStepper`):

- :func:`run_episode` — one env, one episode, in the calling process (the MiniVLA
  evaluation, probing, quick checks).
- :class:`RolloutEngine` — episode specs + commands in, :class:`RolloutResult` out, for
  the trainer and the evaluator. Simulator workers (processes, Ray actors, or inline)
  hold one env each and step in lockstep: every round each active worker returns its
  observation, the engine makes **one** batched ``vla.act`` over all of them and sends
  the actions back. Identical (episode, command, VLA, sampling seed) pairs run once
  (an in-memory cache, primed from the JSONL log); every simulated rollout is appended
  to that log and flushed; a crashed worker is restarted and its episode rerun (counted
  in ``stats.restarts``, never as a failure of the command).

Example::

    from grounder.rollout import RolloutConfig, RolloutEngine
    with RolloutEngine(vla, RolloutConfig(workers=2, log_path="runs/x/rollouts.jsonl")) as eng:
        results = eng.run(specs, commands)
    print(eng.stats.hits, eng.stats.misses, eng.stats.restarts)
"""

from __future__ import annotations

import hashlib
import importlib
import json
import multiprocessing as mp
import os
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from multiprocessing.connection import wait as mp_wait
from pathlib import Path
from typing import Any

import numpy as np

from grounder.envs.spec import EpisodeSpec


@dataclass
class RolloutResult:
    """Outcome of one episode under one command (the one result type every analysis reads).

    Attributes:
        spec: the episode.
        command: the command the VLA saw for the whole episode.
        vla: backend description (name, checkpoint).
        sampling_seed: seed of the VLA's action sampling (None = greedy).
        success: final-step success; ``success_any``: at any step.
        grasped_any / consecutive_grasp: grasp flags accumulated over the episode.
        on_wrong_target_any / grasped_wrong_object: failure evidence for taxonomies.
        steps: control steps executed.
        frames: optional camera frames (T, H, W, 3) uint8.
    """

    spec: EpisodeSpec
    command: str
    vla: dict
    sampling_seed: int | None
    success: bool
    success_any: bool
    grasped_any: bool
    consecutive_grasp: bool
    on_wrong_target_any: bool
    grasped_wrong_object: bool
    steps: int
    frames: np.ndarray | None = field(default=None, repr=False)

    def to_record(self) -> dict[str, Any]:
        """A JSON-ready dict (frames dropped) for JSONL logs."""
        out = asdict(self)
        out.pop("frames")
        out["spec"] = self.spec.to_dict()
        return out

    @classmethod
    def from_record(cls, record: dict[str, Any]) -> RolloutResult:
        """Rebuild a result from :meth:`to_record` output (extra log keys are ignored)."""
        names = {f for f in cls.__dataclass_fields__ if f not in ("frames", "spec")}
        return cls(spec=EpisodeSpec.from_dict(record["spec"]),
                   **{k: record[k] for k in names})


# Why an episode failed, read from the result's flags: the failure-derived prior's recipe,
# the language baselines' feedback and the diagnostics' failure taxonomy all classify with
# this one function.
FAILURE_MODES = ("wrong_target", "wrong_object", "grasp_failed", "timed_out")


def failure_mode(result: Any) -> str | None:
    """None on success, else one of :data:`FAILURE_MODES` (from the rollout's flags):
    ``wrong_target`` (the source touched a non-target board / plate), ``wrong_object`` (a
    distractor was grasped), ``grasp_failed`` (the source was never grasped), ``timed_out``
    (held but never placed). ``result`` is a :class:`RolloutResult` or anything with its
    ``success`` / ``on_wrong_target_any`` / ``grasped_wrong_object`` / ``grasped_any``."""
    if result.success:
        return None
    if result.on_wrong_target_any:
        return "wrong_target"
    if result.grasped_wrong_object:
        return "wrong_object"
    if not result.grasped_any:
        return "grasp_failed"
    return "timed_out"


# ---- the shared step loop ----------------------------------------------------------------
class EpisodeStepper:
    """One episode as a state machine: ``reset() -> image``, then ``apply(actions)``
    until ``done``; :meth:`result` gives the :class:`RolloutResult`.

    The same object drives :func:`run_episode` (in process) and the engine's workers
    (actions arrive over a pipe), so the two paths cannot drift apart.
    """

    def __init__(self, env: Any, spec: EpisodeSpec, command: str, *,
                 sampling_seed: int | None = None, record_frames: bool = False,
                 max_steps: int | None = None) -> None:
        self.env, self.spec, self.command = env, spec, command
        self.sampling_seed = sampling_seed
        self.record_frames = record_frames
        self.max_steps = max_steps
        self.steps = 0
        self.calls = 0
        self.done = False
        self._frames: list[np.ndarray] = []
        self._obs: Any = None
        self._info: dict = {}
        self._limit = 0

    @staticmethod
    def _image(obs: Any) -> np.ndarray:
        from grounder.envs.scene import CAMERA_NAME

        rgb = obs["sensor_data"][CAMERA_NAME]["rgb"]
        return np.asarray(rgb.cpu().numpy() if hasattr(rgb, "cpu") else rgb)

    def state(self) -> np.ndarray | None:
        """The robot state of the latest observation (1, state_dim) float32
        (:func:`grounder.envs.proprio.robot_state`), for VLAs that read it; None for an
        env whose observations carry none."""
        from grounder.envs.proprio import robot_state

        try:
            return robot_state(self._obs)[None]
        except (KeyError, TypeError):
            return None

    def reset(self) -> np.ndarray:
        """Reset the env to the spec; returns the first image (1, H, W, 3) uint8."""
        from grounder.envs.scene import episode_limit

        self._obs, self._info = self.env.reset(options={"spec": self.spec})
        self._limit = self.max_steps or episode_limit(self.env, self.spec.start)
        self.done = self._limit <= 0
        return self._image(self._obs)

    def call_seed(self) -> int | None:
        """Seed of the next VLA call (distinct per call, reproducible per episode)."""
        if self.sampling_seed is None:
            return None
        return self.sampling_seed * 100_003 + self.calls

    def apply(self, actions: np.ndarray) -> np.ndarray | None:
        """Execute one VLA output (an action (7,) or a chunk (K, 7), open loop).

        Returns the next image, or None when the episode is over.
        """
        self.calls += 1
        chunk = np.asarray(actions, np.float32)
        chunk = chunk[None] if chunk.ndim == 1 else chunk
        truncated = False
        for action in chunk:
            if self.record_frames:
                self._frames.append(self._image(self._obs)[0])
            self._obs, _, _, trunc, self._info = self.env.step(action)
            self.steps += 1
            truncated = bool(np.asarray(trunc).reshape(-1)[0])
            if truncated or self.steps >= self._limit:
                break
        self.done = truncated or self.steps >= self._limit
        return None if self.done else self._image(self._obs)

    def result(self, vla: dict | None = None) -> RolloutResult:
        """The episode's outcome (call once ``done``)."""
        def flag(key: str) -> bool:
            return bool(np.asarray(self._info[key]).reshape(-1)[0])

        return RolloutResult(
            spec=self.spec, command=self.command, vla=dict(vla or {}),
            sampling_seed=self.sampling_seed, success=flag("success"),
            success_any=flag("success_any"), grasped_any=flag("grasped_any"),
            consecutive_grasp=flag("consecutive_grasp"),
            on_wrong_target_any=flag("on_wrong_target_any"),
            grasped_wrong_object=flag("grasped_wrong_object"), steps=self.steps,
            frames=np.stack(self._frames) if self.record_frames and self._frames else None,
        )


def run_episode(env: Any, vla: Any, spec: EpisodeSpec, command: str, *,
                temperature: float = 0.0, sampling_seed: int | None = None,
                record_frames: bool = False, max_steps: int | None = None) -> RolloutResult:
    """Run ``vla`` on ``spec`` with ``command`` fixed for the whole episode.

    ``env`` is a suite env (:func:`grounder.envs.make_env`) of ``spec.task``; action
    chunks (pi0) are executed open-loop chunk by chunk.
    """
    ep = EpisodeStepper(env, spec, command, sampling_seed=sampling_seed,
                        record_frames=record_frames, max_steps=max_steps)
    image = ep.reset()
    reads_states = getattr(vla, "reads_states", False)
    while not ep.done:
        state = ep.state() if reads_states else None
        if reads_states and state is None:
            raise RolloutError(NO_STATE)
        actions = vla.act(image, [command], states=state, temperature=temperature,
                          seed=ep.call_seed())
        image = ep.apply(actions[0])
    return ep.result(vla.describe())


# ---- JSONL log ---------------------------------------------------------------------------
class RolloutLog:
    """Append-only JSONL log of rollout records, flushed after every record.

    Reading skips a truncated (or otherwise unparsable) line — a crash mid-write leaves
    at most one, the last.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = None

    def append(self, record: dict[str, Any]) -> None:
        """Write one record as one line and flush it to the OS."""
        if self._fh is None:
            # A previous crash may have left a last line without its newline; start a
            # fresh line so the new record stays parsable.
            needs_nl = self.path.exists() and self.path.stat().st_size > 0 and (
                self.path.read_bytes()[-1:] != b"\n")
            self._fh = self.path.open("a", encoding="utf-8")
            if needs_nl:
                self._fh.write("\n")
        self._fh.write(json.dumps(record, sort_keys=True) + "\n")
        self._fh.flush()

    def close(self) -> None:
        """Close the file handle (appending reopens it)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    @staticmethod
    def read(path: str | Path) -> list[dict[str, Any]]:
        """All parsable records of a log, plain or ``.gz`` (missing file -> [])."""
        path = Path(path)
        if not path.exists():
            return []
        from grounder.results import open_text

        out = []
        with open_text(path) as fh:
            for line in fh:
                line = line.strip()
                if not line:
                    continue
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue  # truncated tail of a crashed write
                if isinstance(rec, dict):
                    out.append(rec)
        return out


# ---- workers -----------------------------------------------------------------------------
def _import_callable(path: str) -> Callable[..., Any]:
    module, _, attr = path.partition(":")
    return getattr(importlib.import_module(module), attr)


class SimWorker:
    """Holds one env (rebuilt when the task/split/start changes) and steps one episode.

    Messages (tuples): ``("reset", spec, command, sampling_seed)`` -> ``("obs", image,
    state)``; ``("act", actions)`` -> ``("obs", image, state)`` or ``("done", result)``;
    ``("frame", spec)`` -> ``("frame", image)``; ``("pid",)`` -> ``("pid", pid)``.
    """

    def __init__(self, env_factory: str, env_kwargs: dict[str, Any], record_frames: bool,
                 max_steps: int | None, threads: int = 1) -> None:
        import torch

        torch.set_num_threads(threads)  # one core per simulator (CPU etiquette)
        self.factory = _import_callable(env_factory)
        self.env_kwargs = env_kwargs
        self.record_frames = record_frames
        self.max_steps = max_steps
        self.env: Any = None
        self.key: tuple | None = None
        self.episode: EpisodeStepper | None = None

    def _env_for(self, spec: EpisodeSpec) -> Any:
        key = (spec.task, spec.split, spec.start)
        if key != self.key:
            if self.env is not None:
                self.env.close()
            self.env = self.factory(spec.task, split=spec.split, start=spec.start,
                                    **self.env_kwargs)
            self.key = key
        return self.env

    def handle(self, msg: tuple) -> tuple:
        """Serve one message (see the class docstring)."""
        kind = msg[0]
        if kind == "reset":
            _, spec, command, seed = msg
            self.episode = EpisodeStepper(self._env_for(spec), spec, command,
                                          sampling_seed=seed, record_frames=self.record_frames,
                                          max_steps=self.max_steps)
            image = self.episode.reset()
            return (("obs", image, self.episode.state()) if not self.episode.done
                    else ("done", self.episode.result()))
        if kind == "act":
            assert self.episode is not None, "act before reset"
            image = self.episode.apply(msg[1])
            return (("obs", image, self.episode.state()) if image is not None
                    else ("done", self.episode.result()))
        if kind == "frame":
            spec = msg[1]
            return ("frame", EpisodeStepper(self._env_for(spec), spec, "").reset())
        if kind == "pid":
            return ("pid", os.getpid())
        raise ValueError(f"unknown worker message {kind!r}")

    def close(self) -> None:
        """Close the env."""
        if self.env is not None:
            self.env.close()
            self.env = None


def _process_main(conn: Any, args: tuple) -> None:
    worker = SimWorker(*args)
    try:
        while True:
            msg = conn.recv()
            if msg[0] == "close":
                break
            conn.send(worker.handle(msg))
    except (EOFError, ConnectionError, KeyboardInterrupt):
        # the parent went away (closed, killed or interrupted): nothing left to serve,
        # and a traceback per worker would only bury the parent's own message
        pass
    finally:
        worker.close()


class _Crashed:
    """Marker reply: the worker died (or raised) while serving the message."""

    def __init__(self, why: str) -> None:
        self.why = why


class _Pool:
    """A fixed number of worker slots; ``send`` then ``gather`` replies."""

    n: int

    def send(self, i: int, msg: tuple) -> None: ...
    def gather(self, ids: Sequence[int]) -> dict[int, Any]: ...
    def restart(self, i: int) -> None: ...
    def pid(self, i: int) -> int: ...
    def close(self) -> None: ...


class _InlinePool(_Pool):
    """Workers in this process (no isolation; for debugging and single-core runs)."""

    def __init__(self, n: int, args: tuple) -> None:
        self.n, self.args = n, args
        self.workers = [SimWorker(*args) for _ in range(n)]
        self.replies: dict[int, Any] = {}

    def send(self, i: int, msg: tuple) -> None:
        try:
            self.replies[i] = self.workers[i].handle(msg)
        except Exception as err:  # noqa: BLE001 — a worker failure, handled as a crash
            self.replies[i] = _Crashed(repr(err))

    def gather(self, ids: Sequence[int]) -> dict[int, Any]:
        return {i: self.replies.pop(i) for i in ids}

    def restart(self, i: int) -> None:
        self.workers[i].close()
        self.workers[i] = SimWorker(*self.args)

    def pid(self, i: int) -> int:
        return os.getpid()

    def close(self) -> None:
        for w in self.workers:
            w.close()


class _ProcessPool(_Pool):
    """One spawned process per worker, talking over a pipe."""

    def __init__(self, n: int, args: tuple) -> None:
        self.n, self.args = n, args
        # spawn, not fork: the parent holds torch threads and a VLA; forking them is unsafe.
        self.ctx = mp.get_context("spawn")
        self.procs: list[Any] = [None] * n
        self.conns: list[Any] = [None] * n
        for i in range(n):
            self._start(i)

    def _start(self, i: int) -> None:
        parent, child = self.ctx.Pipe()
        proc = self.ctx.Process(target=_process_main, args=(child, self.args), daemon=True)
        proc.start()
        child.close()
        self.procs[i], self.conns[i] = proc, parent

    def send(self, i: int, msg: tuple) -> None:
        try:
            self.conns[i].send(msg)
        except (BrokenPipeError, OSError):
            pass  # the gather sees the dead process

    def gather(self, ids: Sequence[int]) -> dict[int, Any]:
        out: dict[int, Any] = {}
        pending = set(ids)
        while pending:
            by_handle = {}
            for i in pending:
                by_handle[self.conns[i]] = i
                by_handle[self.procs[i].sentinel] = i
            ready = mp_wait(list(by_handle))
            for h in ready:
                i = by_handle[h]
                if i not in pending:
                    continue
                conn = self.conns[i]
                if conn.poll():
                    try:
                        out[i] = conn.recv()
                    except (EOFError, OSError) as err:
                        out[i] = _Crashed(repr(err))
                elif not self.procs[i].is_alive():
                    out[i] = _Crashed(f"worker exited with code {self.procs[i].exitcode}")
                else:
                    continue
                pending.discard(i)
        return out

    def restart(self, i: int) -> None:
        proc = self.procs[i]
        if proc.is_alive():
            proc.kill()
        proc.join(timeout=10)
        self.conns[i].close()
        self._start(i)

    def pid(self, i: int) -> int:
        return int(self.procs[i].pid)

    def close(self) -> None:
        for i in range(self.n):
            try:
                self.conns[i].send(("close",))
            except (BrokenPipeError, OSError):
                pass
        for proc in self.procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.kill()


class _RayPool(_Pool):
    """One Ray actor per worker (a local cluster by default; ``ray_address`` for more)."""

    def __init__(self, n: int, args: tuple, address: str | None, num_cpus: int | None,
                 cpus_per_worker: float) -> None:
        import sys

        import ray

        if not ray.is_initialized():
            # Local actors do not inherit this process's sys.path; pass it on so env
            # factories importable here (tests, scripts) import there too.
            runtime_env = {"env_vars": {"PYTHONPATH": os.pathsep.join(
                p for p in sys.path if p and os.path.isdir(p))}}
            ray.init(address=address, num_cpus=None if address else (num_cpus or n),
                     include_dashboard=False, log_to_driver=False,
                     ignore_reinit_error=True, runtime_env=runtime_env)
        self.ray = ray
        self.cls = ray.remote(num_cpus=cpus_per_worker, max_restarts=0)(SimWorker)
        self.n, self.args = n, args
        self.actors = [self.cls.remote(*args) for _ in range(n)]
        self.refs: dict[int, Any] = {}

    def send(self, i: int, msg: tuple) -> None:
        self.refs[i] = self.actors[i].handle.remote(msg)

    def gather(self, ids: Sequence[int]) -> dict[int, Any]:
        out: dict[int, Any] = {}
        for i in ids:
            try:
                out[i] = self.ray.get(self.refs.pop(i))
            except (self.ray.exceptions.RayActorError, self.ray.exceptions.RayTaskError) as err:
                out[i] = _Crashed(type(err).__name__)
        return out

    def restart(self, i: int) -> None:
        try:
            self.ray.kill(self.actors[i])
        except Exception:  # noqa: BLE001 — already dead is fine
            pass
        self.actors[i] = self.cls.remote(*self.args)

    def pid(self, i: int) -> int:
        return int(self.ray.get(self.actors[i].handle.remote(("pid",)))[1])

    def close(self) -> None:
        for a in self.actors:
            try:
                self.ray.kill(a)
            except Exception:  # noqa: BLE001
                pass


# ---- the engine --------------------------------------------------------------------------
NO_STATE = ("the VLA reads robot states but the env's observations carry none "
            "(obs['extra']['tcp_pose'], obs['agent']['qpos'])")


class RolloutError(RuntimeError):
    """An episode could not be completed (its worker kept crashing)."""


@dataclass
class RolloutConfig:
    """Configuration of :class:`RolloutEngine`.

    Attributes:
        workers: number of simulator workers (one env each; 2 on a 2-core machine).
        backend: ``process`` (spawned processes), ``ray`` (Ray actors, local cluster
            unless ``ray_address``) or ``inline`` (in this process, no crash isolation).
        temperature: VLA sampling temperature (0 = greedy).
        max_steps: per-episode step cap (default: the task's limit).
        camera_size: side of the VLA camera image.
        env_factory: ``module:callable`` building an env as ``make_env(task, split=,
            start=, camera_size=)`` — importable in the workers.
        log_path: JSONL log every simulated rollout is appended to (None = no log).
        cache: reuse results of identical (episode, command, VLA, sampling seed) pairs.
        prime_cache_from_log: load the results already in ``log_path`` into the cache.
        record_frames: keep every frame in the results (memory heavy; not logged).
        max_restarts: crashes tolerated per episode before :class:`RolloutError`.
        per_row_sampling: with ``temperature > 0``, call the VLA once per episode with
            that episode's own seed, so sampled results do not depend on which episodes
            share a batch (greedy calls are always batched).
        worker_threads: torch threads per worker.
        ray_address: an existing Ray cluster to join.
        ray_num_cpus: CPUs of the local Ray cluster (default: ``workers``).
        ray_cpus_per_worker: CPUs each actor reserves.
        progress: show a tqdm bar over finished episodes.
    """

    workers: int = 2
    backend: str = "process"
    temperature: float = 0.0
    max_steps: int | None = None
    camera_size: int = 128
    env_factory: str = "grounder.envs:make_env"
    log_path: str | None = None
    cache: bool = True
    prime_cache_from_log: bool = True
    record_frames: bool = False
    max_restarts: int = 3
    per_row_sampling: bool = True
    worker_threads: int = 1
    ray_address: str | None = None
    ray_num_cpus: int | None = None
    ray_cpus_per_worker: float = 1.0
    progress: bool = False

    def __post_init__(self) -> None:
        if self.backend not in ("process", "ray", "inline"):
            raise ValueError(f"unknown rollout backend {self.backend!r}; choose process, ray "
                             "or inline")
        if self.workers < 1:
            raise ValueError("workers must be >= 1")


def parse_workers(text: str) -> tuple[str, int]:
    """CLI ``--workers``: ``N`` (processes), ``ray`` or ``ray:N``, ``inline`` -> (backend, n)."""
    text = str(text).strip().lower()
    backend, _, num = text.partition(":")
    if backend.isdigit():
        return "process", int(backend)
    if backend in ("ray", "inline", "process"):
        return backend, int(num) if num else 2
    raise ValueError(f"--workers must be N, ray, ray:N or inline, got {text!r}")


@dataclass
class EngineStats:
    """Counters of a :class:`RolloutEngine` (cumulative over its ``run`` calls)."""

    requested: int = 0
    hits: int = 0
    misses: int = 0
    restarts: int = 0
    steps: int = 0
    rounds: int = 0
    vla_calls: int = 0
    vla_rows: int = 0
    vla_seconds: float = 0.0
    wall_seconds: float = 0.0

    @property
    def hit_rate(self) -> float:
        """Cache hits / requested rollouts."""
        return self.hits / self.requested if self.requested else 0.0

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready dict including ``hit_rate``."""
        return {**asdict(self), "hit_rate": self.hit_rate}


@dataclass
class _Job:
    index: int
    key: str
    spec: EpisodeSpec
    command: str
    seed: int | None
    crashes: int = 0


class RolloutEngine:
    """Batched, cached, pooled rollouts of one frozen VLA (see the module docstring).

    Args:
        vla: a :class:`grounder.vla.base.VLA` (lives in this process; workers only
            simulate).
        config: a :class:`RolloutConfig`.
    """

    def __init__(self, vla: Any, config: RolloutConfig | None = None) -> None:
        self.vla = vla
        self.config = config or RolloutConfig()
        self.stats = EngineStats()
        self._vla_desc = vla.describe()
        self._vla_key = json.dumps(self._vla_desc, sort_keys=True, default=str)
        self._cache: dict[str, RolloutResult] = {}
        self._log = RolloutLog(self.config.log_path) if self.config.log_path else None
        if self._log and self.config.cache and self.config.prime_cache_from_log:
            for rec in RolloutLog.read(self._log.path):
                if "key" in rec:
                    try:
                        self._cache[rec["key"]] = RolloutResult.from_record(rec)
                    except (KeyError, TypeError):
                        continue  # a record of an older format
        self._pool: _Pool | None = None

    # ---- lifecycle -----------------------------------------------------------------------
    def _ensure_pool(self) -> _Pool:
        if self._pool is None:
            c = self.config
            args = (c.env_factory, {"camera_size": c.camera_size}, c.record_frames,
                    c.max_steps, c.worker_threads)
            if c.backend == "process":
                self._pool = _ProcessPool(c.workers, args)
            elif c.backend == "ray":
                self._pool = _RayPool(c.workers, args, c.ray_address, c.ray_num_cpus,
                                      c.ray_cpus_per_worker)
            else:
                self._pool = _InlinePool(c.workers, args)
        return self._pool

    def close(self) -> None:
        """Stop the workers and close the log."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None
        if self._log is not None:
            self._log.close()

    def __enter__(self) -> RolloutEngine:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def worker_pids(self) -> list[int]:
        """Process ids of the workers (starts them if needed)."""
        pool = self._ensure_pool()
        return [pool.pid(i) for i in range(pool.n)]

    # ---- keys ----------------------------------------------------------------------------
    def cache_key(self, spec: EpisodeSpec, command: str, sampling_seed: int | None) -> str:
        """Identity of a rollout: episode fingerprint, command, VLA, seed, sampling setup."""
        c = self.config
        blob = json.dumps([spec.fingerprint(), command, self._vla_key, sampling_seed,
                           c.temperature if sampling_seed is not None else 0.0, c.max_steps,
                           c.camera_size], default=str)
        return hashlib.sha1(blob.encode()).hexdigest()[:20]

    # ---- public API ----------------------------------------------------------------------
    def run(self, specs: Sequence[EpisodeSpec], commands: Sequence[str],
            sampling_seeds: Sequence[int | None] | int | None = None, *,
            on_round: Callable[[RolloutEngine, int], None] | None = None
            ) -> list[RolloutResult]:
        """Roll out ``specs[i]`` under ``commands[i]``; results in input order.

        ``sampling_seeds``: one per episode, one for all, or None (greedy unless the
        config's temperature is > 0, in which case None still samples unseeded).
        ``on_round(engine, round)`` is called after each lockstep round (tests use it to
        kill a worker mid-episode).
        """
        if len(specs) != len(commands):
            raise ValueError(f"{len(specs)} specs but {len(commands)} commands")
        if sampling_seeds is None or isinstance(sampling_seeds, (int, np.integer)):
            seeds: list[int | None] = [sampling_seeds] * len(specs)  # type: ignore[list-item]
        else:
            seeds = list(sampling_seeds)
            if len(seeds) != len(specs):
                raise ValueError(f"{len(specs)} specs but {len(seeds)} sampling seeds")
        t0 = time.perf_counter()
        self.stats.requested += len(specs)
        results: list[RolloutResult | None] = [None] * len(specs)
        todo: dict[str, _Job] = {}
        copies: list[tuple[int, str]] = []
        for i, (spec, command, seed) in enumerate(zip(specs, commands, seeds)):
            key = self.cache_key(spec, command, seed)
            cached = self._cache.get(key) if self.config.cache else None
            if cached is not None and (cached.frames is not None or not self.config.record_frames):
                self.stats.hits += 1
                results[i] = replace(cached, spec=spec, command=command)
            elif self.config.cache and key in todo:
                self.stats.hits += 1  # a duplicate inside this call: simulated once
                copies.append((i, key))
            else:
                self.stats.misses += 1
                # Without the cache, duplicates are simulated separately (own slot each).
                slot = key if self.config.cache else f"{key}#{i}"
                todo[slot] = _Job(i, key, spec, command, None if seed is None else int(seed))
        if todo:
            for job, res in self._simulate(list(todo.values()), on_round):
                results[job.index] = res
        for i, key in copies:
            src = results[todo[key].index]
            assert src is not None
            results[i] = replace(src)
        self.stats.wall_seconds += time.perf_counter() - t0
        return results  # type: ignore[return-value]

    def first_frames(self, specs: Sequence[EpisodeSpec]) -> np.ndarray:
        """The first camera image of each episode (N, H, W, 3) uint8 — the command
        policy's view — computed on the workers."""
        pool = self._ensure_pool()
        out: list[np.ndarray | None] = [None] * len(specs)
        queue = deque(range(len(specs)))
        crashes: dict[int, int] = {}
        while queue:
            active = {}
            for w in range(pool.n):
                if not queue:
                    break
                i = queue.popleft()
                pool.send(w, ("frame", specs[i]))
                active[w] = i
            for w, reply in pool.gather(list(active)).items():
                i = active[w]
                if isinstance(reply, _Crashed):
                    self._note_crash(pool, w, crashes, i, specs[i], reply)
                    queue.appendleft(i)
                else:
                    out[i] = np.asarray(reply[1])[0]
        return np.stack(out) if out else np.zeros((0, 0, 0, 3), np.uint8)  # type: ignore[arg-type]

    # ---- internals -----------------------------------------------------------------------
    def _note_crash(self, pool: _Pool, w: int, crashes: dict, key: Any, spec: EpisodeSpec,
                    reply: _Crashed) -> None:
        crashes[key] = crashes.get(key, 0) + 1
        self.stats.restarts += 1
        pool.restart(w)
        if crashes[key] > self.config.max_restarts:
            raise RolloutError(f"episode {spec.episode_id} crashed its worker "
                               f"{crashes[key]} times (last: {reply.why})")

    def _act(self, jobs: list[_Job], images: list[np.ndarray], steppers_calls: list[int],
             states: list[np.ndarray]) -> np.ndarray | list[np.ndarray]:
        """One batched VLA call (or per-row seeded calls when sampling, see config); the
        robot states go to VLAs that read them."""
        t0 = time.perf_counter()
        temp = self.config.temperature
        batch = np.concatenate(images)
        robot = None
        if getattr(self.vla, "reads_states", False):
            if any(s is None for s in states):
                raise RolloutError(NO_STATE)
            robot = np.concatenate(states)
        cmds = [j.command for j in jobs]
        if temp > 0 and self.config.per_row_sampling:
            out = []
            for k, j in enumerate(jobs):
                seed = None if j.seed is None else j.seed * 100_003 + steppers_calls[k]
                out.append(self.vla.act(batch[k:k + 1], [cmds[k]],
                                        states=None if robot is None else robot[k:k + 1],
                                        temperature=temp,
                                        seed=seed)[0])
            self.stats.vla_calls += len(jobs)
            actions: np.ndarray | list[np.ndarray] = out
        else:
            seed = None
            if temp > 0 and jobs[0].seed is not None:
                seed = jobs[0].seed * 100_003 + steppers_calls[0]
            actions = self.vla.act(batch, cmds, states=robot, temperature=temp, seed=seed)
            self.stats.vla_calls += 1
        self.stats.vla_rows += len(jobs)
        self.stats.vla_seconds += time.perf_counter() - t0
        return actions

    def _simulate(self, jobs: list[_Job], on_round: Callable | None
                  ) -> Iterator[tuple[_Job, RolloutResult]]:
        pool = self._ensure_pool()
        # Group episodes of one env (task, split, start) so workers rarely rebuild envs.
        queue = deque(sorted(jobs, key=lambda j: (j.spec.task, j.spec.split, j.spec.start,
                                                  j.index)))
        slots: dict[int, _Job | None] = dict.fromkeys(range(pool.n))
        calls: dict[int, int] = {}
        worker_env: dict[int, tuple] = {}
        crashes: dict[str, int] = {}
        sent: list[int] = []
        rnd = 0
        bar = None
        if self.config.progress:
            from grounder.progress import progress_bar

            bar = progress_bar(total=len(jobs), desc="rollouts", unit="ep")

        def start(w: int) -> None:
            job = self._pick(queue, worker_env.get(w))
            slots[w] = job
            calls[w] = 0
            worker_env[w] = (job.spec.task, job.spec.split, job.spec.start)
            pool.send(w, ("reset", job.spec, job.command, job.seed))
            sent.append(w)

        while queue or any(slots.values()):
            for w in range(pool.n):
                if slots[w] is None and queue:
                    start(w)
            replies = pool.gather(sent)
            sent = []
            ready: list[int] = []
            images: list[np.ndarray] = []
            states: list[np.ndarray] = []
            for w in sorted(replies):
                reply, job = replies[w], slots[w]
                assert job is not None
                if isinstance(reply, _Crashed):
                    # Infrastructure failure, not the command's: rerun the episode fresh.
                    self._note_crash(pool, w, crashes, job.key, job.spec, reply)
                    worker_env.pop(w, None)
                    slots[w] = None
                    queue.appendleft(job)
                elif reply[0] == "done":
                    res: RolloutResult = reply[1]
                    res.vla = dict(self._vla_desc)
                    self.stats.steps += res.steps
                    self._record(job, res)
                    slots[w] = None
                    if queue:  # reset now, while the VLA acts for the others
                        start(w)
                    if bar is not None:
                        bar.update()
                    yield job, res
                else:
                    ready.append(w)
                    images.append(reply[1])
                    states.append(reply[2])
            if ready:
                act_jobs = [slots[w] for w in ready]
                actions = self._act(act_jobs, images, [calls[w] for w in ready],  # type: ignore[arg-type]
                                    states)
                for k, w in enumerate(ready):
                    calls[w] += 1
                    pool.send(w, ("act", np.asarray(actions[k])))
                    sent.append(w)
            rnd += 1
            self.stats.rounds += 1
            if on_round is not None:
                on_round(self, rnd)
        if bar is not None:
            bar.close()

    @staticmethod
    def _pick(queue: deque, env_key: tuple | None) -> _Job:
        if env_key is not None:
            for k, job in enumerate(queue):
                if (job.spec.task, job.spec.split, job.spec.start) == env_key:
                    del queue[k]
                    return job
        return queue.popleft()

    def _record(self, job: _Job, res: RolloutResult) -> None:
        if self.config.cache:
            self._cache[job.key] = res
        if self._log is not None:
            rec = res.to_record()
            rec.update(key=job.key, time=time.time())
            self._log.append(rec)
