"""grounder.vla.check flags a VLA that ignores its image or its word order, or batches
wrongly, and says so with exit status 1; bad input is one line and exit status 2."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grounder.vla import base
from grounder.vla.check import (
    Config,
    blank_images_inside,
    check_vla,
    main,
    shuffle_words,
    to_frame,
)
from grounder.vla.minivla import load_minivla

COMMANDS = ["put the carrot on the red board on the left",
            "put the carrot on the blue board on the right",
            "put the carrot on the green board on the middle",
            "put the carrot on the yellow board on the left"]


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def images():
    return np.random.default_rng(0).integers(0, 256, (4, 96, 96, 3), dtype=np.uint8)


def verdicts(results):
    return {r.check: r.passed for r in results}


def test_tiny_minivla_consumes_image_and_command(images):
    results = check_vla(load_minivla(tiny=True), images, COMMANDS, Config(out=None))
    v = verdicts(results)
    assert v["vision: blank frame"] and v["vision: shuffled frames"]
    assert v["language: empty command"]
    assert all(v[k] for k in v if k.startswith(("batch", "un-normalisation", "token")))


def test_image_blanking_wrapper_fails_vision(images):
    results = check_vla(blank_images_inside(load_minivla(tiny=True)), images, COMMANDS, Config(out=None))
    v = verdicts(results)
    assert not v["vision: blank frame"] and not v["vision: shuffled frames"]
    assert v["language: empty command"]  # only the image is lost
    row = next(r for r in results if r.check == "vision: blank frame")
    assert row.value == 0.0 and "ignores its image" in row.words


def test_cli_exit_1_on_the_blind_wrapper_and_writes_table(images, tmp_path, monkeypatch,
                                                          capsys):
    monkeypatch.setitem(base._REGISTRY, "blind_minivla",
                        lambda **kw: blank_images_inside(load_minivla(tiny=True)))
    obs = tmp_path / "obs.npz"
    np.savez(obs, images=images, commands=np.array(COMMANDS))
    rc = main(["--vla", "blind_minivla", "--checkpoint", "tiny", "--observations", str(obs),
               "--out", str(tmp_path / "out")])
    assert rc == 1
    out = capsys.readouterr().out
    assert "FAILED: vision: blank frame, vision: shuffled frames" in out
    import pandas as pd

    df = pd.read_csv(tmp_path / "out" / "vla_check.csv")
    assert list(df.columns) == ["check", "value", "threshold", "pass", "words"]
    assert (tmp_path / "out" / "vla_check.png").stat().st_size > 0


def test_bag_of_words_and_batch_dependent_backends_fail():
    from tiny_backends import TinyTokenVLA

    class BatchDependent(TinyTokenVLA):
        """Rows leak into each other: distributions depend on the batch they are in."""

        def action_distributions(self, images, commands, prefix_tokens=None):
            p = super().action_distributions(images, commands, prefix_tokens)
            p = p + 1e-2 * p.mean(0, keepdims=True)
            return p / p.sum(-1, keepdims=True)

    imgs = np.random.default_rng(1).integers(0, 256, (4, 32, 32, 3), dtype=np.uint8)
    v = verdicts(check_vla(TinyTokenVLA(), imgs, COMMANDS, Config(out=None)))
    # the tiny backend hashes a bag of words: word order cannot matter
    assert not v["language: shuffled words"] and v["language: empty command"]
    assert v["vision: blank frame"] and v["batch invariance (distributions)"]
    assert not v["un-normalisation key"]  # it reports no dataset statistics
    v = verdicts(check_vla(BatchDependent(), imgs, COMMANDS, Config(out=None)))
    assert not v["batch invariance (distributions)"]


def test_continuous_backend_under_common_noise():
    from tiny_backends import TinyContinuousVLA

    class Blind(TinyContinuousVLA):
        def sample_actions(self, images, commands, noise, *, states=None):
            return super().sample_actions(np.zeros_like(images), commands, noise,
                                          states=states)

    imgs = np.random.default_rng(2).integers(0, 256, (3, 32, 32, 3), dtype=np.uint8)
    cfg = Config(out=None, noise_draws=4)
    df = to_frame(check_vla(TinyContinuousVLA(), imgs, COMMANDS[:3], cfg)).set_index("check")
    assert df.loc["vision: blank frame", "pass"] and df.loc["language: empty command", "pass"]
    assert "batch invariance (sample_actions)" in df.index
    df = to_frame(check_vla(Blind(), imgs, COMMANDS[:3], cfg)).set_index("check")
    assert not df.loc["vision: blank frame", "pass"]


def test_shuffle_words():
    rng = np.random.default_rng(0)
    out = shuffle_words("put carrot on exit sign", rng)
    assert out != "put carrot on exit sign" and sorted(out.split()) == sorted(
        "put carrot on exit sign".split())
    assert shuffle_words("go go", rng) == "go go"


@pytest.mark.parametrize("argv, message", [
    (["--vla", "gpt"], "unknown VLA backend 'gpt'; choose one of minivla"),
    (["--checkpoint", "/nonexistent/minivla"], "no VLA checkpoint at /nonexistent/minivla"),
    (["--checkpoint", "tiny", "--observations", "/nonexistent.npz"],
     "no observations file /nonexistent.npz"),
    (["--episodes", "1"], "--episodes must be >= 2, got 1"),
    (["--noise-draws", "0"], "--noise-draws must be >= 1, got 0"),
])
def test_bad_input_is_one_line_exit_2(argv, message, capsys):
    try:  # the parser's checks exit 2; the run's own input errors return 2
        code = main([*argv, "--out", ""])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("python -m grounder.vla.check: error: ") and message in err
    assert len(err.splitlines()) == 1


@pytest.mark.slow
def test_shipped_minivla_passes_every_check(tmp_path):
    # Its run time (under a minute on an idle 2-core machine) is what the check prints and
    # records, not asserted here: on a loaded machine it is not a property of the code.
    from grounder.vla.check import run

    df = run(Config(out=str(tmp_path)))
    assert df["pass"].all(), df[~df["pass"]].to_string()
    assert df.attrs["observations"] == 6 and df.attrs["seconds"] > 0
