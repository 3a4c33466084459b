"""Tests for the pi0 backend on a tiny random-init model (no downloads, CPU, seconds)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from grounder.vla.base import ContinuousVLA, VLAError, WhiteBoxVLA, make_vla
from grounder.vla.pi0 import PI0VLA, load_pi0

LONG = " ".join(["pick up the red cube and place it on the green plate"] * 6)


@pytest.fixture(scope="module")
def vla() -> PI0VLA:
    torch.set_num_threads(1)  # tiny model: one thread is fastest on the shared cores
    return load_pi0(tiny=True)


@pytest.fixture(scope="module")
def images() -> np.ndarray:
    # one image repeated, off the model's 32x32 size so the resize path runs
    img = np.random.default_rng(0).integers(0, 256, (40, 48, 3), dtype=np.uint8)
    return np.stack([img] * 3)


def shared_noise(vla: PI0VLA, batch: int, seed: int = 1) -> np.ndarray:
    one = np.random.default_rng(seed).standard_normal(vla.noise_shape(1)[1:])
    return np.broadcast_to(one, vla.noise_shape(batch)).astype(np.float32)


def test_protocol_and_shapes(vla: PI0VLA, images: np.ndarray) -> None:
    assert isinstance(vla, ContinuousVLA) and isinstance(vla, WhiteBoxVLA)
    assert vla.noise_shape(3) == (3, vla.chunk_size, vla.max_action_dim)
    out = vla.act(images, ["open the drawer", "push the button", "close it"], seed=0)
    assert out.shape == (3, vla.chunk_size, 7) and out.dtype == np.float32
    assert np.isfinite(out).all()
    assert vla.describe()["continuous"] and vla.describe()["chunk_size"] == vla.chunk_size


def test_common_random_numbers(vla: PI0VLA, images: np.ndarray) -> None:
    cmds = ["pick up the red cube", "pick up the red cube", "open the top drawer"]
    noise = shared_noise(vla, 3)
    out = vla.sample_actions(images, cmds, noise)
    np.testing.assert_array_equal(out[0], out[1])  # same noise + same command
    assert np.abs(out[0] - out[2]).max() > 1e-3  # same noise, different command
    # and across calls / batch compositions (fixed-length padding)
    alone = vla.sample_actions(images[:1], cmds[:1], noise[:1])
    np.testing.assert_allclose(alone[0], out[0], atol=1e-6)
    # a 2-D noise is shared by every row
    np.testing.assert_array_equal(vla.sample_actions(images, cmds, noise[0]), out)


def test_different_lengths_padded(vla: PI0VLA, images: np.ndarray) -> None:
    cmds = ["a", "stack the small box on the large box then open the drawer"]
    noise = shared_noise(vla, 2, seed=5)
    both = vla.sample_actions(images[:2], cmds, noise)
    for i, c in enumerate(cmds):
        single = vla.sample_actions(images[:1], [c], noise[:1])
        np.testing.assert_allclose(single[0], both[i], atol=1e-6)
    inp = vla.prepare_inputs(images[:2], cmds)
    n_text = inp["attention_mask"].sum(1) - vla.num_image_tokens
    assert n_text[0] < n_text[1]  # short row is padded, masked out
    assert inp["input_ids"].shape[1] == vla.num_image_tokens + vla.max_prompt_tokens


def test_seed_reproducible(vla: PI0VLA, images: np.ndarray) -> None:
    cmds = ["put the blue block in the bowl"] * 2
    a = vla.act(images[:2], cmds, seed=7)
    np.testing.assert_array_equal(a, vla.act(images[:2], cmds, seed=7))
    assert np.abs(a - vla.act(images[:2], cmds, seed=8)).max() > 1e-3
    # act's seed is the documented generator: same as sample_actions on that draw
    noise = torch.randn(vla.noise_shape(2), generator=torch.Generator().manual_seed(7))
    np.testing.assert_array_equal(a, vla.sample_actions(images[:2], cmds, noise.numpy()))


def test_states(vla: PI0VLA, images: np.ndarray) -> None:
    cmds = ["open the drawer"]
    noise = shared_noise(vla, 1)
    none = vla.sample_actions(images[:1], cmds, noise)
    zeros = vla.sample_actions(images[:1], cmds, noise, states=np.zeros((1, 3)))
    ones = vla.sample_actions(images[:1], cmds, noise, states=np.ones((1, 3)))
    np.testing.assert_array_equal(none, zeros)  # None = zero state, padded
    assert np.abs(ones - none).max() > 1e-4
    with pytest.raises(VLAError, match="max_state_dim"):
        vla.sample_actions(images[:1], cmds, noise, states=np.zeros((1, 99)))


def test_unnorm_stats(vla: PI0VLA, images: np.ndarray) -> None:
    mean, std = np.arange(7.0), np.full(7, 2.0)
    normed = PI0VLA(vla.model, vla.tokenizer, unnorm_stats={"action": {"mean": mean, "std": std}})
    quant = PI0VLA(vla.model, vla.tokenizer, unnorm_stats={"q01": [-2] * 7, "q99": [2] * 7})
    noise = shared_noise(vla, 1)
    raw = vla.sample_actions(images[:1], ["open"], noise)
    np.testing.assert_allclose(
        normed.sample_actions(images[:1], ["open"], noise), raw * 2 + mean, rtol=1e-5
    )
    np.testing.assert_allclose(
        quant.sample_actions(images[:1], ["open"], noise), raw * 2, rtol=1e-5
    )
    with pytest.raises(VLAError, match="stats"):
        PI0VLA(vla.model, vla.tokenizer, unnorm_stats={"min": [0] * 7})


def test_truncation_warning(vla: PI0VLA, images: np.ndarray) -> None:
    assert len(vla.tokenizer(LONG, add_special_tokens=False)["input_ids"]) > 48
    before = vla.truncated_commands[LONG]
    with pytest.warns(UserWarning, match="truncated to 48"):
        vla.act(images[:1], [LONG], seed=0)
    assert vla.truncated_commands[LONG] == before + 1
    inp = vla.prepare_inputs(images[:1], [LONG])  # truncated to exactly the limit
    assert int(inp["attention_mask"].sum()) == vla.num_image_tokens + 48
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per command; short commands never warn
        vla.act(images[:2], [LONG, "open the drawer"], seed=0)
        vla.act(images[:1], ["open the drawer"], seed=0)
    assert vla.truncated_commands[LONG] == before + 3
    assert "open the drawer" not in vla.truncated_commands


def test_layer_modules_and_hooks(vla: PI0VLA, images: np.ndarray) -> None:
    mods = vla.layer_modules()
    n = vla.model.config.vlm_config.text_config.num_hidden_layers
    assert {"vision", "projector", *(f"llm.layer.{i}" for i in range(n))} <= set(mods)
    assert mods["llm.layer.0"] is vla.model.model.vlm.language_model.layers[0]
    cmds = ["pick up the red cube", "open the drawer", "a"]
    inp = vla.prepare_inputs(images, cmds)
    pos = inp["positions"]
    T = inp["input_ids"].shape[1]
    seen: dict[str, tuple[int, ...]] = {}

    def hook(name: str):
        def fn(_m, _i, out):
            h = out[0] if isinstance(out, tuple) else getattr(out, "last_hidden_state", out)
            seen[name] = tuple(h.shape)

        return fn

    handles = [mods[k].register_forward_hook(hook(k)) for k in ("llm.layer.0", "vision")]
    try:
        vla.forward_inputs(inp)
    finally:
        for h in handles:
            h.remove()
    assert seen["llm.layer.0"][:2] == (3, T)
    assert seen["vision"][0] == 3
    # positions: patches first, instruction inside the real text, last_prompt = last real token
    assert pos["patches"].shape == pos["instruction"].shape == (3, T)
    assert (pos["patches"].sum(1) == vla.num_image_tokens).all()
    assert not (pos["patches"] & pos["instruction"]).any()
    assert (pos["instruction"].sum(1) > 0).all()
    assert (pos["last_prompt"] == inp["attention_mask"].sum(1) - 1).all()
    ids = inp["input_ids"][1][pos["instruction"][1]].tolist()
    assert vla.tokenizer.decode(ids) == "open the drawer"


def test_bad_inputs(vla: PI0VLA, images: np.ndarray) -> None:
    with pytest.raises(VLAError, match="RGB"):
        vla.act(np.zeros((2, 32, 32, 4), np.uint8), ["a", "b"])
    with pytest.raises(VLAError, match="uint8"):
        vla.act(np.zeros((1, 32, 32, 3), np.float32), ["a"])
    with pytest.raises(VLAError, match="commands"):
        vla.act(images[:2], ["only one"])
    with pytest.raises(VLAError, match="noise"):
        vla.sample_actions(images[:1], ["a"], np.zeros((1, vla.chunk_size, 7)))


def test_missing_checkpoint() -> None:
    with pytest.raises(VLAError, match="not found") as e:
        load_pi0("/nonexistent/pi0_checkpoint")
    assert "\n" not in str(e.value)
    with pytest.raises(VLAError, match="tiny=True"):
        load_pi0(None)


def test_registry_and_pi05() -> None:
    v = make_vla("pi0", tiny=True, variant="pi05", action_dim=5)
    assert isinstance(v, PI0VLA) and v.variant == "pi05" and v.max_prompt_tokens == 200
    img = np.zeros((2, 32, 32, 3), np.uint8)
    noise = np.random.default_rng(0).standard_normal(v.noise_shape(1)[1:]).astype(np.float32)
    out = v.sample_actions(img, ["open the drawer"] * 2, noise, states=np.full((2, 2), 0.3))
    assert out.shape == (2, v.chunk_size, 5)
    np.testing.assert_array_equal(out[0], out[1])
    inp = v.prepare_inputs(img[:1], ["open the drawer"], states=np.full((1, 2), 0.3))
    text = v.tokenizer.decode(inp["input_ids"][0][inp["attention_mask"][0].bool()][16:])
    assert text.startswith("<bos>Task: open the drawer, State: ") and text.endswith(";\nAction: ")


def test_local_checkpoint_roundtrip(vla: PI0VLA, images: np.ndarray, tmp_path) -> None:
    vla.model.save_pretrained(tmp_path)
    vla.tokenizer.save_pretrained(tmp_path)
    # dataset stats as PI0Processor.save_pretrained writes them
    (tmp_path / "processor_config.json").write_text(
        '{"actions_mean": [1, 1, 1, 1, 1, 1, 1], "actions_std": [3, 3, 3, 3, 3, 3, 3]}'
    )
    loaded = load_pi0(str(tmp_path))
    assert loaded.checkpoint == str(tmp_path) and loaded.describe()["unnorm"] == "mean_std"
    noise = shared_noise(vla, 1)
    raw = vla.sample_actions(images[:1], ["open the drawer"], noise)
    got = loaded.sample_actions(images[:1], ["open the drawer"], noise)
    np.testing.assert_allclose(got, raw * 3 + 1, rtol=1e-5, atol=1e-5)
