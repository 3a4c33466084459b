"""Decoding under the tag grammar: the contract's tags only in their order, row by row."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grounder.policy import PolicyConfig, load_policy
from grounder.policy.contract import TAG_ORDER, TAGS, next_tags
from grounder.policy.vlm import TagGrammar

THINK, END_THINK, ANSWER, END_ANSWER = TAGS
IDS = {THINK: 10, END_THINK: 11, ANSWER: 12, END_ANSWER: 13}


@pytest.mark.parametrize("thinking", [True, False])
def test_next_tags_walks_the_order_then_closes(thinking):
    order = TAG_ORDER[thinking]
    for k, tag in enumerate(order):
        assert next_tags(order[:k], thinking) == {tag}
    assert next_tags(order, thinking) == set()
    assert next_tags([END_ANSWER], thinking) == set()  # a broken order allows no more tags


def _masked(grammar, rows):
    """The tags ``grammar`` masks for each row of generated tokens (equal lengths, after a
    prompt of 2)."""
    ids = torch.tensor([[0, 0] + r for r in rows])
    out = grammar(ids, torch.zeros(len(rows), 20))
    return [{t for t, i in IDS.items() if out[k, i] == float("-inf")} for k in range(len(rows))]


def test_each_row_masks_all_but_its_next_tag():
    grammar = TagGrammar(IDS, thinking=True, prompt_length=2)
    rows = [[5, 5, 5], [IDS[THINK], 5, 5], [IDS[THINK], 5, IDS[END_THINK]],
            [IDS[THINK], IDS[END_THINK], IDS[ANSWER]]]
    masked = _masked(grammar, rows)
    assert masked[0] == set(TAGS) - {THINK}
    assert masked[1] == set(TAGS) - {END_THINK}  # no </answer> inside the think block
    assert masked[2] == set(TAGS) - {ANSWER}
    assert masked[3] == set(TAGS)  # an answer is not closed the moment it opens
    # The prompt's tags do not count: a prompt that shows the format starts nothing.
    ids = torch.tensor([[IDS[THINK], IDS[END_THINK], 5]])
    out = grammar(ids, torch.zeros(1, 20))
    assert out[0, IDS[THINK]] == 0 and out[0, IDS[END_THINK]] == float("-inf")


def test_a_policy_pushed_to_close_early_keeps_the_order(monkeypatch):
    """Every step's logits pushed towards the tags, ``</answer>`` most: free decoding
    writes ``</answer>`` first; under the grammar each tag comes when due, all four in
    order, with one token of answer between its tags."""
    torch.set_num_threads(1)
    policy = load_policy(PolicyConfig(tiny=True, max_new_tokens=12, thinking=True,
                                      prior_rules="reference", temperature=0.0))
    vocab = policy.tokenizer.get_vocab()
    push = {vocab[END_ANSWER]: 4e4, vocab[ANSWER]: 3e4, vocab[END_THINK]: 2e4,
            vocab[THINK]: 1e4}
    original = policy.model.generate

    def pushed(**kwargs):
        from transformers import LogitsProcessorList

        def toward_tags(input_ids, scores):
            for token, bias in push.items():
                scores[:, token] += bias
            return scores

        procs = LogitsProcessorList([toward_tags, *(kwargs.pop("logits_processor", None) or [])])
        return original(**kwargs, logits_processor=procs)

    monkeypatch.setattr(policy.model, "generate", pushed)
    frames = np.zeros((2, 128, 128, 3), np.uint8)
    instructions = ["put carrot on stop sign", "put the spoon on the towel"]
    policy.config.tag_grammar = False
    free = [o.completion for o in policy.generate(frames, instructions, count=False)]
    assert all(c.startswith(END_ANSWER) for c in free)
    policy.config.tag_grammar = True
    for out in policy.generate(frames, instructions, count=False):
        pieces = policy.tokenizer.tokenize(out.completion)
        assert [t for t in pieces if t in TAGS] == list(TAG_ORDER[True]), out.completion
        assert pieces[:3] == [THINK, END_THINK, ANSWER] and pieces[4] == END_ANSWER
