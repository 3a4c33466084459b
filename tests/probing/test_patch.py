"""Activation patching: own states change nothing (exactly), B's states everywhere give B's
distribution, misaligned commands are refused in one line, and the model is left as it was."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grounder.vla.minivla import load_minivla
from probing.patch import (
    PatchError,
    _index,
    capture_states,
    group_positions,
    patch_sweep,
    patched_distributions,
    recovered_table,
)

# the tiny tokenizer splits "green" and "yellow" into three tokens each, "blue" too, and
# "left"/"right"/"middle" are one token: every B aligns with A token for token
A = ["put the carrot on the green board on the left"] * 3
B = ["put the carrot on the yellow board on the right",
     "put the carrot on the blue board on the middle",
     "put the carrot on the green board on the right"]
LAYERS = ["llm.layer.0", "llm.layer.1"]


@pytest.fixture(scope="module")
def vla():
    torch.set_num_threads(1)
    return load_minivla(tiny=True)


@pytest.fixture(scope="module")
def images():
    return np.random.default_rng(0).integers(0, 256, (3, 96, 96, 3), dtype=np.uint8)


def _all_layers(vla, images, source, group):
    """Patch every layer at once with ``source``'s states at ``group``."""
    prefix = vla.greedy_prefix(images, A)
    p_a = vla.action_distributions(images, A, prefix)
    p_src, states = capture_states(vla, images, source, prefix, LAYERS)
    index = _index(group_positions(vla, images, A, source, group))
    patched = patched_distributions(vla, images, A, prefix,
                                    {n: (states[n], index) for n in LAYERS})
    return p_a, p_src, patched


def test_patching_with_own_states_changes_nothing_exactly(vla, images):
    for group in ("instruction", "last_prompt", "patches", "all"):
        p_a, _, patched = _all_layers(vla, images, A, group)
        np.testing.assert_array_equal(patched, p_a)
    rows = patch_sweep(vla, images, A, A, groups="instruction,last_prompt,patches,all")
    assert (rows.kl_ab == 0).all() and (rows.kl_patched == 0).all()
    assert rows.recovered.isna().all()  # nothing to recover: not a fake 0 or 1


def test_patching_all_layers_from_b_reproduces_b(vla, images):
    p_a, p_b, patched = _all_layers(vla, images, B, "all")
    assert np.abs(p_a - p_b).max() > 1e-5  # the commands act differently (a tiny random model)
    np.testing.assert_array_equal(patched, p_b)


def test_sweep_heat_map_values(vla, images):
    prefix = vla.greedy_prefix(images, A)
    before = vla.action_distributions(images, A, prefix)
    rows = patch_sweep(vla, images, A, B, groups=["instruction", "last_prompt", "patches",
                                                  "all"])
    assert len(rows) == len(LAYERS) * 4 * 3 and (rows.kl_ab > 0).all()
    table = recovered_table(rows)
    assert list(table.index) == LAYERS
    assert list(table.columns) == ["instruction", "last_prompt", "patches", "all"]
    np.testing.assert_allclose(table["all"], 1.0, atol=1e-9)  # the upper bound, every layer
    # patches precede the prompt: in a causal model B's states there are A's
    np.testing.assert_array_equal(table["patches"], 0.0)
    # the last layer's instruction states reach no later position's logits
    assert table.loc["llm.layer.1", "instruction"] == 0.0
    assert table.loc["llm.layer.0", "instruction"] > 0.05
    # the edit hooks are gone: the model computes what it did before
    np.testing.assert_array_equal(vla.action_distributions(images, A, prefix), before)


def test_misaligned_or_bad_input_is_refused_in_one_line(vla, images):
    red = ["put the carrot on the red board on the left"] * 3  # "red" is two tokens
    with pytest.raises(PatchError, match=r"observation 0: .* tokenise to 12 and 11 "
                                         r"instruction tokens"):
        patch_sweep(vla, images, A, red, groups="instruction")
    rows = patch_sweep(vla, images, A, red, groups="last_prompt,patches")  # these align
    assert set(rows.group) == {"last_prompt", "patches"}
    with pytest.raises(PatchError, match="unknown position group 'prompt'; choose from "
                                         "instruction, last_prompt, patches, all"):
        patch_sweep(vla, images, A, B, groups="prompt")
    with pytest.raises(PatchError, match="sequences of 96 and 95 tokens"):
        patch_sweep(vla, images, A, red, groups="all")

    class Plain:
        name = "plain"

    with pytest.raises(PatchError, match="needs an OpenVLA-format .* 'plain' is not one"):
        patch_sweep(Plain(), images, A, B)
