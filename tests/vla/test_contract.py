"""Contract tests over every backend that can be built offline (tiny random-init models)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from serving import served

from grounder.vla.base import (
    ContinuousVLA,
    TokenActionVLA,
    UnknownBackendError,
    VLAError,
    WhiteBoxVLA,
    available_backends,
    make_vla,
)

# Every registered backend, built offline. ``openvla`` is covered by test_openvla.py, which
# proves a remote-code OpenVLA-layout checkpoint equals the MiniVLA backend output for
# output; ``remote`` serves a tiny MiniVLA from a real server subprocess.
# The shipped MiniVLA versions run the same contract as the tiny random-init ones.
OFFLINE = {"minivla": dict(tiny=True), "pi0": dict(tiny=True), "remote": None,
           "minivla:state": dict(tiny=True, tiny_state_dim=4),
           "minivla:shipped": dict(), "minivla:minivla-v1": dict(checkpoint="minivla-v1"),
           "minivla:minivla-v2": dict(checkpoint="minivla-v2")}


@pytest.fixture(scope="module", params=sorted(OFFLINE))
def vla(request):
    if request.param == "remote":
        with served("minivla", "--arg", "tiny=true") as server:
            client = make_vla("remote", host="127.0.0.1", port=server.port, timeout=60.0)
            yield client
            client.close()
        return
    yield make_vla(request.param.split(":")[0], **OFFLINE[request.param])


def _batch(n=3, seed=0):
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 256, (n, 128, 128, 3), dtype=np.uint8)
    commands = ["put the carrot on the red board on the left", "put carrot on wifi sign",
                "place the carrot on the middle board"][:n]
    return images, commands


def test_registry_lists_backends_and_rejects_unknown():
    assert {"minivla", "openvla", "pi0", "remote"} <= set(available_backends())
    with pytest.raises(UnknownBackendError, match="choose one of"):
        make_vla("gpt5-vla")


def test_act_shape_dtype_and_determinism(vla):
    images, commands = _batch()
    a = vla.act(images, commands, seed=3)
    b = vla.act(images, commands, seed=3)
    expected = (3, vla.action_dim) if vla.chunk_size == 1 else (3, vla.chunk_size, vla.action_dim)
    assert a.shape == expected and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    assert np.isfinite(a).all()


def test_batched_equals_one_at_a_time(vla):
    images, commands = _batch()
    batched = vla.act(images, commands, seed=1)
    single = np.concatenate([vla.act(images[i:i + 1], commands[i:i + 1], seed=1)
                             for i in range(3)])
    if isinstance(vla, ContinuousVLA):
        pytest.skip("noise is drawn per call for the whole batch")
    np.testing.assert_allclose(batched, single, atol=1e-5)


def test_bad_images_and_batches_are_clear_errors(vla):
    images, commands = _batch()
    with pytest.raises(VLAError, match="RGB"):
        vla.act(images[..., :2], commands)
    with pytest.raises(VLAError, match="uint8"):
        vla.act(images.astype(np.float32), commands)
    with pytest.raises(VLAError, match="commands"):
        vla.act(images, commands[:2])


def test_capabilities(vla):
    images, commands = _batch()
    if isinstance(vla, TokenActionVLA):
        probs = vla.action_distributions(images, commands)
        assert probs.shape == (3, vla.action_dim, len(vla.bin_centers()))
        np.testing.assert_allclose(probs.sum(-1), 1.0, atol=1e-5)
        # The greedy prefix is the argmax chain of the distributions it conditions.
        prefix = vla.greedy_prefix(images, commands)
        assert prefix.shape == (3, vla.action_dim)
        forced = vla.action_distributions(images, commands, prefix)
        np.testing.assert_allclose(forced, probs, atol=1e-6)
        if isinstance(vla, TokenActionVLA) and hasattr(vla, "tokens_to_bins"):
            # OpenVLA-format backends choose the argmax *token* (as predict_action); every
            # bin but the last holds one token (the last holds two), so the chosen bin
            # beats every one-token bin, while the doubled last bin may still be larger.
            bins = vla.tokens_to_bins(prefix)
            chosen = np.take_along_axis(forced, bins[..., None], -1)[..., 0]
            assert (chosen >= forced[..., :-1].max(-1) - 1e-7).all()
    if isinstance(vla, ContinuousVLA):
        noise = np.random.default_rng(0).standard_normal(vla.noise_shape(3)).astype(np.float32)
        a = vla.sample_actions(images, commands, noise)
        b = vla.sample_actions(images, commands, noise)
        np.testing.assert_array_equal(a, b)
    if isinstance(vla, WhiteBoxVLA):
        mods = vla.layer_modules()
        assert {"vision", "projector", "llm.layer.0"} <= set(mods)
        seen = []
        h = mods["llm.layer.0"].register_forward_hook(lambda m, i, o: seen.append(1))
        try:
            vla.forward_inputs(vla.prepare_inputs(images, commands))
        finally:
            h.remove()
        assert seen


def test_teacher_forced_distributions_equal_step_by_step_generation():
    vla = make_vla("minivla", tiny=True)
    images, commands = _batch()
    greedy = vla._decode_tokens(images, commands, 0.0, None)
    tf = vla.action_distributions(images, commands, prefix_tokens=greedy)
    pixel_values = vla.image_transform(images)
    rows, _ = vla.prompt_ids(commands)
    for b in range(3):
        for d in range(vla.action_dim):
            seq = rows[b] + greedy[b, :d].tolist()
            with torch.no_grad():
                out = vla.model(input_ids=torch.tensor([seq]), pixel_values=pixel_values[b:b + 1])
            step = vla._centre_probs(out.logits[:, -1]).double().numpy()[0]
            np.testing.assert_allclose(tf[b, d], step, atol=1e-5)
            # and greedy decoding is the argmax token of those logits (as predict_action)
            first = vla.actions.first_id
            token_argmax = out.logits[0, -1, first: vla.actions.vocab_size].argmax()
            assert greedy[b, d] == first + int(token_argmax)


def test_different_commands_change_token_distributions():
    vla = make_vla("minivla", tiny=True)
    images, _ = _batch(2)
    prefix = vla._decode_tokens(images[:1], ["put the carrot on the red board"], 0.0, None)
    p = vla.action_distributions(images[:1].repeat(2, 0), ["put the carrot on the red board",
                                                           "put carrot on wifi sign"],
                                 prefix_tokens=prefix.repeat(2, 0))
    assert np.abs(p[0] - p[1]).sum() > 1e-4


def test_cached_decoding_equals_full_recompute():
    vla = make_vla("minivla", tiny=True)
    with torch.no_grad():
        vla.model.language_model.lm_head.weight.mul_(50.0)  # peaky, weight-sensitive argmax
    images, commands = _batch()
    cached = vla._decode_tokens(images, commands, 0.0, None)
    full = vla._decode_tokens_recompute(images, commands, 0.0, None)
    np.testing.assert_array_equal(cached, full)
    assert len(np.unique(cached)) > 1
    a = vla._decode_tokens(images, commands, 1.0, torch.Generator().manual_seed(0))
    b = vla._decode_tokens_recompute(images, commands, 1.0, torch.Generator().manual_seed(0))
    np.testing.assert_array_equal(a, b)
