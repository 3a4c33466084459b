"""The VLA's camera in an observation: its key and the frame reader (no simulator import).

Every env of the suite carries one third-person RGB camera under
``obs["sensor_data"][CAMERA_NAME]["rgb"]`` (RL4VLA's key), batched over ``num_envs``;
:func:`camera_frame` reads the first env's frame as the VLA sees it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

CAMERA_NAME = "3rd_view_camera"  # RL4VLA's observation key: sensor_data/3rd_view_camera/rgb


def camera_frame(obs: Any, index: int = 0) -> np.ndarray:
    """The camera frame of env ``index`` in ``obs``: uint8 (H, W, 3)."""
    rgb = obs["sensor_data"][CAMERA_NAME]["rgb"][index]
    return rgb.cpu().numpy() if hasattr(rgb, "cpu") else np.asarray(rgb)
