"""OpenVLA's action discretisation and (un)normalisation, on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from grounder.vla.action_tokens import (
    ActionTokenizer,
    compute_norm_stats,
    normalize_actions,
    openvla_prompt,
    unnormalize_actions,
)


def test_prompt_is_openvlas_lower_cased():
    assert openvla_prompt("Put Carrot on Wifi sign") == (
        "In: What action should the robot take to put carrot on wifi sign?\nOut:")


def test_extremes_map_to_the_last_ids_in_reverse_order():
    tok = ActionTokenizer(vocab_size=32000)
    ids = tok.encode(np.array([-1.0, 1.0, 0.0]))
    assert ids[0] == 31999  # digitize(-1) = 1 -> 32000 - 1
    assert ids[1] == 31744  # digitize(1) = 256 -> 32000 - 256
    assert tok.first_id == 31744
    # decode: d = 32000 - id, clip(d - 1, 0, 254) -> centre
    centres = tok.bin_centers
    assert len(centres) == 255
    np.testing.assert_allclose(tok.decode(ids[:2]), [centres[0], centres[254]])
    assert centres[0] == pytest.approx(-1 + 1 / 255)


def test_round_trip_error_is_within_one_bin():
    tok = ActionTokenizer(vocab_size=1280)
    x = np.random.default_rng(0).uniform(-1, 1, 10_000)
    err = np.abs(tok.decode(tok.encode(x)) - x)
    assert err.max() <= 2 / 255 + 1e-9


def test_bin_token_maps_invert_each_other():
    tok = ActionTokenizer(vocab_size=1280)
    bins = np.arange(255)
    assert (tok.token_to_bin(tok.bin_to_token(bins)) == bins).all()
    np.testing.assert_allclose(tok.decode(tok.centre_token_ids()), tok.bin_centers)


def test_unnormalize_matches_openvla_formula_by_hand():
    stats = {"ds": {"action": {"q01": [-0.5, 0.0, 0.0], "q99": [1.5, 2.0, 0.0],
                               "mask": [True, True, False]}}}
    x = np.array([[0.0, -1.0, 0.7]])
    # 0.5 * (x + 1) * (q99 - q01) + q01 on masked dims; gripper untouched
    np.testing.assert_allclose(unnormalize_actions(x, stats), [[0.5, 0.0, 0.7]])
    np.testing.assert_allclose(normalize_actions([[0.5, 0.0, 0.7]], stats), x)


def test_unknown_unnorm_key_is_a_clear_error():
    stats = {"a": {"action": {"q01": [0], "q99": [1]}}, "b": {"action": {"q01": [0], "q99": [1]}}}
    with pytest.raises(KeyError, match="unnorm_key"):
        unnormalize_actions([[0.0]], stats)
    with pytest.raises(KeyError, match="'c' not in norm_stats"):
        unnormalize_actions([[0.0]], stats, "c")


def test_norm_stats_quantiles():
    a = np.linspace(0, 1, 1001)[:, None].repeat(2, 1)
    s = compute_norm_stats(a, np.array([True, False]))["action"]
    assert s["q01"][0] == pytest.approx(0.01) and s["q99"][0] == pytest.approx(0.99)
    assert s["mask"] == [True, False]
