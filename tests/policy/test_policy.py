"""Prompts, prior rules, the tiny Qwen-VL policy and the failure-derived prior's logic."""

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
from grounder.policy.derive_prior import derive_rules, failure_mode, instruction_features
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


class _R:
    def __init__(self, **kw):
        self.__dict__.update({"success": False, "on_wrong_target_any": False,
                              "grasped_wrong_object": False, "grasped_any": True, **kw})


def test_failure_classification_and_rules():
    assert failure_mode(_R(success=True)) is None
    assert failure_mode(_R(on_wrong_target_any=True)) == "wrong_target"
    assert failure_mode(_R(grasped_wrong_object=True)) == "wrong_object"
    assert failure_mode(_R(grasped_any=False)) == "grasp_failed"
    assert failure_mode(_R()) == "timed_out"
    rows = ([{"failure": "wrong_target", "abstract_symbol": True, "rare_object": False,
              "similar_items": False}] * 8
            + [{"failure": None, "abstract_symbol": False, "rare_object": False,
                "similar_items": False}] * 8)
    rules, evidence = derive_rules(rows)
    feats = [r["feature"] for r in rules]
    assert "abstract_symbol" in feats and "rare_object" not in feats
    assert "colour" in rules[0]["rule"] and rules[0]["dominant_failure"] == "wrong_target"
    assert evidence[0]["failure_rate"] == 1.0 and evidence[0]["failure_rate_without"] == 0.0


def test_instruction_features():
    from grounder.envs import sample_spec

    assert instruction_features(sample_spec("traffic", 1))["abstract_symbol"]
    assert not instruction_features(sample_spec("color", 1))["abstract_symbol"]
    assert instruction_features(sample_spec("pepper", 1))["rare_object"]


def test_thinking_prompt_reaches_the_chat_template():
    policy = load_policy(PolicyConfig(tiny=True, thinking=True, prior_rules="none"))
    text = policy.prompt("put carrot on stop sign")
    assert "<think>" in text and text.endswith("<|im_start|>assistant\n")
    assert "failures" not in text  # prior 'none'
    assert policy.describe()["thinking"] is True


@pytest.mark.parametrize(("args", "needle"), [
    (["--tasks", "nope"], "unknown task 'nope'"),
    (["--checkpoint", "/no/ckpt"], "no VLA checkpoint at /no/ckpt"),
    (["--episodes", "0"], "--episodes must be >= 1"),
])
def test_derive_prior_bad_input(args, needle, tmp_path):
    import subprocess
    import sys

    out = tmp_path / "rules.json"
    proc = subprocess.run([sys.executable, "-m", "grounder.policy.derive_prior", *args,
                           "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and needle in proc.stderr.strip().splitlines()[-1]
    assert "Traceback" not in proc.stderr and not out.exists()
