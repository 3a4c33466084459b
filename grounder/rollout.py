"""Rollouts: a frozen VLA executes one episode under one fixed command.

This module holds the single-episode loop that every consumer shares (the MiniVLA
evaluation today; the batched, cached, pooled engine of the rollout issue builds on it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from grounder.envs.spec import EpisodeSpec


@dataclass
class RolloutResult:
    """Outcome of one episode under one command (DESIGN.md's rollout result).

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


def run_episode(env: Any, vla: Any, spec: EpisodeSpec, command: str, *,
                temperature: float = 0.0, sampling_seed: int | None = None,
                record_frames: bool = False, max_steps: int | None = None) -> RolloutResult:
    """Run ``vla`` on ``spec`` with ``command`` fixed for the whole episode.

    ``env`` is a suite env (:func:`grounder.envs.make_env`) of ``spec.task``; action
    chunks (pi0) are executed open-loop chunk by chunk.
    """
    from grounder.envs.scene import CAMERA_NAME, episode_limit

    obs, info = env.reset(options={"spec": spec})
    limit = max_steps or episode_limit(env, spec.start)
    frames = []
    steps = 0
    call = 0
    while steps < limit:
        rgb = obs["sensor_data"][CAMERA_NAME]["rgb"].cpu().numpy()
        seed = None if sampling_seed is None else sampling_seed * 100_003 + call
        actions = vla.act(rgb, [command], temperature=temperature, seed=seed)
        call += 1
        chunk = actions[0] if actions.ndim == 3 else actions
        for action in chunk:
            if record_frames:
                frames.append(obs["sensor_data"][CAMERA_NAME]["rgb"][0].cpu().numpy())
            obs, _, _, truncated, info = env.step(np.asarray(action, np.float32))
            steps += 1
            if bool(truncated[0]) or steps >= limit:
                break
        if bool(truncated[0]):
            break

    def flag(key: str) -> bool:
        return bool(info[key][0])

    return RolloutResult(
        spec=spec, command=command, vla=vla.describe(), sampling_seed=sampling_seed,
        success=flag("success"), success_any=flag("success_any"),
        grasped_any=flag("grasped_any"), consecutive_grasp=flag("consecutive_grasp"),
        on_wrong_target_any=flag("on_wrong_target_any"),
        grasped_wrong_object=flag("grasped_wrong_object"), steps=steps,
        frames=np.stack(frames) if record_frames and frames else None,
    )
