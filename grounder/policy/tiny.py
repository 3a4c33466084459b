"""A tiny random-init Qwen-VL-class command policy, built offline.

No hub access: the tokenizer is a byte-level BPE trained here on the prompts and on
commands of the embedded world, wrapped in :class:`PreTrainedTokenizerFast` with a
Qwen-style chat template; the model is a real ``Qwen2VLForConditionalGeneration`` (or
Qwen2.5-VL / Qwen3-VL) built from a small config whose special-token ids equal the tokenizer's and
whose ``mrope_section`` sums to ``head_dim / 2``. Untrained, it emits noise — its
completions exercise every fallback of the ``<answer>`` contract.
"""

from __future__ import annotations

from typing import Any

SPECIAL_TOKENS = ("<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>",
                  "<|vision_end|>", "<|image_pad|>", "<|video_pad|>")
TAG_TOKENS = ("<think>", "</think>", "<answer>", "</answer>")

# Qwen's chat layout; images render as vision_start + one image_pad (expanded to the
# image's patch count when inputs are built) + vision_end.
CHAT_TEMPLATE = (
    "{% for message in messages %}<|im_start|>{{ message['role'] }}\n"
    "{% if message['content'] is string %}{{ message['content'] }}{% else %}"
    "{% for part in message['content'] %}{% if part['type'] == 'image' %}"
    "<|vision_start|><|image_pad|><|vision_end|>{% elif part['type'] == 'text' %}"
    "{{ part['text'] }}{% endif %}{% endfor %}{% endif %}<|im_end|>\n{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)


def _corpus() -> list[str]:
    """Deterministic training text of the tokenizer: the prompts (with the shipped
    prior rules), instructions of both splits, oracle commands and commands sampled from
    the command-space prior (:mod:`.prior_commands`), so that every word the prior writes
    is in the vocabulary's merges."""
    import numpy as np

    from grounder.envs import TASKS, sample_spec
    from grounder.envs.language import oracle_command, target_phrases
    from grounder.policy.prior_commands import sample_prior_command
    from grounder.policy.prompts import PROMPT_SETS, load_prior_rules, reference_rules

    texts = [p.system for p in PROMPT_SETS.values()] + [reference_rules(),
                                                        load_prior_rules("derived")]
    rng = np.random.default_rng(0)
    for task in TASKS:
        for split in ("train", "test"):
            for seed in range(12):
                spec = sample_spec(task, seed, split)
                texts += [spec.instruction, oracle_command(spec), *target_phrases(spec)]
                texts.append(f"<think>the target is {spec.target.description}</think>\n\n"
                             f"<answer>{oracle_command(spec)}</answer>")
                for prompt_set in ("guided", "guided", "simple"):
                    command, _ = sample_prior_command(spec, rng, prompt_set)
                    texts.append(f"<answer>{command}</answer>")
    return texts


def build_tiny_tokenizer(vocab_size: int = 800) -> Any:
    """A byte-level BPE tokenizer with Qwen's special tokens and a chat template."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=list(SPECIAL_TOKENS),
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet())
    tok.train_from_iterator(_corpus() * 2, trainer)
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, eos_token="<|im_end|>",
                                   pad_token="<|endoftext|>", padding_side="left")
    # The contract's tags are ordinary (decodable) tokens, as in Qwen3's vocabulary.
    fast.add_tokens(list(TAG_TOKENS))
    fast.chat_template = CHAT_TEMPLATE
    return fast


TINY_KINDS = ("qwen2_vl", "qwen2_5_vl", "qwen3_vl")


def build_tiny_qwen_vl(kind: str = "qwen2_vl", seed: int = 0, hidden: int = 64,
                       layers: int = 2, *, vocab_size: int = 800, vision_depth: int = 1,
                       vision_dim: int = 32, image_side: int = 112,
                       tokenizer: Any = None) -> tuple[Any, Any, Any]:
    """(model, tokenizer, image_processor) of a tiny random-init Qwen2-VL / 2.5-VL / 3-VL.

    The defaults are the test-sized model (``tiny=True``); the embedded grounder
    (:mod:`.warm_start`) is built wider, deeper, with a larger vocabulary (shorter prompts)
    and larger images (``image_side`` px: 112 -> 16 image tokens, 140 -> 25).
    """
    import torch
    from transformers import (
        Qwen2_5_VLConfig,
        Qwen2_5_VLForConditionalGeneration,
        Qwen2VLConfig,
        Qwen2VLForConditionalGeneration,
        Qwen3VLConfig,
        Qwen3VLForConditionalGeneration,
    )
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import (
        Qwen2VLImageProcessorPil,
    )

    if kind not in TINY_KINDS:
        raise ValueError(f"unknown tiny policy kind {kind!r}; choose one of "
                         f"{', '.join(TINY_KINDS)}")
    tokenizer = tokenizer if tokenizer is not None else build_tiny_tokenizer(vocab_size)
    ids = {t: tokenizer.convert_tokens_to_ids(t) for t in SPECIAL_TOKENS}
    heads = 4
    head_dim = hidden // heads
    half = head_dim // 2
    mrope = [half - 2 * (half // 3), half // 3, half // 3]  # sums to head_dim / 2
    text = dict(vocab_size=len(tokenizer), hidden_size=hidden, intermediate_size=2 * hidden,
                num_hidden_layers=layers, num_attention_heads=heads, num_key_value_heads=2,
                max_position_embeddings=4096,
                rope_parameters={"rope_type": "default", "rope_theta": 10000.0,
                                 "mrope_section": mrope},
                bos_token_id=ids["<|endoftext|>"], eos_token_id=ids["<|im_end|>"],
                pad_token_id=ids["<|endoftext|>"])
    vision = dict(depth=vision_depth, embed_dim=vision_dim, hidden_size=hidden, num_heads=2,
                  patch_size=14, spatial_merge_size=2, temporal_patch_size=2, in_channels=3)
    if kind == "qwen2_5_vl":
        vision.update(intermediate_size=2 * vision_dim, out_hidden_size=hidden,
                      fullatt_block_indexes=[0])
        cfg_cls, model_cls = Qwen2_5_VLConfig, Qwen2_5_VLForConditionalGeneration
    elif kind == "qwen3_vl":
        # Qwen3-VL adds a learned absolute position embedding to the vision tower (sized
        # to the patch grid, so its interpolation is exact): the tiny model can then tell
        # left from right, which rotary offsets alone did not teach it (DATA.md).
        side = image_side // 14
        vision = dict(depth=vision_depth, hidden_size=vision_dim,
                      intermediate_size=4 * vision_dim, num_heads=2, patch_size=14,
                      spatial_merge_size=2, temporal_patch_size=2, in_channels=3,
                      out_hidden_size=hidden, num_position_embeddings=side * side,
                      deepstack_visual_indexes=[0], hidden_act="gelu_pytorch_tanh")
        text.update(head_dim=head_dim, rope_parameters={
            "rope_type": "default", "rope_theta": 10000.0, "mrope_section": mrope,
            "mrope_interleaved": True})
        for key in ("bos_token_id", "eos_token_id"):
            text.pop(key)
        cfg_cls, model_cls = Qwen3VLConfig, Qwen3VLForConditionalGeneration
    else:
        cfg_cls, model_cls = Qwen2VLConfig, Qwen2VLForConditionalGeneration
    token_ids = dict(image_token_id=ids["<|image_pad|>"], video_token_id=ids["<|video_pad|>"],
                     vision_start_token_id=ids["<|vision_start|>"],
                     vision_end_token_id=ids["<|vision_end|>"])
    if kind != "qwen3_vl":
        token_ids.update(eos_token_id=ids["<|im_end|>"], pad_token_id=ids["<|endoftext|>"])
    cfg = cfg_cls(text_config=text, vision_config=vision, **token_ids)
    torch.manual_seed(seed)
    model = model_cls(cfg).eval()
    # 128 px frames -> (image_side / 14)^2 patches of 14 px, merged 2x2 into image tokens.
    image_processor = Qwen2VLImageProcessorPil(min_pixels=56 * 56,
                                               max_pixels=image_side * image_side,
                                               patch_size=14, merge_size=2)
    return model, tokenizer, image_processor
