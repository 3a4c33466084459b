"""benchmarks/minivla_pick_trace.py: the per-phase summary of a closed-loop trace."""

from __future__ import annotations

import pandas as pd


def _steps(policy_z: float, held: bool) -> pd.DataFrame:
    # Four lift steps: the expert raises the held object; the policy's z move is given.
    return pd.DataFrame({
        "checkpoint": "c", "phase": "lift", "held": held, "distance": 0.01,
        "expert_x": 0.0, "expert_y": 0.0, "expert_z": [0.7] * 4, "expert_gripper": -1.0,
        "policy_x": 0.0, "policy_y": 0.0, "policy_z": [policy_z] * 4, "policy_gripper": -1.0,
    })


def test_a_near_zero_move_is_a_freeze_not_an_agreement(benchmark_script):
    bench = benchmark_script("minivla_pick_trace")
    frozen = bench.summarise(_steps(0.002, held=True)).iloc[0]
    # The sign of 0.002 is the expert's, but the policy does not lift.
    assert frozen.z_sign == 0.0
    assert frozen.still_held == 1.0
    lifting = bench.summarise(_steps(0.6, held=True)).iloc[0]
    assert lifting.z_sign == 1.0
    assert lifting.still_held == 0.0
    # Keeping still with nothing in the hand is not the freeze of a held object.
    assert bench.summarise(_steps(0.002, held=False)).iloc[0].still_held == 0.0
