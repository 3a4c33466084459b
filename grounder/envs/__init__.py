"""Simulated tasks: the VL-Think and RL4VLA families on ManiSkill3 / SAPIEN, CPU-rendered.

Public face::

    from grounder.envs import make_env, sample_spec, resolve_tasks, expert_steps
    env = make_env("public_info")                  # gymnasium env, 128x128 RGB camera
    spec = sample_spec("public_info", seed=3)      # ground truth without simulating
    obs, info = env.reset(options={"spec": spec})
    frames = [s.frame() for s in expert_steps(env, spec)]  # the scripted expert's video

Importing this package (names, specs, :func:`sample_spec`, :func:`task_info`) is cheap
(no simulator, no torch: ~0.3 s); the simulator is imported on the first ``make_env``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from grounder.envs.camera import CAMERA_NAME, camera_frame
from grounder.envs.spec import MAX_STEPS, EpisodeSpec, SceneItem, sample_spec
from grounder.envs.tasks import (
    GROUPS,
    POSITIONS,
    RL4VLA,
    SPLITS,
    STARTS,
    TASK_INFO,
    TASKS,
    VL_THINK,
    TaskInfo,
    UnknownTaskError,
    resolve_tasks,
    task_info,
)

__all__ = [
    "CAMERA_NAME", "GROUPS", "MAX_STEPS", "POSITIONS", "RL4VLA", "SPLITS", "STARTS", "TASKS",
    "TASK_INFO", "VL_THINK", "EpisodeSpec", "ExpertStep", "RenderBackendError", "SceneItem",
    "ScriptedExpert", "TaskInfo", "UnknownTaskError", "camera_frame", "expert_steps",
    "make_env", "make_benchmark_env", "resolve_tasks", "run_expert", "sample_spec",
    "task_info", "SETUP_COMMAND",
]

SETUP_COMMAND = "bash scripts/setup.sh"
DEFAULT_CONTROL_MODE = "pd_ee_delta_pose"


class RenderBackendError(RuntimeError):
    """The CPU renderer (Mesa lavapipe Vulkan) is missing or too old."""


def _configure_assets() -> None:
    # Never prompt for (or attempt) an asset download; everything is built in code.
    os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
    cache = Path(os.environ.get("VLA_GROUNDER_CACHE", Path.home() / ".cache" / "vla_grounder"))
    os.environ.setdefault("MS_ASSET_DIR", str(cache / "maniskill_assets"))


def _import_scene():
    _configure_assets()
    from grounder.envs import robot, scene  # noqa: F401  (registers agents and tasks)

    return scene


def make_env(
    task: str,
    *,
    split: str = "train",
    start: str = "pick",
    camera_size: int = 128,
    human_render_size: int = 512,
    robot: str = "panda_decimated",
    obs_mode: str = "rgb",
    control_mode: str = DEFAULT_CONTROL_MODE,
    max_episode_steps: int | None = None,
    render_mode: str | None = None,
    sim_backend: str = "cpu",
    **kwargs: Any,
):
    """Make the gymnasium env of one suite task (or an original benchmark id, see
    :func:`make_benchmark_env`).

    Raises:
        UnknownTaskError: unknown task name (one line listing the tasks).
        ValueError: invalid split / start / camera size.
        RenderBackendError: no usable CPU Vulkan driver (names the set-up command).
    """
    import gymnasium as gym

    if task not in TASK_INFO and "-v" in task:
        return make_benchmark_env(task, **kwargs)
    info = task_info(task)
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
    if start not in STARTS:
        raise ValueError(f"unknown start {start!r}; choose one of {', '.join(STARTS)}")
    _import_scene()  # registers the suite's agents and tasks with gymnasium
    steps = max_episode_steps or MAX_STEPS[start]
    try:
        return gym.make(
            info.env_id, split=split, start=start, camera_size=camera_size,
            human_render_size=human_render_size, robot_uids=robot, obs_mode=obs_mode,
            control_mode=control_mode, render_mode=render_mode, sim_backend=sim_backend,
            render_backend="cpu" if sim_backend == "cpu" else "gpu",
            max_episode_steps=steps, **kwargs,
        )
    except RuntimeError as err:
        text = str(err)
        if "physical device" in text or "Vulkan" in text or "vk::" in text:
            raise RenderBackendError(
                "no usable CPU Vulkan driver (needs Mesa >= 24.3 lavapipe); "
                f"run `{SETUP_COMMAND}` to install it"
            ) from None
        raise


def make_benchmark_env(env_id: str, **kwargs: Any):
    """Make an original benchmark env (BlindVLA / RL4VLA ManiSkill fork) by its id.

    Raises:
        UnknownTaskError: the id is neither a suite task nor a known benchmark id, or the
            fork that registers it is not installed (the message says what to install).
    """
    import gymnasium as gym

    known = {i.benchmark_id: i for i in TASK_INFO.values()}
    if env_id not in known:
        raise UnknownTaskError(
            f"unknown task {env_id!r}; known tasks: {', '.join(TASKS)}; benchmark ids: "
            f"{', '.join(sorted(known))}"
        )
    _configure_assets()
    import mani_skill.envs  # noqa: F401  (a fork registers its tasks on import)

    if env_id not in gym.registry:
        fork = "CognitiveAISystems/BlindVLA" if known[env_id].family == "vl_think" else (
            "gen-robot/RL4VLA")
        raise UnknownTaskError(
            f"{env_id} needs the ManiSkill fork of {fork} (pip install -e its ManiSkill/ "
            f"folder, plus its downloaded assets); the suite's own version is "
            f"--task {known[env_id].name}"
        )
    return gym.make(env_id, **kwargs)


def __getattr__(name: str):
    # The expert imports torch; keep ``import grounder.envs`` light for CLIs' arg parsing.
    if name in ("ExpertStep", "ScriptedExpert", "expert_steps", "run_expert"):
        from grounder.envs import expert

        return getattr(expert, name)
    raise AttributeError(name)
