"""Reflection LMs of the baselines: local models behind one ``str -> str`` callable.

``--reflection-lm`` takes:

- ``embedded``: the shipped tiny grounder (``load_policy(PolicyConfig(model="embedded"))``)
  used text-only. Until that checkpoint ships, it falls back to ``tiny`` and says so on
  stderr (:data:`EMBEDDED_FALLBACK_NOTE`).
- ``tiny``: the random-init tiny Qwen2-VL grounder (``PolicyConfig(tiny=True)``), text-only.
  It writes noise — the adapters count its proposals as garbage and keep their best command.
- ``PATH_OR_NAME``: a local transformers causal LM (``AutoModelForCausalLM``), or an
  image-text-to-text grounder VLM loaded with :func:`grounder.policy.load_policy`;
  a hub name must already be in the local cache (the hub is forced offline: nothing is
  downloaded).
- ``openai:URL:MODEL``: an OpenAI-compatible chat endpoint (e.g. a local vLLM / llama.cpp
  server, ``openai:http://localhost:8000/v1:qwen``); the key is ``$OPENAI_API_KEY`` or
  ``EMPTY``. Optional, never needed.

Every LM is called as ``lm(prompt)`` (or ``lm(prompt, system=...)``) and returns the
completion text; :class:`LMStats` counts calls. TextGrad gets it through an ``EngineLM``
subclass, GEPA as its ``reflection_lm`` callable.
"""

from __future__ import annotations

import contextlib
import re
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

EMBEDDED_FALLBACK_NOTE = ("the embedded grounder checkpoint is not available yet "
                          "(load_policy(PolicyConfig(model='embedded')) failed: {why}); using "
                          "the random-init tiny grounder as reflection LM — its proposals "
                          "are noise and will be counted as garbage")
_OPENAI = re.compile(r"^openai:(https?://[^/:\s]+(?::\d+)?(?:/[^:\s]*)?):(\S+)$")


class ReflectionLMError(ValueError):
    """A ``--reflection-lm`` value that cannot be used (one line)."""


class TextLM(Protocol):
    """A reflection LM: prompt in, completion out."""

    def __call__(self, prompt: str, system: str | None = None) -> str: ...


@dataclass
class LMStats:
    """Calls of a reflection LM and the characters that went in and out.

    Attributes:
        calls: completed calls (also the per-call sampling seed's offset).
        chars_in: characters of the prompts and system prompts sent.
        chars_out: characters of the replies.
        truncated: prompts cut to the model's last ``max_prompt_tokens`` tokens.
    """

    calls: int = 0
    chars_in: int = 0
    chars_out: int = 0
    truncated: int = 0

    def count(self, prompt: str, system: str | None, reply: str) -> None:
        """Count one completed call: its prompt and system prompt in, its reply out."""
        self.calls += 1
        self.chars_in += len(prompt) + len(system or "")
        self.chars_out += len(reply)


@contextlib.contextmanager
def offline_hub() -> Iterator[None]:
    """Force the Hugging Face hub offline (no code path may download at run time)."""
    import huggingface_hub.constants as hub

    before = hub.HF_HUB_OFFLINE
    hub.HF_HUB_OFFLINE = True
    try:
        yield
    finally:
        hub.HF_HUB_OFFLINE = before


def _as_text(prompt: Any) -> str:
    """Chat-message lists (GEPA's multimodal form) -> their text parts."""
    if isinstance(prompt, str):
        return prompt
    parts: list[str] = []
    for item in prompt if isinstance(prompt, list) else [prompt]:
        content = item.get("content", item) if isinstance(item, dict) else item
        if isinstance(content, str):
            parts.append(content)
        elif isinstance(content, list):
            parts += [c.get("text", "") for c in content if isinstance(c, dict)]
    return "\n".join(p for p in parts if p)


class LocalChatLM:
    """A local transformers model as a ``str -> str`` reflection LM.

    Works for causal LMs and for image-text-to-text VLMs (the grounder) used text-only:
    the prompt goes through the tokenizer's chat template (system + user), is cut to its
    last ``max_prompt_tokens`` tokens (both methods put their request at the end), and the
    reply is sampled with a per-call seed (reproducible runs).
    """

    def __init__(self, model: Any, tokenizer: Any, *, name: str, max_new_tokens: int = 96,
                 temperature: float = 0.7, top_p: float = 0.95, max_prompt_tokens: int = 3072,
                 seed: int = 0, suppress_tokens: tuple[str, ...] = ()) -> None:
        self.model, self.tokenizer, self.name = model, tokenizer, name
        self.max_new_tokens = max_new_tokens
        self.temperature, self.top_p = temperature, top_p
        self.max_prompt_tokens = max_prompt_tokens
        self.seed = seed
        vocab = tokenizer.get_vocab()
        self._suppress = [vocab[t] for t in suppress_tokens if t in vocab] or None
        self.stats = LMStats()

    def _encode(self, prompt: str, system: str | None) -> Any:
        tok = self.tokenizer
        if getattr(tok, "chat_template", None):
            messages = ([{"role": "system", "content": system}] if system else []) + [
                {"role": "user", "content": prompt}]
            text = tok.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
        else:
            text = f"{system}\n\n{prompt}\n" if system else f"{prompt}\n"
        enc = tok(text, return_tensors="pt")
        ids = enc["input_ids"]
        if ids.shape[1] > self.max_prompt_tokens:
            self.stats.truncated += 1
            enc = {k: v[:, -self.max_prompt_tokens:] for k, v in enc.items()}
        return enc

    def __call__(self, prompt: Any, system: str | None = None) -> str:
        import torch

        text = _as_text(prompt)
        enc = self._encode(text, system)
        torch.manual_seed(self.seed * 1_000_003 + self.stats.calls)
        kwargs: dict[str, Any] = dict(max_new_tokens=self.max_new_tokens,
                                      do_sample=self.temperature > 0,
                                      suppress_tokens=self._suppress)
        pad = self.tokenizer.pad_token_id
        kwargs["pad_token_id"] = pad if pad is not None else self.tokenizer.eos_token_id
        if self.temperature > 0:
            kwargs.update(temperature=self.temperature, top_p=self.top_p)
        with torch.no_grad():
            out = self.model.generate(**enc, **kwargs)
        reply = self.tokenizer.decode(out[0, enc["input_ids"].shape[1]:],
                                      skip_special_tokens=True)
        self.stats.count(text, system, reply)
        return reply

    def describe(self) -> dict[str, Any]:
        """For the outputs' metadata."""
        return {"kind": "local", "name": self.name, "max_new_tokens": self.max_new_tokens,
                "temperature": self.temperature, "calls": self.stats.calls,
                "truncated_prompts": self.stats.truncated}


class OpenAICompatLM:
    """An OpenAI-compatible chat endpoint (``base_url`` + ``model``) as a reflection LM."""

    def __init__(self, base_url: str, model: str, *, max_new_tokens: int = 256,
                 temperature: float = 0.7, timeout: float = 120.0) -> None:
        import os

        from openai import OpenAI

        self.base_url, self.model = base_url, model
        self.max_new_tokens, self.temperature = max_new_tokens, temperature
        self.client = OpenAI(base_url=base_url, api_key=os.environ.get("OPENAI_API_KEY", "EMPTY"),
                             timeout=timeout)
        self.name = f"openai:{base_url}:{model}"
        self.stats = LMStats()

    def __call__(self, prompt: Any, system: str | None = None) -> str:
        text = _as_text(prompt)
        messages = ([{"role": "system", "content": system}] if system else []) + [
            {"role": "user", "content": text}]
        resp = self.client.chat.completions.create(
            model=self.model, messages=messages, max_tokens=self.max_new_tokens,
            temperature=self.temperature)
        reply = resp.choices[0].message.content or ""
        self.stats.count(text, system, reply)
        return reply

    def describe(self) -> dict[str, Any]:
        """For the outputs' metadata."""
        return {"kind": "openai", "name": self.name, "calls": self.stats.calls}


# ---- resolution ----------------------------------------------------------------------------
def parse_reflection_lm(spec: str) -> tuple[str, tuple[str, ...]]:
    """Check a ``--reflection-lm`` value without loading anything.

    Returns ``(kind, args)``: ``("tiny", ())``, ``("embedded", ())``,
    ``("openai", (url, model))`` or ``("local", (path_or_name,))``.

    Raises:
        ReflectionLMError: malformed ``openai:`` value, or a local path without a model.
    """
    spec = (spec or "").strip()
    if spec in ("tiny", "embedded"):
        return spec, ()
    if spec.startswith("openai:"):
        m = _OPENAI.match(spec)
        # A match whose "model" is a port (+ path) dropped the URL's port: no model given.
        if not m or re.match(r"\d+(?:[/:]|$)", m.group(2)):
            raise ReflectionLMError(f"bad --reflection-lm {spec!r}; use openai:URL:MODEL, "
                                    "e.g. openai:http://localhost:8000/v1:my-model")
        return "openai", (m.group(1), m.group(2))
    if not spec:
        raise ReflectionLMError("empty --reflection-lm; use tiny, embedded, a model path / "
                                "cached name, or openai:URL:MODEL")
    path = Path(spec)
    if path.exists() or spec.startswith((".", "/", "~")):
        if not (path.expanduser() / "config.json").is_file():
            raise ReflectionLMError(f"no model at {spec} (config.json missing)")
        return "local", (str(path.expanduser()),)
    from huggingface_hub import try_to_load_from_cache

    if not isinstance(try_to_load_from_cache(spec, "config.json"), str):
        raise ReflectionLMError(f"reflection LM {spec!r} is neither a local folder nor in the "
                                "local Hugging Face cache (nothing is downloaded)")
    return "local", (spec,)


def _grounder_lm(policy: Any, name: str, **kw: Any) -> LocalChatLM:
    from grounder.policy.vlm import PLACEHOLDERS

    # Placeholder tokens break the next forward of a Qwen-VL (image features and image tokens no longer match): suppress them.
    return LocalChatLM(policy.model, policy.tokenizer, name=name, suppress_tokens=PLACEHOLDERS,
                       **kw)


def make_reflection_lm(spec: str, *, max_new_tokens: int = 96, temperature: float = 0.7,
                       max_prompt_tokens: int = 3072, seed: int = 0,
                       notes: list[str] | None = None) -> Any:
    """Build the reflection LM named by ``spec`` (see the module docstring).

    ``notes`` collects messages about substitutions (the ``embedded`` fallback); they are
    also printed to stderr.

    Raises:
        ReflectionLMError: the spec is malformed or its model does not load.
    """
    kind, args = parse_reflection_lm(spec)
    kw = dict(max_new_tokens=max_new_tokens, temperature=temperature,
              max_prompt_tokens=max_prompt_tokens, seed=seed)
    if kind == "openai":
        return OpenAICompatLM(args[0], args[1], max_new_tokens=max_new_tokens,
                              temperature=temperature)
    from grounder.policy import PolicyConfig, PolicyLoadError, load_policy

    if kind == "embedded":
        try:
            with offline_hub():
                policy = load_policy(PolicyConfig(model="embedded"))
            return _grounder_lm(policy, "embedded", **kw)
        except (PolicyLoadError, OSError, ValueError) as err:
            note = EMBEDDED_FALLBACK_NOTE.format(why=str(err).splitlines()[0])
            print(f"note: {note}", file=sys.stderr)
            if notes is not None:
                notes.append(note)
            kind = "tiny"
    if kind == "tiny":
        policy = load_policy(PolicyConfig(tiny=True, seed=seed))
        return _grounder_lm(policy, "tiny", **kw)
    name = args[0]
    with offline_hub():
        try:
            import torch
            from transformers import AutoModelForCausalLM, AutoTokenizer

            model = AutoModelForCausalLM.from_pretrained(name, dtype=torch.float32).eval()
            tokenizer = AutoTokenizer.from_pretrained(name)
            return LocalChatLM(model, tokenizer, name=name, **kw)
        except ValueError:
            pass  # not a causal LM config: try it as an image-text-to-text grounder VLM
        except OSError as err:
            raise ReflectionLMError(f"cannot load reflection LM {name!r}: "
                                    f"{str(err).splitlines()[0]}") from None
        try:
            policy = load_policy(PolicyConfig(model=name, dtype="float32"))
        except PolicyLoadError as err:
            raise ReflectionLMError(str(err)) from None
        return _grounder_lm(policy, name, **kw)


def describe_lm(lm: Any) -> dict[str, Any]:
    """A JSON-ready description of any reflection LM (plain callables included)."""
    if hasattr(lm, "describe"):
        return lm.describe()
    return {"kind": "callable", "name": getattr(lm, "__name__", type(lm).__name__)}


def call_lm(lm: Any, prompt: Any, system: str | None = None) -> str:
    """Call a reflection LM with an optional system prompt.

    LMs of this module take ``system=``; a plain ``str -> str`` callable gets the system
    prompt prepended to the prompt instead.
    """
    import inspect

    text = _as_text(prompt)
    try:
        params = inspect.signature(lm).parameters
    except (TypeError, ValueError):
        params = {}
    if "system" in params or any(p.kind == p.VAR_KEYWORD for p in params.values()):
        out = lm(text, system=system)
    else:
        out = lm(f"{system}\n\n{text}" if system else text)
    return out if isinstance(out, str) else str(out)
