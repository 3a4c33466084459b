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
    (["--label", "size"], "unknown label 'size'; choose one of target, position, colour, shape, "
                          "action_lateral, action_gripper"),
    (["--task", "laundry", "--label", "colour", "--episodes", "10", "--rewrite-source",
      "oracle"], "label 'colour' has one class"),
    (["--task", "laundry", "--episodes", "10"],
     "--rewrite-source truth:colour names the target in none of the 10 episodes"),
    (["--episodes", "3", "--rewrite-source", "oracle"],
     "3 episodes is fewer than the 5 cross-validation folds"),
    (["--episodes", "8", "--rewrite-source", "oracle"],
     "no class has 5 of the 8 public_info episodes, too few for 5 folds"),
    # truth:colour drops the episodes whose colour does not single the target out, and says so
    (["--episodes", "3"], "1 episodes is fewer than the 5 cross-validation folds; pass more "
                          "--episodes (2 of the 3 dropped: truth:colour cannot single their "
                          "target out)"),
    (["--rewrite-source", "truth:size"], "--rewrite-source truth:size: unknown truth "
                                         "dimension 'size'"),
    (["--rewrite-source", "gpt"], "unknown rewrite source 'gpt'; choose one of oracle, prior, "
                                  "grounder or truth:<dims>"),
    (["--permutations", "-1"], "--permutations must be >= 0, got -1"),
    (["--episodes", "15", "--checkpoint", "tiny", "--layers", "llm.layer.7"],
     "unknown layer 'llm.layer.7'; available: vision, projector, llm.layer.0..1"),
    (["--episodes", "15", "--checkpoint", "tiny", "--layers", "language_model.model.nope"],
     "unknown layer 'language_model.model.nope'; available: vision, projector, "
     "llm.layer.0..1, or any named_modules() path"),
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
    from probing.data import named_episodes

    monkeypatch.setattr(probing.data, "render_frames", _fake_frames)
    out = tmp_path / "out"
    rc = run.main(["--checkpoint", "tiny", "--episodes", "15", "--folds", "3",
                   "--position", "all", "--bootstrap", "50", "--frames", "0,5",
                   "--permutations", "5", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "default instruction" in text and "rewritten (truth:colour)" in text
    kept, dropped = named_episodes(run.Config(episodes=15).specs(), "truth:colour")
    assert dropped > 0 and f"{dropped} of 15 dropped" in text
    summary = pd.read_csv(out / "probe_summary.csv")
    assert summary.prompt.tolist()[:3] == ["default instruction", "rewritten (truth:colour)",
                                           "majority class"]
    for row in ("random-init model", "text-only (grey frame)", "prompt-swap, image's label",
                "prompt-swap, command's label", "shuffled labels"):
        assert summary.prompt.str.startswith(row).sum() == 2, row  # one per prompt
    assert summary.reads.notna().all()
    # the fake frames encode the target's position and no command names it: the swap
    # follows the image, and the table says the row reads the scene
    probe = summary.set_index("prompt")
    rew = "rewritten (truth:colour)"
    assert probe.loc[f"prompt-swap, image's label, {rew}", "accuracy"] > \
        probe.loc[f"prompt-swap, command's label, {rew}", "accuracy"] + 0.3
    assert probe.loc[rew, "reads"].startswith("the scene")
    layers = pd.read_csv(out / "probe_layers.csv")
    assert set(layers.model) == {"vla", "random-init"}
    assert set(layers.variant) == set(run.VARIANTS)
    assert set(layers.position) == {"last_prompt", "instruction", "patches"}
    assert {"accuracy", "ci_low", "ci_high", "control_accuracy", "selectivity", "majority",
            "mdl_bits", "compression"} <= set(layers.columns)
    assert layers.n[layers.variant == "probe"].eq(2 * len(kept)).all()  # 2 frames each
    res = json.loads((out / "probe_results.json").read_text())
    assert res["best_layer"].startswith("llm.layer.") and res["peak_rss_mb"] > 0
    assert res["dropped_episodes"] == dropped and res["n_episodes"] == len(kept)
    assert res["rewrite_adapter"] is None  # a ground-truth source loads no adapter
    assert all(len(v) == 5 for v in res["permutation_nulls"].values())
    assert (out / "probe_layers.png").stat().st_size > 10_000
    meta = pd.read_csv(out / "features" / "meta.csv")
    # vla: 2 prompts x (matched, text-only, prompt-swap); random-init: 2 prompts x matched
    assert len(meta) == 2 * len(kept) * (2 * 3 + 2)
    assert set(meta.variant) == {"matched", "text-only", "prompt-swap"}
    swap = meta[meta.variant == "prompt-swap"]
    assert (swap.frame_of_seed != swap.seed).all()


def _noise_frames(specs, frame_steps=(0,), progress=None):
    """Frames that say nothing about the target (faint noise around mid-grey)."""
    rng = np.random.default_rng(1)
    n = len(specs) * len(frame_steps)
    return (rng.integers(118, 138, (n, 96, 96, 3), dtype=np.uint8),
            [(i, t) for i in range(len(specs)) for t in frame_steps])


def test_a_position_spelt_in_the_command_reads_as_the_words(tmp_path, monkeypatch):
    import probing.data
    from probing import run

    monkeypatch.setattr(probing.data, "render_frames", _noise_frames)
    out = tmp_path / "out"
    res = run.run(run.Config(checkpoint="tiny", episodes=24, folds=3, bootstrap=50,
                             rewrite_source="oracle", permutations=20, random_init=False,
                             out=str(out)))
    summary = pd.DataFrame(res["summary"]).set_index("prompt")
    rew = "rewritten (oracle)"
    assert summary.loc[f"text-only (grey frame), {rew}", "accuracy"] >= 0.8
    assert summary.loc[rew, "reads"].startswith("the words"), summary.loc[rew, "reads"]
    assert summary.loc[f"prompt-swap, command's label, {rew}", "accuracy"] >= 0.8
    # the frames are noise: the null band holds chance, and the real probe is above it
    assert summary.loc[f"shuffled labels, {rew}", "ci_high"] < summary.loc[rew, "accuracy"]


def test_reads_says_scene_or_words_in_words():
    from types import SimpleNamespace as R

    from probing.run import reads

    def row(acc, lo, maj=0.4):
        return R(accuracy=acc, ci_low=lo, majority=maj)

    assert reads(row(0.45, 0.3), None, None, None).startswith("nothing above chance")
    assert reads(row(0.9, 0.8), None, None, None) == "unknown: controls not run"
    scene = reads(row(0.9, 0.8), row(0.4, 0.2), row(0.9, 0.8), row(0.1, 0.0))
    assert scene.startswith("the scene: the words alone are at chance")
    assert "text-only 40 %" in scene and "swap: image 90 % / command 10 %" in scene
    assert reads(row(1.0, 1.0), row(1.0, 1.0), row(0.3, 0.2), row(1.0, 1.0)).startswith(
        "the words: the swap follows the command")
    assert reads(row(0.9, 0.8), row(0.7, 0.5), row(0.8, 0.7), row(0.3, 0.2)).startswith(
        "the scene, and the words carry some")
    assert reads(row(0.9, 0.8), row(0.7, 0.5), row(0.5, 0.4), row(0.5, 0.4)).startswith(
        "both the scene and the words")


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
    assert res["episode_start"] == "grasped"
    assert res["n_examples"] + res["dropped_episodes"] == 12
