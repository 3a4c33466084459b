"""benchmarks/grounder_vision_features.py: how much of the layout a vision tower carries."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from grounder.recipes.warm_start import BOARD_ATTRIBUTES


@pytest.mark.parametrize("argv, message", [
    (["--image-sides", "100"], "--image-sides must be multiples of 28"),
    (["--image-sides", "84,x"], "--image-sides must be comma-separated integers"),
    (["--vision-dim", "3"], "--vision-dim must be an even number"),
    (["--train-first-seed", "-1"], "--train-first-seed must be >= 0"),
    (["--steps", "0"], "--steps must be >= 1"),
])
def test_bad_input_is_one_line_exit_2(benchmark_script, argv, message, capsys):
    vf = benchmark_script("grounder_vision_features")
    with pytest.raises(SystemExit) as err:
        vf.main(argv)
    assert err.value.code == 2
    assert message in capsys.readouterr().err.strip().splitlines()[-1]


def _labels(n: int, rng) -> pd.DataFrame:
    return pd.DataFrame({a: rng.choice(["red", "blue", "green"], n) for a in BOARD_ATTRIBUTES})


def test_probe_is_scored_on_held_out_frames_overall_and_per_task(benchmark_script):
    """Features that encode every label are read back on held-out frames (accuracy 1 in
    every group); noise features score near chance; a task's rows are its frames only."""
    vf = benchmark_script("grounder_vision_features")
    rng = np.random.default_rng(0)
    y_train, y_test = _labels(300, rng), _labels(90, rng)

    def encode(y):
        return np.concatenate([pd.get_dummies(y[a]).to_numpy(float) for a in y.columns], 1)

    train = {"exact": encode(y_train), "noise": rng.normal(size=(300, 18))}
    test = {"exact": encode(y_test), "noise": rng.normal(size=(90, 18))}
    tasks = ["arrow"] * 60 + ["shape"] * 30
    df = vf.probe_table(train, y_train, test, y_test, tasks)
    assert set(df.task) == {"all", "arrow", "shape"}
    assert len(df) == 2 * len(BOARD_ATTRIBUTES) * 3
    exact = df[df.features == "exact"]
    assert (exact.accuracy == 1.0).all()
    noise = df[(df.features == "noise") & (df.task == "all")]
    assert noise.accuracy.mean() < 0.5
    shape_majority = df[(df.task == "shape")].majority.iloc[0]
    truth = y_test[BOARD_ATTRIBUTES[0]][30 * 2:]
    assert shape_majority == truth.value_counts(normalize=True).iloc[0]
