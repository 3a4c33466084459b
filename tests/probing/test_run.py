"""``python -m probing.run``: bad input fails in one line; a small run writes its outputs."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

BAD = [
    (["--task", "nope"], "unknown task 'nope'"),
    (["--label", "shape"], "unknown label 'shape'; choose one of target, position, colour"),
    (["--task", "laundry", "--label", "colour", "--episodes", "10"],
     "label 'colour' has one class"),
    (["--episodes", "3"], "3 episodes is fewer than the 5 cross-validation folds"),
    (["--episodes", "8"], "no class has 5 of the 8 public_info episodes, too few for 5 folds"),
    (["--episodes", "15", "--checkpoint", "tiny", "--layers", "llm.layer.7"],
     "unknown layer 'llm.layer.7'; available: vision, projector, llm.layer.0..1"),
    (["--rewrite-source", "prior", "--checkpoint", "tiny", "--episodes", "15", "--policy",
      "/no/such/policy"], "no policy model at /no/such/policy"),
    (["--rewrite-source", "grounder", "--adapter", "/no/adapter"], "no policy adapter at /no/adapter"),
    (["--position", "middle"], "unknown position 'middle'"),
    (["--vla", "nope"], "unknown VLA backend 'nope'"),
    (["--checkpoint", "/no/such/ckpt", "--episodes", "15"], "no VLA checkpoint at /no/such/ckpt"),
]


@pytest.mark.parametrize(("args", "needle"), BAD)
def test_bad_input_exits_2_with_one_line(args, needle, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "probing.run", *args, "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if "error:" in ln]
    assert len(errors) == 1 and needle in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists(), "nothing may be written on bad input"


def _fake_frames(specs, frame_steps=(0,), progress=None):
    """Frames without the simulator: each image encodes its target's position."""
    rng = np.random.default_rng(0)
    images, index = [], []
    slot = {"left": 0, "center": 1, "right": 2}
    for i, spec in enumerate(specs):
        for t in frame_steps:
            im = rng.integers(0, 60, (96, 96, 3), dtype=np.uint8)
            im[:, 32 * slot[spec.target.position]:32 * (slot[spec.target.position] + 1)] = 250
            images.append(im)
            index.append((i, t))
    return np.stack(images), index


def test_run_pipeline_without_simulator(tmp_path, monkeypatch, capsys):
    import probing.data
    from probing import run

    monkeypatch.setattr(probing.data, "render_frames", _fake_frames)
    out = tmp_path / "out"
    rc = run.main(["--checkpoint", "tiny", "--episodes", "15", "--folds", "3",
                   "--position", "all", "--bootstrap", "50", "--frames", "0,5",
                   "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "default instruction" in text and "rewritten (oracle)" in text
    summary = pd.read_csv(out / "probe_summary.csv")
    assert summary.prompt.tolist()[:3] == ["default instruction", "rewritten (oracle)",
                                           "majority class"]
    assert any(summary.prompt.str.startswith("random-init model"))
    layers = pd.read_csv(out / "probe_layers.csv")
    assert set(layers.model) == {"vla", "random-init"}
    assert set(layers.position) == {"last_prompt", "instruction", "patches"}
    assert {"accuracy", "ci_low", "ci_high", "control_accuracy", "selectivity", "majority",
            "mdl_bits", "compression"} <= set(layers.columns)
    assert layers.n.eq(30).all()  # 15 episodes x 2 frames
    res = json.loads((out / "probe_results.json").read_text())
    assert res["best_layer"].startswith("llm.layer.") and res["peak_rss_mb"] > 0
    assert (out / "probe_layers.png").stat().st_size > 10_000
    meta = pd.read_csv(out / "features" / "meta.csv")
    assert len(meta) == 30 * 2 * 2 and set(meta.prompt) == {"default", "oracle"}


@pytest.mark.slow
def test_end_to_end_on_minivla_with_simulator(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "probing.run", "--task", "public_info", "--checkpoint", "tiny",
         "--episodes", "12", "--folds", "3", "--bootstrap", "100", "--out", str(out)],
        capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "best layer" in proc.stdout
    for name in ("probe_summary.csv", "probe_layers.csv", "probe_results.json",
                 "probe_layers.png", "features/meta.csv"):
        assert (out / name).is_file(), name
    res = json.loads((out / "probe_results.json").read_text())
    assert res["episode_start"] == "grasped" and res["n_examples"] == 12
