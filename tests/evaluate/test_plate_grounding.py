"""benchmarks/minivla_plate_grounding.py: the commands it asks and how a move is scored."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from grounder.envs import sample_spec


class _ConstantY:
    """A stand-in policy whose y move is fixed (the scoring is under test, not a VLA)."""

    def __init__(self, y: float) -> None:
        self.y = y

    def act(self, images, commands, states=None):
        return np.tile([0.0, self.y, 0, 0, 0, 0, -1.0], (len(images), 1)).astype(np.float32)


def _frames(spec, expert_y: float, hand_y: float) -> pd.DataFrame:
    return pd.DataFrame([{"seed": 0, "spec": spec, "frame": np.zeros((8, 8, 3), np.uint8),
                          "state": np.zeros(4, np.float32), "expert_y": expert_y,
                          "hand_y": hand_y}])


def test_commands_name_the_plate_they_say(benchmark_script):
    bench = benchmark_script("minivla_plate_grounding")
    spec = sample_spec("multi_plate", 3, "test", "pick")
    asked = bench.commands(spec)
    other = next(i for i in spec.items if i.role == "distractor")
    assert asked["oracle"] == (
        f"put the {spec.source.description} on the {spec.target.colour} plate "
        f"on the {spec.target.position}", spec.target)
    assert asked["side swapped"][1] is other and asked["side swapped"][0].endswith(
        f"on the {other.position}")
    assert asked["other colour"][1] is other and other.colour in asked["other colour"][0]
    assert spec.target.name in asked["name"][0]


def test_a_move_follows_the_named_plate_only_when_it_heads_there(benchmark_script):
    bench = benchmark_script("minivla_plate_grounding")
    spec = sample_spec("multi_plate", 3, "test", "pick")
    target_y = spec.target.xy[1]
    # The hand between the plates: the expert heads to the target.
    toward = float(np.sign(target_y))
    frames = _frames(spec, expert_y=toward, hand_y=0.0)
    scored = bench.follows(_ConstantY(0.6 * toward), frames).set_index("command").follows
    assert scored["oracle"] and scored["colour only"]
    assert not scored["side swapped"] and not scored["other colour"]
    # A near-zero move follows nothing, whatever its sign.
    still = bench.follows(_ConstantY(0.01 * toward), frames)
    assert not still.follows.any()
    # Beyond the distractor both plates lie the same way: heading there follows both.
    beyond = _frames(spec, expert_y=toward, hand_y=-1.5 * target_y)
    scored = bench.follows(_ConstantY(0.6 * toward), beyond).set_index("command").follows
    assert scored["oracle"] and scored["side swapped"]


@pytest.mark.slow
def test_carried_frames_head_for_the_target_plate(benchmark_script):
    # The expert's own sideways carrying frames: the hand (read from the robot state) is
    # carried towards the target's y, the way the expert's move points.
    bench = benchmark_script("minivla_plate_grounding")
    frames = bench.carried_frames(episodes=2, split="test")
    assert len(frames) > 0
    assert np.allclose(frames.hand_y, [s[1] for s in frames.state])
    for _, f in frames.iterrows():
        assert np.sign(f.expert_y) == np.sign(f.spec.target.xy[1] - f.hand_y)
