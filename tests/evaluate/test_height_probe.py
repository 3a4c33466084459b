"""benchmarks/minivla_height_probe.py: the frames it labels and the probe table it writes."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow


def test_collected_frames_are_near_the_axis_and_labelled_by_their_height(benchmark_script):
    bench = benchmark_script("minivla_height_probe")
    data = bench.collect(["pepper"], episodes=3, radius=0.02, noise=0.3, seed=0)
    assert set(data.label) == {"low", "high"}
    low, high = data[data.label == "low"], data[data.label == "high"]
    assert (low.height < bench.LOW[1]).all()
    assert ((high.height >= bench.HIGH[0]) & (high.height < bench.HIGH[1])).all()
    assert data.frame.iloc[0].shape == (128, 128, 3)
    again = bench.collect(["pepper"], episodes=3, radius=0.02, noise=0.3, seed=0)
    assert list(again.height.round(6)) == list(data.height.round(6))  # seeded


def test_bad_input_exits_2(benchmark_script, capsys):
    bench = benchmark_script("minivla_height_probe")
    with pytest.raises(SystemExit) as exc:
        bench.main(["--checkpoints", "v2=/no/such/ckpt"])
    assert exc.value.code == 2
    assert "/no/such/ckpt" in capsys.readouterr().err
