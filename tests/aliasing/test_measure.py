"""Measurement tables on the tiny backends, command sets, and the trained-MiniVLA contrast."""

from __future__ import annotations

import numpy as np
import pytest

from aliasing import measure as M
from aliasing.commands import build_command_set, grounding_rewrites, shallow_paraphrases
from aliasing.divergence import token_divergence_test
from aliasing.filter import AliasingCandidateFilter
from grounder.envs import sample_spec
from grounder.envs.language import PLACE_PHRASES, oracle_command
from grounder.vla.minivla import WEIGHTS_DIR

needs_trained = pytest.mark.skipif(
    not (WEIGHTS_DIR / "config.json").is_file(),
    reason=f"needs the shipped, trained MiniVLA weights at {WEIGHTS_DIR}; only the tiny "
    "random-init model exists, whose actions barely depend on the command")

A = "put the carrot on the pink board on the left"
B = "put the carrot on the green board on the right"


@pytest.fixture
def one_thread():
    """Run at one intra-op thread, then restore: at two threads a batched GEMM splits its
    rows over the threads, and equal rows may differ in the last bits (4.7e-10 measured)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_token_distributions_one_forward_and_shared_prefix(tiny_minivla, fake_obs, one_thread):
    probs, prefix = M.token_distributions(tiny_minivla, fake_obs.frames, [A, B, A])
    assert probs.shape == (2, 3, 7, len(tiny_minivla.bin_centers()))
    np.testing.assert_allclose(probs.sum(-1), 1.0, atol=1e-5)
    # same command, same prefix: the same distribution, bit for bit
    np.testing.assert_array_equal(probs[:, 0], probs[:, 2])
    assert not np.array_equal(probs[:, 0], probs[:, 1])
    assert prefix.shape == (2, 7)


def test_table_zero_on_identical_and_symmetric(tiny_minivla, fake_obs):
    table = M.divergence_table(tiny_minivla, fake_obs, [A, A, B], n=32, repeats=50)
    same = table[(table.i == 0) & (table.j == 1)]
    assert (same[["kl", "kl_rev", "js", "tv", "w1", "joint_kl"]].abs() < 1e-9).all().all()
    assert same["aliased"].all()
    fwd = table.set_index(["frame", "i", "j"])
    for m in ("js", "tv", "w1"):
        for (f, i, j), v in fwd[m].items():
            assert v == pytest.approx(fwd[m][(f, j, i)], rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(fwd["kl"].xs((0, 0, 2)), fwd["kl_rev"].xs((0, 2, 0)))
    pairs = M.pair_summary(table)
    assert len(pairs) == 6 and set(pairs.columns) >= {"value", "ci_lo", "ci_hi", "floor_q"}
    classes = M.aliasing_classes(pairs, 3)
    assert any({0, 1} <= set(c) for c in classes)
    mat = M.matrix(pairs)
    assert mat.shape == (3, 3) and np.allclose(np.diag(mat.to_numpy(float)), 0)


def test_rates_and_outcome_relation_on_synthetic_pairs():
    cmds = M.as_commands([A, "a", "b", "c"])
    rows = []
    aliased = {(0, 1), (1, 0), (2, 3), (3, 2)}
    for i in range(4):
        for j in range(4):
            if i != j:
                rows.append({"i": i, "j": j, "cmd_i": cmds[i].text, "cmd_j": cmds[j].text,
                             "family_i": "x", "family_j": "x", "kind_i": "k", "kind_j": "k",
                             "refers_i": None, "refers_j": None, "metric": "js",
                             "value": 0.0 if (i, j) in aliased else 1.0, "floor_q": 0.5,
                             "aliased": (i, j) in aliased})
    pairs = __import__("pandas").DataFrame(rows)
    assert M.aliasing_classes(pairs, 4) == [[0, 1], [2, 3]]
    rate = M.aliasing_rate(pairs, [0, 1, 2, 3])
    assert rate["pair_rate"] == pytest.approx(2 / 6) and rate["redundancy"] == 0.5
    outcomes = __import__("pandas").DataFrame({"i": range(4), "success": [1.0, 1.0, 0.0, 1.0]})
    vs = M.divergence_vs_outcome(pairs, outcomes)
    assert len(vs) == 6
    agree = M.outcome_agreement(vs).set_index("aliased")
    assert agree.loc[True, "pairs"] == 2 and agree.loc[True, "mean_outcome_diff"] == 0.5


def test_bad_input_errors(tiny_minivla, tiny_pi0, fake_obs):
    with pytest.raises(M.AliasingInputError, match="at least two commands"):
        M.divergence_table(tiny_minivla, fake_obs, [A])
    other = M.Observations(sample_spec("color", 0, "test", "grasped"), fake_obs.frames)
    with pytest.raises(M.AliasingInputError, match="from task 'color', not 'shape'"):
        M.check_observations(other, "shape")
    with pytest.raises(M.AliasingInputError, match="from task 'color', not 'shape'"):
        M.divergence_table(tiny_minivla, other, [A, B], spec=fake_obs.spec)
    with pytest.raises(M.AliasingInputError, match="token-action VLA"):
        M.divergence_table(tiny_pi0, fake_obs, [A, B], mode="exact")


def test_continuous_samples_common_random_numbers(tiny_pi0, fake_obs):
    obs = M.Observations(fake_obs.spec, fake_obs.frames[:1], [0])
    table = M.divergence_table(tiny_pi0, obs, [A, A, B], n=8, permutations=20)
    same = table[(table.i == 0) & (table.j == 1)].iloc[0]
    # Same command, same noise: identical samples, so energy and sliced W are exactly 0.
    assert same["energy"] == pytest.approx(0.0, abs=1e-9) and same["aliased"]
    assert {"mmd2", "energy", "sliced_w2", "floor_mean", "p_value"} <= set(table.columns)


def test_command_families_are_dimension_controlled(shape_spec):
    t = shape_spec.target
    for c in shallow_paraphrases(shape_spec):
        low = c.text.lower()
        assert t.colour in low and "left" in low and c.refers_to == t.name, c
    base = oracle_command(shape_spec).split()
    for c in grounding_rewrites(shape_spec):
        words = c.text.split()
        if c.kind == "colour":  # one word changed
            assert len(words) == len(base) and sum(a != b for a, b in zip(words, base)) == 1
        if c.kind == "position":  # only the place phrase ('on the left' -> 'in the middle')
            assert words[:-3] == base[:-3] and words[-3:] != base[-3:]
            assert " ".join(words[-3:]) in PLACE_PHRASES.values()
        if c.kind == "board":
            assert c.refers_to != t.name
    cmds = build_command_set(shape_spec, samples=["go"])
    assert cmds[0].family == "base" and cmds[-1].family == "grounder"
    assert len({c.text for c in cmds}) == len(cmds)


def test_filter_links_duplicates_to_representatives(tiny_minivla, fake_obs):
    filt = AliasingCandidateFilter(tiny_minivla, repeats=50)
    links = filt(fake_obs.frames[0], [A, B, A, B, "put it down"])
    assert links[0] is None and links[2] == 0
    assert links[3] == (1 if links[1] is None else links[1])
    for k, link in enumerate(links):
        assert link is None or (link < k and links[link] is None)
    assert filt(fake_obs.frames[0], [A]) == [None]
    assert AliasingCandidateFilter.rollouts_saved(links) >= 2


def test_filter_on_several_frames_shares_only_pairs_aliased_on_each(tiny_minivla, fake_obs):
    commands = [A, B, "put it down", "please " + A, A]
    frames = fake_obs.frames[:2]
    one = AliasingCandidateFilter(tiny_minivla, repeats=50)
    assert one(np.stack([frames[0], frames[0]]), commands) == one(frames[0], commands)
    both = AliasingCandidateFilter(tiny_minivla, repeats=50, starts=("pick", "grasped"))
    links = both(frames, commands)
    assert links[4] == (0 if links[0] is None else links[0])  # a duplicate, no forward
    single = [AliasingCandidateFilter(tiny_minivla, repeats=50) for _ in frames]
    for filt, frame in zip(single, frames):
        filt(frame, commands)
    # a pair is aliased on two frames exactly when it is on each; its divergence is the
    # larger of the two frames'
    assert np.array_equal(both.last_aliased, single[0].last_aliased & single[1].last_aliased)
    assert np.allclose(both.last_values, np.maximum(*(f.last_values for f in single)))
    distinct = list(dict.fromkeys(commands))
    for k, rep in enumerate(links):
        if rep is not None:
            assert both.last_aliased[distinct.index(commands[rep]), distinct.index(commands[k])]


@needs_trained
def test_floor_below_divergence_of_commands_for_different_boards(trained_minivla,
                                                                 first_frame_shape):
    spec, frame = first_frame_shape
    boards = [c.text for c in build_command_set(spec, ("base", "grounding"))
              if c.kind in ("oracle", "board")]
    probs, _ = M.token_distributions(trained_minivla, frame[None], boards)
    for j in range(1, len(boards)):
        t = token_divergence_test(probs[0, 0], probs[0, j])
        # The N-sample divergence between the commands clears the same-command floor.
        assert t.sampled_mean > t.floor_q and not t.aliased, (boards[j], t)


@needs_trained
def test_filter_on_trained_minivla(trained_minivla, first_frame_shape):
    spec, frame = first_frame_shape
    cmds = build_command_set(spec, ("base", "grounding"))
    base = cmds[0].text
    others = [c.text for c in cmds if c.kind == "board"]
    # A politeness prefix is a shallow edit the shipped MiniVLA ignores on this frame (a
    # trailing period is not: the current weights react to it); the board rewrites are not.
    links = AliasingCandidateFilter(trained_minivla)(frame, [base, "please " + base, *others])
    assert links[:2] == [None, 0] and all(link is None for link in links[2:])
