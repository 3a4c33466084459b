"""Does a pick policy place the object once a nudge breaks its still hold?

    python benchmarks/results/minivla_pick_rise/nudge_check.py data/p4a/final [NUDGE]

A diagnostic, not a policy: the checkpoint acts alone on 8 held-out pepper episodes from
``pick`` (oracle command, greedy) and, whenever the simulator says the object is held and
the policy's move is still (every axis under 0.05), its z is replaced by ``NUDGE``
(normalised; default 0.5 = 5 cm up). If the freeze after the grasp were the only thing
missing, the nudged policy would lift, carry and place. Writes ``nudge_check_steps.csv``
(every step: hand and object height, held, the executed action) and prints the episodes.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from grounder.envs import make_env, sample_spec
from grounder.envs.camera import camera_frame
from grounder.envs.language import oracle_command
from grounder.envs.proprio import robot_state
from grounder.vla.base import load_vla

STILL = 0.05
EPISODES = 8


def main(checkpoint: str, nudge: float) -> None:
    torch.set_num_threads(1)
    vla = load_vla("minivla", checkpoint)
    env = make_env("pepper", split="test", start="pick")
    scene = env.unwrapped
    rows = []
    for seed in range(EPISODES):
        spec = sample_spec("pepper", seed, "test", "pick")
        obs, info = env.reset(options={"spec": spec})
        command = oracle_command(spec)
        for step in range(60):
            # (a MiniVLA that reads no state ignores it)
            action = vla.act(camera_frame(obs)[None], [command],
                             states=robot_state(obs)[None])[0].copy()
            held = bool(scene.agent.is_grasping(scene.source)[0])
            nudged = held and np.abs(action[:3]).max() < STILL
            if nudged:
                action[2] = nudge
            rows.append({"seed": seed, "step": step, "held": held, "nudged": nudged,
                         "hand_z": float(scene.agent.tcp.pose.p[0, 2]),
                         "object_z": float(scene.source.pose.p[0, 2]),
                         **{k: float(action[i]) for i, k in ((0, "x"), (1, "y"), (2, "z"),
                                                             (6, "gripper"))}})
            obs, _, _, _, info = env.step(action)
            if bool(info["success"][0]):
                break
        rows[-1]["success"] = bool(info["success"][0])
    env.close()
    steps = pd.DataFrame(rows)
    steps.to_csv(Path(__file__).with_name("nudge_check_steps.csv"), index=False)
    episodes = steps.groupby("seed").agg(
        success=("success", "max"), grasped=("held", "any"), nudges=("nudged", "sum"),
        steps=("step", "max"),
        # where the policy first closes: the hand's height above the object's centre
        close_height=("hand_z", lambda z: float(
            (z - steps.loc[z.index, "object_z"])[steps.loc[z.index, "gripper"] < 0].iloc[0])
            if (steps.loc[z.index, "gripper"] < 0).any() else np.nan))
    print(episodes.round(3).to_string())


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 0.5)
