"""Control steps/s of PickCube-v1 on CPU rendering: stock Panda vs decimated-visual Panda.

Both envs live in one process and are measured in interleaved repeats, so machine-load drift
(the CI box is shared) hits both equally.  Also writes a side-by-side 512x512 render
(stock | decimated, same seed) for visual inspection.

Usage::

    MS_SKIP_ASSET_DOWNLOAD_PROMPT=1 python benchmarks/env_speed_robot.py --repeats 3 --steps 40
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import mani_skill.envs  # noqa: F401  (registers PickCube-v1)
import numpy as np
import pandas as pd
import torch

from grounder.envs.robot import DECIMATED_PANDA_UID

ROBOTS = ("panda", DECIMATED_PANDA_UID)


def make_env(robot_uid: str) -> gym.Env:
    """PickCube-v1 with one 128x128 RGB camera, rendered on CPU."""
    return gym.make(
        "PickCube-v1",
        robot_uids=robot_uid,
        obs_mode="rgb",
        render_backend="cpu",
        render_mode="rgb_array",  # human camera is only rendered on env.render()
        sensor_configs=dict(width=128, height=128),
        control_mode="pd_ee_delta_pose",
    )


def time_steps(env: gym.Env, n_steps: int, seed: int) -> float:
    """Return control steps/s over ``n_steps`` random actions (obs incl. the RGB capture)."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(n_steps)]
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    return n_steps / (time.perf_counter() - t0)


def time_capture(env: gym.Env, n: int) -> float:
    """Return mean ms per sensor capture (update_render + capture + readback)."""
    base: Any = env.unwrapped
    base._get_obs_sensor_data()  # warm
    t0 = time.perf_counter()
    for _ in range(n):
        base._get_obs_sensor_data()
    return 1000.0 * (time.perf_counter() - t0) / n


def render_frame(env: gym.Env, seed: int) -> np.ndarray:
    """512x512 human-camera frame after a seeded reset, as HxWx3 uint8."""
    env.reset(seed=seed)
    frame = env.render()
    if isinstance(frame, torch.Tensor):
        frame = frame.cpu().numpy()
    return np.asarray(frame).reshape(-1, *np.asarray(frame).shape[-3:])[0].astype(np.uint8)


def save_comparison(envs: dict[str, gym.Env], path: Path, seed: int = 0) -> None:
    """Save ``stock | decimated`` renders side by side (same seed, so same robot pose)."""
    from PIL import Image

    frames = [render_frame(envs[uid], seed) for uid in ROBOTS]
    gap = np.full((frames[0].shape[0], 8, 3), 255, np.uint8)
    Image.fromarray(np.concatenate([frames[0], gap, frames[1]], axis=1)).save(path)
    diff = np.abs(frames[0].astype(int) - frames[1].astype(int))
    print(f"saved {path}; mean |pixel diff| {diff.mean():.2f}, max {diff.max()}")


def main() -> None:
    """Run the interleaved benchmark and print a DataFrame."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, default=40, help="control steps per repeat")
    ap.add_argument("--captures", type=int, default=20, help="captures per repeat")
    ap.add_argument("--image", type=Path, default=Path("/tmp/robot_compare.png"))
    ap.add_argument("--no-image", action="store_true")
    args = ap.parse_args()

    torch.set_num_threads(1)  # shared 2-core box: keep torch out of lavapipe's way
    envs = {uid: make_env(uid) for uid in ROBOTS}
    for uid, env in envs.items():  # warm-up (shader/mesh upload, first-step allocations)
        time_steps(env, 5, seed=0)

    rows = []
    for r in range(args.repeats):
        for uid in ROBOTS if r % 2 == 0 else ROBOTS[::-1]:  # alternate order per repeat
            env = envs[uid]
            sps = time_steps(env, args.steps, seed=r)
            ms = time_capture(env, args.captures)
            rows.append(dict(robot=uid, repeat=r, steps_per_s=sps, capture_ms=ms))
    df = pd.DataFrame(rows)
    pd.set_option("display.width", 120)
    print(df.round(2).to_string(index=False))
    summary = df.groupby("robot", sort=False)[["steps_per_s", "capture_ms"]].agg(["mean", "std"])
    print(summary.round(2))
    full, dec = (df[df.robot == u].steps_per_s.mean() for u in ROBOTS)
    print(f"speed-up: {dec / full:.2f}x")

    if not args.no_image:
        save_comparison(envs, args.image)
    for env in envs.values():
        env.close()


if __name__ == "__main__":
    main()
