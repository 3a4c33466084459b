"""Concept erasure: the label is at chance on held-out features after erasure, the edit hook
is removable (outputs restored bit for bit), cached decoding erases what a full recompute
erases, and the CLI fails in one line."""

from __future__ import annotations

import copy
import json

import numpy as np
import pandas as pd
import pytest

from probing.erase import (
    EraseError,
    PositionalEraser,
    erase_offsets,
    erased_probe_accuracy,
    erased_vla,
    fit_eraser,
    positions_of,
)
from probing.patch import capture_states
from probing.probes import outer_folds

LABELS = np.array(["left", "center", "right"])
COMMANDS = ["put the carrot on the green board on the left",
            "put the carrot on the yellow board on the right",
            "put the carrot on the blue board on the middle"] * 4


@pytest.fixture(scope="module")
def images():
    return np.random.default_rng(0).integers(0, 256, (12, 96, 96, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def encoded():
    rng = np.random.default_rng(0)
    n, d = 240, 24
    y = LABELS[rng.integers(0, 3, n)]
    X = rng.normal(size=(n, d))
    X[:, :4] += 3.0 * (y[:, None] == LABELS[None]).repeat(2, 1)[:, :4]  # y linearly encoded
    X[:, 4:8] += 2.0 * X[:, :4]  # and mixed into correlated directions
    return X, y, np.repeat(np.arange(n // 2), 2)  # two frames per episode


@pytest.mark.parametrize("method", ["leace", "mean"])
def test_erasure_leaves_the_label_at_chance_on_held_out_features(encoded, method):
    X, y, groups = encoded
    folds = outer_folds(y, groups, 4, 0)
    res = erased_probe_accuracy(X, y, groups, folds, method=method, n_boot=300)
    assert res["before"] > 0.95  # the label is there to erase
    lo, hi = res["after_ci"]
    assert res["after"] < res["majority"] + 0.1 and lo <= res["majority"] + 0.05, res
    # on its own fitting data the eraser makes the class means equal
    e = fit_eraser(X, y, method)
    Z = e.numpy(X)
    means = np.stack([Z[y == c].mean(0) for c in LABELS])
    np.testing.assert_allclose(means - means.mean(0), 0.0, atol=1e-4)


def test_eraser_errors():
    X = np.random.default_rng(0).normal(size=(10, 4))
    with pytest.raises(EraseError, match="unknown erasure method 'pca'; choose one of leace, "
                                         "mean"):
        fit_eraser(X, ["a", "b"] * 5, "pca")
    with pytest.raises(EraseError, match="at least two classes"):
        fit_eraser(X, ["a"] * 10)
    with pytest.raises(EraseError, match="unknown erasure positions 'all'"):
        erase_offsets("all", np.array([5]), np.array([9]))


def _positional(vla, images, layer="llm.layer.0"):
    y = np.array([c.split()[-1] for c in COMMANDS])
    prefix = vla.greedy_prefix(images, COMMANDS)
    _, states = capture_states(vla, images, COMMANDS, prefix, [layer])
    start, _, last = positions_of(vla, images, COMMANDS)
    rows = list(states[layer])
    pe = PositionalEraser.fit(rows, y, start, last, erase_offsets("text", start, last),
                              "leace", min_states=3)
    return pe, rows, y, start, last


def test_positional_eraser_erases_every_offset(vla, images):
    pe, rows, y, start, last = _positional(vla, images)
    assert 0 in pe.erasers and max(pe.erasers) == 6 and min(pe.erasers) < -5
    for off in (0, -3, 2):
        Z = np.stack([pe.erase_row(r, lp, [lp + off])[0] for r, lp in zip(rows, last)])
        means = np.stack([Z[y == c].mean(0) for c in np.unique(y)])
        np.testing.assert_allclose(means - means.mean(0), 0.0, atol=1e-3)


def test_removing_the_edit_hook_restores_outputs_bit_for_bit(vla, images):
    pe, *_ = _positional(vla, images)
    prefix = vla.greedy_prefix(images, COMMANDS)
    before = vla.action_distributions(images, COMMANDS, prefix)
    acts = vla.act(images, COMMANDS)
    erased = erased_vla(vla, "llm.layer.0", pe)
    during = erased.action_distributions(images, COMMANDS, prefix)
    assert np.abs(during - before).max() > 1e-4  # the erasure changes the model's output
    np.testing.assert_array_equal(vla.action_distributions(images, COMMANDS, prefix), before)
    np.testing.assert_array_equal(vla.act(images, COMMANDS), acts)
    assert erased.describe()["edit"].startswith("erase (leace) llm.layer.0")


def test_cached_decoding_erases_what_a_full_recompute_erases(vla, images):
    pe, *_ = _positional(vla, images)
    recompute = copy.copy(vla)
    recompute.use_cache = False
    cached = erased_vla(vla, "llm.layer.0", pe).greedy_prefix(images, COMMANDS)
    full = erased_vla(recompute, "llm.layer.0", pe).greedy_prefix(images, COMMANDS)
    np.testing.assert_array_equal(cached, full)


def _fake_frames(specs, frame_steps=(0,), progress=None):
    """Frames without the simulator: each image encodes its target's position."""
    rng = np.random.default_rng(0)
    images, index = [], []
    slot = {"left": 0, "center": 1, "right": 2}
    for i, spec in enumerate(specs):
        for t in frame_steps:
            im = rng.integers(0, 60, (96, 96, 3), dtype=np.uint8)
            k = slot[spec.target.position]
            im[:, 32 * k:32 * (k + 1)] = 250
            images.append(im)
            index.append((i, t))
    return np.stack(images), index


def _cli(args, capsys):
    from probing import erase

    try:
        rc = erase.main(args)
    except SystemExit as err:
        rc = err.code
    return rc, capsys.readouterr()


@pytest.mark.parametrize(("args", "needle"), [
    (["--label", "size"], "unknown label 'size'; choose one of target, position, colour, shape"),
    (["--method", "pca"], "unknown erasure method 'pca'; choose one of leace, mean"),
    (["--erase-at", "all"], "unknown erasure positions 'all'; choose one of text, last_prompt"),
    (["--source", "prior"], "--source 'prior': erasure runs default"),
    (["--source", "truth:size"], "unknown truth dimension 'size'"),
    (["--layer", "llm.layer.5"], "unknown layer 'llm.layer.5'; available: vision, projector, "
                                 "llm.layer.0..1"),
    (["--layer", "language_model.model.nope"], "unknown layer 'language_model.model.nope'; "
                                               "available: vision, projector, llm.layer.0..1, "
                                               "or any named_modules() path"),
    (["--layer", "vision"], "layer 'vision' sees only the image"),
    (["--episodes", "2"], "2 episodes is fewer than the 4 cross-validation folds"),
])
def test_cli_bad_input_is_one_line_exit_2(args, needle, tmp_path, capsys, monkeypatch):
    import probing.data

    monkeypatch.setattr(probing.data, "render_frames", _fake_frames)
    out = tmp_path / "out"
    rc, cap = _cli(["--checkpoint", "tiny", "--rollouts", "0", *args, "--out", str(out)],
                   capsys)
    assert rc == 2
    errors = [ln for ln in cap.err.splitlines() if "error:" in ln]
    assert len(errors) == 1 and needle in errors[0], cap.err
    assert not out.exists()


def test_cli_erases_position_to_the_majority_class(tmp_path, capsys, monkeypatch):
    import probing.data

    monkeypatch.setattr(probing.data, "render_frames", _fake_frames)
    out = tmp_path / "out"
    rc, cap = _cli(["--checkpoint", "tiny", "--episodes", "24", "--frames", "0",
                    "--rollouts", "0", "--folds", "3", "--bootstrap", "200",
                    "--out", str(out)], capsys)
    assert rc == 0, cap.err
    res = json.loads((out / "erase_results.json").read_text())
    probe = pd.DataFrame(res["probe"]).set_index("position")
    assert set(probe.index) == {"last_prompt", "instruction"}
    last = probe.loc["last_prompt"]
    assert last.before > 0.8  # the fake frames put the position in the states
    assert last.after <= last.majority + 0.15 and last.after_low <= last.majority
    assert res["kl_mean"] > 0 and res["layer"].startswith("llm.layer.")
    assert (out / "erase_effect.png").stat().st_size > 5_000
    assert "held-out probe accuracy" in cap.out


@pytest.mark.slow
def test_cli_closed_loop_in_the_simulator(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "probing.erase", "--checkpoint", "tiny",
                           "--episodes", "8", "--frames", "0", "--folds", "2",
                           "--rollouts", "2", "--max-steps", "3", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    runs = pd.read_csv(out / "erase_closed_loop.csv")
    assert runs.groupby("variant").size().to_dict() == {"erased": 2, "unerased": 2}
    success = pd.read_csv(out / "erase_success.csv")
    assert "erased - unerased" in set(success.row)
