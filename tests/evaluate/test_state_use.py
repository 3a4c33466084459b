"""benchmarks/minivla_state_use.py: the decision frames it takes and the table it writes."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest


@pytest.fixture
def shard_and_model(tmp_path):
    """A pick shard of two episodes (open descent, a three-frame close, a lift) with
    states, and a tiny MiniVLA that reads states, saved as a checkpoint."""
    from grounder.envs import sample_spec
    from grounder.vla.minivla import build_tiny_minivla

    demos = tmp_path / "demos"
    demos.mkdir()
    rng = np.random.default_rng(0)
    grip = [1.0] * 4 + [-1.0] * 6
    actions = np.zeros((20, 7), np.float32)
    actions[:, 6] = grip * 2
    actions[:, 2] = rng.uniform(-1, 1, 20)
    np.savez(demos / "pepper_pick.npz",
             frames=rng.integers(0, 255, (20, 128, 128, 3), dtype=np.uint8), actions=actions,
             states=rng.uniform(0, 0.3, (20, 4)).astype(np.float32),
             episode=np.repeat([0, 1], 10), step=np.tile(np.arange(10), 2))
    (demos / "pepper_pick.jsonl").write_text("".join(
        json.dumps(sample_spec("pepper", s, "train", "pick").to_dict()) + "\n" for s in (0, 1)))
    model, tokenizer = build_tiny_minivla(0, image_size=128, state_dim=4)
    ckpt = tmp_path / "ckpt"
    model.save_pretrained(ckpt)
    tokenizer.save_pretrained(ckpt)
    return demos, ckpt


def test_decision_frames_are_the_descent_close_and_lift(benchmark_script, shard_and_model):
    bench = benchmark_script("minivla_state_use")
    demos, _ = shard_and_model
    data = bench.decision_frames(str(demos), "pepper", episodes=5)
    assert len(data) == 8 and list(data.phase[:4]) == list(bench.PHASES)
    grip = np.stack(data.action)[:, 6]
    np.testing.assert_array_equal(grip[:4], [1.0, 1.0, -1.0, -1.0])  # frames 2, 3, 4, 7


def test_a_state_reader_is_scored_under_three_states(benchmark_script, shard_and_model,
                                                     tmp_path):
    bench = benchmark_script("minivla_state_use")
    demos, ckpt = shard_and_model
    out = tmp_path / "out"
    bench.main(["--checkpoints", f"tiny={ckpt},v2=minivla-v2", "--demos", str(demos),
                "--tasks", "pepper", "--out", str(out)])
    table = pd.read_csv(out / "minivla_state_use.csv")
    tiny, v2 = table[table.checkpoint == "tiny"], table[table.checkpoint == "v2"]
    scores = tiny[["true", "swapped", "missing"]]
    assert len(tiny) == 8 and scores.notna().all().all()
    assert ((scores >= 0) & (scores <= 1 + 1e-9)).all().all()
    assert not np.allclose(tiny.true, tiny.swapped)  # the state reaches the distributions
    assert v2.true.isna().all() and v2.missing.notna().all()  # v2 reads no state
    assert (out / "minivla_state_use.png").is_file()


def test_a_shard_without_states_exits_2(benchmark_script, shard_and_model, tmp_path, capsys):
    bench = benchmark_script("minivla_state_use")
    demos, ckpt = shard_and_model
    with np.load(demos / "pepper_pick.npz") as d:
        np.savez(demos / "pepper_pick.npz", **{k: d[k] for k in d.files if k != "states"})
    with pytest.raises(SystemExit) as exc:
        bench.main(["--checkpoints", f"tiny={ckpt}", "--demos", str(demos), "--tasks", "pepper"])
    assert exc.value.code == 2 and "no robot states" in capsys.readouterr().err
