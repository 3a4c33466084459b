"""A policy's commands for an episode are identical whatever batch it is generated in (issue 25)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grounder.policy import PolicyConfig, load_policy
from grounder.policy.vlm import RowSampler, row_seed

# Instructions of different lengths, so that batching left-pads most rows.
INSTRUCTIONS = ("put carrot on stop sign", "put the pepper on the plate",
                "place the eggplant on the blue plate next to the sink",
                "put spoon on towel", "put the carrot on the board that shows a dog",
                "move the cube onto the red plate on the left")
N_SAMPLES = 2


@pytest.fixture(scope="module")
def tiny():
    torch.set_num_threads(1)
    return load_policy(PolicyConfig(tiny=True, max_new_tokens=16, prior_rules="reference"))


@pytest.fixture(scope="module")
def frames():
    return np.random.default_rng(0).integers(0, 256, (len(INSTRUCTIONS), 128, 128, 3),
                                             dtype=np.uint8)


def _per_episode(policy, frames, order, seed=5):
    """{episode index: its completions} from one generate call over ``order``."""
    outs = policy.generate(frames[list(order)], [INSTRUCTIONS[i] for i in order],
                           num_return_sequences=N_SAMPLES, seed=seed, count=False)
    texts = [o.completion for o in outs]
    return {i: texts[k * N_SAMPLES:(k + 1) * N_SAMPLES] for k, i in enumerate(order)}


# Episode 0 alone, in a batch of 3 and in batches of 6 in two orders.
COMPOSITIONS = ((0,), (2, 0, 4), (5, 4, 3, 2, 1, 0), (1, 3, 0, 5, 2, 4))


@pytest.mark.parametrize("temperature", [0.6, 0.0], ids=["sampled", "greedy"])
def test_commands_do_not_depend_on_the_batch(tiny, frames, temperature):
    tiny.config.temperature = temperature
    try:
        alone = {i: _per_episode(tiny, frames, (i,))[i] for i in range(len(INSTRUCTIONS))}
        for order in COMPOSITIONS:
            got = _per_episode(tiny, frames, order)
            for i in order:
                assert got[i] == alone[i], (temperature, order, i)
    finally:
        tiny.config.temperature = 0.6
    assert all(len(v) == N_SAMPLES and all(v) for v in alone.values())


def test_the_batch_dependent_sampler_fails_the_check(tiny, frames):
    """The check has teeth: the sampler of before issue 25 changes commands with the batch."""
    tiny.row_sampling = False
    try:
        alone = _per_episode(tiny, frames, (0,))[0]
        assert any(_per_episode(tiny, frames, order)[0] != alone for order in COMPOSITIONS[1:])
    finally:
        tiny.row_sampling = True


def test_seeds_and_sample_indices_still_vary(tiny, frames):
    """Batch invariance must not collapse sampling: another seed, or another sample of a
    group, gives other completions."""
    a = _per_episode(tiny, frames, range(6), seed=5)
    b = _per_episode(tiny, frames, range(6), seed=6)
    assert sum(a[i] != b[i] for i in a) >= 4, "seeds must change the samples"
    assert sum(v[0] != v[1] for v in a.values()) >= 4, "a group's samples must differ"
    assert _per_episode(tiny, frames, range(6), seed=5) == a, "same seed, same samples"


def test_row_seed_is_stable_and_keyed_on_every_part(frames):
    key = row_seed(0, "put carrot on stop sign", frames[0], 0)
    assert key == row_seed(0, "put carrot on stop sign", frames[0].copy(), 0)
    others = {row_seed(1, "put carrot on stop sign", frames[0], 0),
              row_seed(0, "put carrot on plate", frames[0], 0),
              row_seed(0, "put carrot on stop sign", frames[1], 0),
              row_seed(0, "put carrot on stop sign", frames[0], 1)}
    assert key not in others and len(others) == 4
    assert 0 <= key < 2**63


def test_row_sampler_draws_each_row_alone_from_its_distribution():
    scores = torch.log(torch.tensor([[0.7, 0.2, 0.1, 0.0]] * 3000))
    out = RowSampler(range(3000))(None, scores)
    assert torch.isfinite(out).sum(1).eq(1).all(), "one token left per row"
    picks = out.argmax(1)
    assert not picks.eq(3).any(), "a zero-probability token is never drawn"
    freq = torch.bincount(picks, minlength=4).double() / len(picks)
    assert torch.allclose(freq[:3], torch.tensor([0.7, 0.2, 0.1], dtype=torch.float64),
                          atol=0.04)
    # A row's draw is the same beside other rows (and other logits) or alone.
    mixed = torch.cat([torch.randn(1, 4), scores[:1], torch.randn(1, 4)])
    assert RowSampler([9, 7, 8])(None, mixed)[1].argmax() == RowSampler([7])(
        None, scores[:1]).argmax()


def test_evaluator_commands_do_not_depend_on_policy_batch(frames):
    from grounder.envs import sample_spec
    from grounder.evaluate import EvalConfig, VLMPolicy

    specs = [sample_spec(task, s, "test") for task in ("color", "shape") for s in range(3)]
    source = VLMPolicy(EvalConfig(policy_model="tiny", prior_rules="reference"), "guided",
                       "prior")
    source.policy.config.max_new_tokens = 12
    got = []
    for batch in (1, 4, 6):
        source.batch = batch
        got.append(source.commands(specs, frames, seed=2))
    assert got[0] == got[1] == got[2]
