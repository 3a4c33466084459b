"""benchmarks/minivla_pick_binding.py: rows and summary of the object-word binding check."""

from __future__ import annotations

import numpy as np
import pandas as pd


def _two_sided_specs():
    from grounder.envs import sample_spec

    for seed in range(50):
        spec = sample_spec("multi_carrot", seed, "train", "pick")
        objects = [i for i in spec.items if i.kind == "object"]
        if sorted(o.position for o in objects) == ["left", "right"]:
            return [spec.with_source(o) for o in objects]
    raise AssertionError("no multi_carrot scene with objects on both sides")


def test_binding_rows_read_the_y_distribution_toward_the_named_object(benchmark_script):
    from grounder.vla.base import make_vla

    bench = benchmark_script("minivla_pick_binding")
    vla = make_vla("minivla", tiny=True)
    specs = _two_sided_specs()
    frame = np.random.default_rng(0).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    rows = bench.binding_rows(vla, frame, specs, checkpoint="tiny", task="multi_carrot",
                              seed=0, split="train")
    assert [r["side"] for r in rows] == [s.source.position for s in specs]
    assert {r["side"] for r in rows} == {"left", "right"}
    for r, s in zip(rows, specs):
        assert s.source.name in r["command"]
        assert 0.0 <= r["p_toward"] <= 1.0
        toward = -1.0 if r["side"] == "left" else 1.0
        assert r["moves_toward"] == (np.sign(r["expected_y"]) == toward)


def test_summary_orders_a_scene_by_its_two_commands(benchmark_script):
    bench = benchmark_script("minivla_pick_binding")
    rows = pd.DataFrame([
        {"checkpoint": "c", "split": "train", "task": "t", "seed": s, "side": side,
         "expected_y": y, "p_toward": p, "moves_toward": m}
        for s, (yl, yr) in enumerate([(-0.5, 0.5), (0.2, -0.1)])
        for side, y, p, m in (("left", yl, 0.7, yl < 0), ("right", yr, 0.6, yr > 0))])
    table = bench.summarise(rows).set_index(["checkpoint", "split"])
    assert table.loc[("c", "train"), "ordered"] == 0.5  # the first scene only
    assert table.loc[("c", "train"), "moves_toward"] == 0.5
    assert np.isclose(table.loc[("c", "train"), "p_toward"], 0.65)


def test_localization_table_correlates_expected_with_expert_first_y(benchmark_script):
    bench = benchmark_script("minivla_pick_binding")
    expert = np.array([-0.8, -0.2, 0.3, 0.9])
    rows = pd.DataFrame(
        [{"checkpoint": "finds", "task": "pepper", "split": "test", "expert_y": e,
          "expected_y": 0.5 * e + 0.01} for e in expert]
        + [{"checkpoint": "blind", "task": "pepper", "split": "test", "expert_y": e,
            "expected_y": y} for e, y in zip(expert, [0.1, -0.1, -0.1, 0.1])])
    table = bench.localization_table(rows).set_index("checkpoint")
    assert np.isclose(table.loc["finds", "localization_r"], 1.0)
    assert table.loc["finds", "sign_agrees"] == 1.0
    assert abs(table.loc["blind", "localization_r"]) < 0.5
    assert table.loc["blind", "sign_agrees"] == 0.5


def test_scene_questions_give_the_experts_first_sideways_move(benchmark_script):
    from grounder.envs import make_env

    bench = benchmark_script("minivla_pick_binding")
    env = make_env("pepper", split="train", start="pick")
    try:
        frame, spec, expert_y, specs = bench.scene_questions(env, "pepper", 3, "train")
    finally:
        env.close()
    assert frame.shape == (128, 128, 3)
    # the expert heads sideways toward the object (the hand starts above y = 0)
    assert abs(spec.source.xy[1]) > 0.02, "pick a seed whose object is off the middle"
    assert np.sign(expert_y) == np.sign(spec.source.xy[1])
    assert len(specs) <= 1 and spec.source.name in spec.instruction
