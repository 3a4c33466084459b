"""A MiniVLA that reads the robot state: one token after the patches, a learned token
when the state is missing, states normalised by ``norm_stats[key]["proprio"]``."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grounder.vla.action_tokens import compute_state_stats, normalize_states
from grounder.vla.base import VLAError
from grounder.vla.minivla import build_tiny_minivla, load_minivla
from grounder.vla.minivla.modeling import with_state_input
from grounder.vla.token_backend import OpenVLAFormatVLA, resize_normalize

COMMANDS = ["put the carrot on the red board on the left"] * 3


def _inputs(vla, n=3, seed=0):
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 256, (n, 96, 96, 3), dtype=np.uint8)
    states = rng.uniform(0, 0.3, (n, 4)).astype(np.float32)
    return images, states, vla.prepare_inputs(images, COMMANDS[:n])


@pytest.fixture(scope="module")
def vla():
    torch.set_num_threads(1)
    backend = load_minivla(tiny=True, tiny_state_dim=4)
    # a random-init state projector is near zero: make the state matter to the logits
    torch.manual_seed(1)
    for p in backend.model.state_projector.parameters():
        torch.nn.init.normal_(p, std=1.0)
    return backend


def _logits(vla, inputs, states):
    with torch.no_grad():
        return vla.model(input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"],
                         pixel_values=inputs["pixel_values"], states=states).logits


def test_the_state_is_one_more_token_and_changes_the_logits(vla) -> None:
    images, states, inputs = _inputs(vla)
    assert vla.reads_states and vla.n_state_tokens == 1
    normed = vla._state_tensor(states, 3)
    with_state = _logits(vla, inputs, normed)
    missing = _logits(vla, inputs, None)
    n_patches = int(inputs["positions"]["patches"][0].sum())
    assert with_state.shape[1] == inputs["input_ids"].shape[1] + n_patches + 1
    assert (with_state - missing).abs().max() > 1e-3
    # a NaN row is the missing-state token; the other rows keep their state
    partial = normed.clone()
    partial[1] = float("nan")
    mixed = _logits(vla, inputs, partial)
    torch.testing.assert_close(mixed[1], missing[1])
    torch.testing.assert_close(mixed[0], with_state[0])


def test_act_with_states_is_batch_invariant_and_cache_exact(vla) -> None:
    images, states, _ = _inputs(vla)
    batched = vla.act(images, COMMANDS, states=states)
    single = np.concatenate([vla.act(images[i:i + 1], COMMANDS[i:i + 1],
                                     states=states[i:i + 1]) for i in range(3)])
    np.testing.assert_allclose(batched, single, atol=1e-5)
    vla.use_cache = False
    try:
        recomputed = vla.act(images, COMMANDS, states=states)
    finally:
        vla.use_cache = True
    np.testing.assert_array_equal(recomputed, vla.act(images, COMMANDS, states=states))
    # the prompt positions the probes read account for the state token
    _, _, inputs = _inputs(vla)
    last = inputs["positions"]["last_prompt"]
    out = vla.forward_inputs(inputs)
    assert int(last.max()) == out.logits.shape[1] - 1


def test_states_of_the_wrong_shape_are_a_clear_error(vla) -> None:
    images, states, _ = _inputs(vla)
    with pytest.raises(VLAError, match=r"states must be \(B=3, 4\)"):
        vla.act(images, COMMANDS, states=states[:, :3])
    with pytest.raises(VLAError, match="states must be"):
        vla.act(images, COMMANDS, states=states[:2])


def test_a_model_that_reads_states_needs_their_statistics() -> None:
    model, tokenizer = build_tiny_minivla(0, state_dim=4)
    del model.config.norm_stats["vlg_suite"]["proprio"]
    cfg = model.config
    with pytest.raises(VLAError, match="no proprio statistics"):
        OpenVLAFormatVLA(model, tokenizer, resize_normalize(96, cfg.image_mean, cfg.image_std),
                         norm_stats=cfg.norm_stats, vocab_size=cfg.text_config.vocab_size)


def test_a_vla_without_a_state_input_ignores_states() -> None:
    plain = load_minivla(tiny=True)
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (3, 96, 96, 3), dtype=np.uint8)
    assert not plain.reads_states
    np.testing.assert_array_equal(plain.act(images, COMMANDS, states=np.zeros((3, 4))),
                                  plain.act(images, COMMANDS))


def test_with_state_input_adds_a_projector_and_keeps_every_other_weight() -> None:
    model, _ = build_tiny_minivla(0)
    extended = with_state_input(model)
    assert extended.config.state_dim == 4 and model.config.state_dim == 0
    old = dict(model.named_parameters())
    new = dict(extended.named_parameters())
    assert set(new) - set(old) and all(k.startswith("state_projector.") for k in set(new) - set(old))
    assert all(torch.equal(old[k], new[k]) for k in old)


def test_states_are_scaled_between_the_data_min_and_max_and_nan_stays_missing() -> None:
    data = np.array([[0.0, 0.1], [0.2, 0.5], [0.1, 0.3]])
    stats = {"d": {"proprio": compute_state_stats(np.vstack([data, [[np.nan, 1.0]]]))}}
    assert stats["d"]["proprio"]["max"] == [0.2, 0.5]  # the NaN row is left out
    out = normalize_states(np.array([[0.0, 0.5], [0.1, 0.3], [0.4, np.nan]]), stats)
    np.testing.assert_allclose(out[:2], [[-1.0, 1.0], [0.0, 0.0]], atol=1e-12)
    assert out[2, 0] == 1.0 and np.isnan(out[2, 1])
    with pytest.raises(ValueError, match="no robot states"):
        compute_state_stats(np.full((3, 2), np.nan))


def test_with_extra_layers_acts_exactly_as_before_and_keeps_every_weight(tmp_path) -> None:
    """The grown model's new decoder layers are the identity at init: the logits equal the
    original's, every old weight is kept, and the grown checkpoint reloads as saved."""
    from grounder.vla.minivla.modeling import MiniVLAForActionPrediction, with_extra_layers

    model, _ = build_tiny_minivla(0)
    grown = with_extra_layers(model, 2)
    layers = model.config.text_config.num_hidden_layers
    assert grown.config.text_config.num_hidden_layers == layers + 2
    old, new = dict(model.named_parameters()), dict(grown.named_parameters())
    assert all(torch.equal(old[k], new[k]) for k in old)
    added = set(new) - set(old)
    assert added and all(k.startswith("language_model.model.layers.") for k in added)
    assert any(new[k].abs().sum() > 0 for k in added)  # not all zero: the layers can learn
    rng = np.random.default_rng(0)
    pixels = torch.from_numpy(rng.normal(size=(2, 3, 96, 96)).astype(np.float32))
    ids = torch.from_numpy(rng.integers(3, 50, (2, 7)))
    with torch.no_grad():
        before = model(input_ids=ids, pixel_values=pixels).logits
        after = grown(input_ids=ids, pixel_values=pixels).logits
    torch.testing.assert_close(after, before, rtol=0, atol=1e-6)
    grown.save_pretrained(tmp_path)
    reloaded = MiniVLAForActionPrediction.from_pretrained(tmp_path)
    with torch.no_grad():
        torch.testing.assert_close(reloaded(input_ids=ids, pixel_values=pixels).logits, after)
    with pytest.raises(ValueError, match="n_layers"):
        with_extra_layers(model, 0)
