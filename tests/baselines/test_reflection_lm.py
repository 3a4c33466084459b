"""Reflection LMs: spec parsing, a local causal LM folder, the embedded fallback, plain
callables and the OpenAI-compatible client (no network: a fake client)."""

from __future__ import annotations

import pytest

from grounder.baselines.lm import (
    OpenAICompatLM,
    ReflectionLMError,
    call_lm,
    make_reflection_lm,
    parse_reflection_lm,
)


def test_parse_specs(tmp_path):
    assert parse_reflection_lm("tiny") == ("tiny", ())
    assert parse_reflection_lm("embedded") == ("embedded", ())
    assert parse_reflection_lm("openai:http://localhost:8000/v1:llama3:8b") == (
        "openai", ("http://localhost:8000/v1", "llama3:8b"))
    assert parse_reflection_lm("openai:https://h:1:m") == ("openai", ("https://h:1", "m"))
    for bad in ("openai:localhost", "openai:http://h:8000/v1", "", str(tmp_path)):
        with pytest.raises(ReflectionLMError):
            parse_reflection_lm(bad)


def test_local_causal_lm_folder(tmp_path):
    import torch
    from transformers import LlamaConfig, LlamaForCausalLM

    from grounder.policy.tiny import build_tiny_tokenizer

    tok = build_tiny_tokenizer(vocab_size=400)
    torch.manual_seed(0)
    model = LlamaForCausalLM(LlamaConfig(
        vocab_size=len(tok), hidden_size=32, intermediate_size=64, num_hidden_layers=1,
        num_attention_heads=2, num_key_value_heads=1, max_position_embeddings=512,
        pad_token_id=tok.pad_token_id, eos_token_id=tok.eos_token_id))
    model.save_pretrained(tmp_path)
    tok.save_pretrained(tmp_path)
    assert parse_reflection_lm(str(tmp_path)) == ("local", (str(tmp_path),))
    lm = make_reflection_lm(str(tmp_path), max_new_tokens=8, max_prompt_tokens=64)
    reply = lm("improve: put carrot on stop sign " * 40, system="you improve commands")
    assert isinstance(reply, str) and lm.stats.calls == 1 and lm.stats.truncated == 1
    assert lm.describe()["name"] == str(tmp_path)


def test_embedded_falls_back_to_tiny_with_a_note(monkeypatch, capsys):
    from grounder.policy import PolicyLoadError, vlm

    real = vlm.load_policy

    def no_embedded(config=None, **kw):
        if config is not None and not config.tiny and config.model == "embedded":
            raise PolicyLoadError("no embedded grounder here")
        return real(config, **kw)

    monkeypatch.setattr(vlm, "load_policy", no_embedded)
    notes: list[str] = []
    lm = make_reflection_lm("embedded", max_new_tokens=8, notes=notes)
    assert lm.name == "tiny" and "no embedded grounder here" in notes[0]
    assert "using the random-init tiny grounder" in capsys.readouterr().err
    assert isinstance(lm("<answer>", system="s"), str)


def test_plain_callables_get_the_system_prompt_prepended():
    seen = []
    assert call_lm(lambda p: seen.append(p) or "ok", "prompt", "sys") == "ok"
    assert seen == ["sys\n\nprompt"]
    assert call_lm(lambda p, system=None: f"{system}|{p}", [{"role": "user",
                                                             "content": "hi"}], "s") == "s|hi"


def test_openai_compatible_client_is_called_with_chat_messages():
    class Fake:
        def __init__(self):
            self.kwargs = None
            self.chat = self
            self.completions = self

        def create(self, **kwargs):
            self.kwargs = kwargs
            msg = type("M", (), {"content": "<answer>put it on the red board</answer>"})
            return type("R", (), {"choices": [type("C", (), {"message": msg})]})

    lm = OpenAICompatLM("http://localhost:9/v1", "m", max_new_tokens=5)
    lm.client = Fake()
    assert lm("p", system="s").startswith("<answer>")
    assert lm.client.kwargs["messages"] == [{"role": "system", "content": "s"},
                                            {"role": "user", "content": "p"}]
    assert lm.client.kwargs["model"] == "m" and lm.describe()["calls"] == 1
