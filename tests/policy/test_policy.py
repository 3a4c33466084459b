"""Prompts, prior rules and the tiny Qwen-VL policy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grounder.policy import (
    PolicyConfig,
    UnknownPromptError,
    build_messages,
    load_policy,
    load_prior_rules,
    system_prompt,
)
from grounder.policy.tiny import TINY_KINDS


def test_prompt_sets_and_prior():
    ref = load_prior_rules("reference")
    guided = system_prompt("guided", thinking=True, prior_rules=ref)
    simple = system_prompt("simple", thinking=False, prior_rules=ref)
    assert ref in guided and ref not in simple, "the simple ablation has no prior"
    assert "<think>" in guided and "<think>" not in simple and "<answer>" in simple
    assert "colour" in guided and "left" in guided
    msgs = build_messages("put carrot on stop sign", prior_rules=ref)
    assert msgs[1]["content"][0] == {"type": "image"}
    assert "put carrot on stop sign" in msgs[1]["content"][1]["text"]
    assert load_prior_rules("none") == ""
    assert load_prior_rules("derived").strip()  # the shipped rules file
    # re-derived from MiniVLA v3's failures: its symbol names send it to the wrong board
    assert "wrong board" in load_prior_rules("derived_v3")
    assert load_prior_rules("derived_v3") != load_prior_rules("derived")
    with pytest.raises(UnknownPromptError, match="unknown prior rules"):
        load_prior_rules("nope")
    with pytest.raises(UnknownPromptError, match="unknown prompt set"):
        system_prompt("fancy", False)


@pytest.mark.parametrize("kind", TINY_KINDS)
def test_tiny_policy_generates_and_counts_fallbacks(kind):
    torch.set_num_threads(1)
    policy = load_policy(PolicyConfig(tiny=True, tiny_kind=kind, max_new_tokens=24,
                                      vla_name="pi0", prior_rules="reference"))
    model_cfg = policy.model.config
    tok = policy.tokenizer
    assert model_cfg.image_token_id == tok.convert_tokens_to_ids("<|image_pad|>")
    assert model_cfg.vision_start_token_id == tok.convert_tokens_to_ids("<|vision_start|>")
    text_cfg = model_cfg.text_config
    head_dim = text_cfg.hidden_size // text_cfg.num_attention_heads
    assert sum(text_cfg.rope_parameters["mrope_section"]) == head_dim // 2
    frames = np.random.default_rng(0).integers(0, 256, (2, 128, 128, 3), dtype=np.uint8)
    outs = policy.generate(frames, ["put carrot on stop sign", "put pepper on plate"],
                           num_return_sequences=3, seed=1)
    again = policy.generate(frames, ["put carrot on stop sign", "put pepper on plate"],
                            num_return_sequences=3, seed=1, count=False)
    assert [o.completion for o in outs] == [o.completion for o in again]
    assert len(outs) == 6 and all(o.command.strip() for o in outs)
    assert policy.counter.counts["total"] == 6
    assert policy.counter.fallbacks >= 1, "an untrained model breaks the contract"
    assert "<|image_pad|>" not in "".join(o.completion for o in outs)


def test_missing_policy_model_is_a_clear_error(tmp_path):
    from grounder.policy import PolicyLoadError

    with pytest.raises(PolicyLoadError, match="no policy model"):
        load_policy(PolicyConfig(model=str(tmp_path / "none")))
    with pytest.raises(PolicyLoadError, match="no policy adapter"):
        load_policy(PolicyConfig(tiny=True, adapter=str(tmp_path / "none")))


def test_thinking_prompt_reaches_the_chat_template():
    policy = load_policy(PolicyConfig(tiny=True, thinking=True, prior_rules="none"))
    text = policy.prompt("put carrot on stop sign")
    assert "<think>" in text and text.endswith("<|im_start|>assistant\n")
    assert "failures" not in text  # prior 'none'
    assert policy.describe()["thinking"] is True
