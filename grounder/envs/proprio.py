"""The robot's proprioception in an observation: what a VLA may read besides the camera.

pi0 and other state-conditioned VLAs take the robot's own state with the image. Every env
of the suite reports it under ``obs["extra"]["tcp_pose"]`` (the tool centre point,
position then quaternion) and ``obs["agent"]["qpos"]`` (seven arm joints, then the two
finger joints); :func:`robot_state` reads the part a policy needs to pick: where the hand
is and how far the fingers are open. Nothing privileged (object poses, the simulator's
grasp test) is in it. No simulator import.
"""

from __future__ import annotations

from typing import Any

import numpy as np

STATE_NAMES = ("tcp_x", "tcp_y", "tcp_z", "finger_opening")  # metres, world frame
STATE_DIM = len(STATE_NAMES)


def _numpy(x: Any) -> np.ndarray:
    return x.cpu().numpy() if hasattr(x, "cpu") else np.asarray(x)


def robot_state(obs: Any, index: int = 0) -> np.ndarray:
    """The robot state of env ``index`` in ``obs``: float32 (``STATE_DIM``,), the TCP's
    position and the finger opening (the two finger joints' sum, 0 = shut)."""
    tcp = _numpy(obs["extra"]["tcp_pose"])[index, :3]
    fingers = _numpy(obs["agent"]["qpos"])[index, -2:].sum()
    return np.asarray([*tcp, fingers], np.float32)
