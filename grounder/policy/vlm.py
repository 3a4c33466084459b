"""The command policy: a vision-language model that writes one command per episode.

:class:`CommandPolicy` wraps any ``AutoModelForImageTextToText``: by default the
embedded tiny grounder (a Qwen2-VL warm-started here on the command-space prior,
``model="embedded"``); Qwen3.5-9B or any hub id / folder for real use, loaded by
:func:`load_policy`; a tiny random-init Qwen2-VL / Qwen2.5-VL with ``tiny=True``. Prompt = first frame + instruction + prior (:mod:`.prompts`); the
completion goes through the ``<answer>`` contract (:mod:`.contract`), whose fallbacks
are counted in :attr:`CommandPolicy.counter`.

Sampling is per row (:class:`RowSampler`): the command written for an episode depends on
the call's seed, the episode's instruction and first frame and the sample's index in its
group, never on the other episodes of the generation batch.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from grounder.policy.contract import (
    TAGS,
    FallbackCounter,
    ParsedCommand,
    next_tags,
    parse_completion,
    token_limit,
)
from grounder.policy.prompts import DEFAULT_PRIOR, build_messages, load_prior_rules

REAL_MODEL = "Qwen/Qwen3.5-9B"  # the paper's policy (a hub id: not downloadable here)
EMBEDDED_NAME = "embedded"
# The embedded tiny grounder: a Qwen2-VL trained here by python -m grounder.recipes.warm_start
# (see its DATA.md). It is the package's default policy, so everything runs offline.
EMBEDDED_DIR = Path(__file__).parent / "embedded"
# Shipped grounders by name: the default and the earlier ones, kept so that tables made
# with them can be remade: embedded-v2 (the same language model on an 84 px tower that
# barely tells the shape task's shapes apart) and embedded-v1 (its colour-shape layout and
# first prior rules).
EMBEDDED_MODELS: dict[str, Path] = {EMBEDDED_NAME: EMBEDDED_DIR,
                                    "embedded-v2": Path(__file__).parent / "embedded_v2",
                                    "embedded-v1": Path(__file__).parent / "embedded_v1"}
DEFAULT_MODEL = EMBEDDED_NAME
# The LoRA adapters GRPO trained on the embedded world, one per task family (MiniVLA;
# scripts/train_embedded_grounder.sh made them): the evaluator's ``grounder`` and the
# probes' grounder rewrite source take the task's family's.
SHIPPED_ADAPTERS: dict[str, Path] = {
    "vl_think": Path(__file__).parent / "adapters" / "embedded_vl_think",
    "rl4vla": Path(__file__).parent / "adapters" / "embedded_rl4vla",
}
SHIPPED_ADAPTER = SHIPPED_ADAPTERS["vl_think"]
# Written by grounder.train beside an adapter: its base model and prompt.
ADAPTER_SETTINGS_FILE = "grounder_policy.json"
# Placeholder tokens an untrained model can emit; generating one breaks the next forward
# ("Image features and image tokens do not match"), so they are suppressed.
PLACEHOLDERS = ("<|image_pad|>", "<|video_pad|>", "<|vision_start|>", "<|vision_end|>")


def row_seed(seed: int, instruction: str, image: np.ndarray, sample: int) -> int:
    """The seed of one row's sampling generator: a stable hash (SHA-256, unlike Python's
    salted ``hash``) of the call's ``seed``, the row's instruction, its image (shape and
    bytes) and ``sample``, the row's index in its group of ``num_return_sequences``."""
    image = np.ascontiguousarray(image, np.uint8)
    h = hashlib.sha256()
    for part in (str(int(seed)), instruction, str(image.shape), str(int(sample))):
        h.update(part.encode("utf-8"))
        h.update(b"\0")
    h.update(image.tobytes())
    return int.from_bytes(h.digest()[:8], "little") & (2**63 - 1)


# Sampling settings under which generate() adds no warper of its own (see row_sampler).
NEUTRAL_WARPERS: dict[str, Any] = {"temperature": 1.0, "top_k": 0, "top_p": 1.0}


def row_sampler(seeds: Sequence[int], temperature: float, top_k: int, top_p: float,
                first: Sequence[Any] = ()) -> Any:
    """The ``logits_processor`` list of a sampled :meth:`CommandPolicy.generate`: the
    processors ``first`` (a :class:`TagGrammar`), HF's own temperature / top-k / top-p
    warpers, in the order ``generate`` applies them, then a :class:`RowSampler` over
    ``seeds`` (one per row). In transformers 5.x ``generate``
    runs a custom ``logits_processor`` *before* the warpers it adds for ``do_sample=True``,
    so they are applied here instead and ``generate`` is called with neutral ones
    (:data:`NEUTRAL_WARPERS`); its own ``torch.multinomial`` then has one token of
    nonzero probability per row to pick (any warper left from a model's generation config
    keeps the most likely token, so it cannot undo the draw)."""
    from transformers import (
        LogitsProcessorList,
        TemperatureLogitsWarper,
        TopKLogitsWarper,
        TopPLogitsWarper,
    )

    procs: list[Any] = list(first)
    if temperature != 1.0:
        procs.append(TemperatureLogitsWarper(temperature))
    if top_k:
        procs.append(TopKLogitsWarper(top_k=top_k))
    if top_p < 1.0:
        procs.append(TopPLogitsWarper(top_p=top_p))
    return LogitsProcessorList([*procs, RowSampler(seeds)])


class RowSampler:
    """A logits processor (``transformers``' protocol: ``(input_ids, scores) -> scores``)
    that samples each row's next token with the row's own ``torch.Generator`` and masks
    every other token to ``-inf``.

    With one ``torch.manual_seed`` per call and HF's batched ``torch.multinomial``, row
    ``k``'s draws depend on how many rows precede it, so an episode's command changed with
    the episodes it was batched with. Here row ``k`` draws one uniform per step from
    ``torch.Generator().manual_seed(seeds[k])`` (on the CPU, whatever the model's device)
    and picks the token by inverse CDF of its own softmax: its sample depends on its own
    logits and seed only. Rows that have finished keep drawing (HF pads them), which
    touches no other row.

    Args:
        seeds: one seed per row of the expanded batch (rows x num_return_sequences,
            row-major, as ``generate`` expands them), e.g. from :func:`row_seed`.
    """

    def __init__(self, seeds: Sequence[int]) -> None:
        import torch

        self.generators = [torch.Generator().manual_seed(int(s)) for s in seeds]

    def __call__(self, input_ids: Any, scores: Any) -> Any:
        """Scores with all but the drawn token of each row set to ``-inf``."""
        import torch

        if scores.shape[0] != len(self.generators):
            raise ValueError(f"{scores.shape[0]} rows but {len(self.generators)} generators")
        u = torch.stack([torch.rand((), generator=g, dtype=torch.float64)
                         for g in self.generators]).to(scores.device)
        probs = torch.softmax(scores.double(), dim=-1)
        cdf = probs.cumsum(-1)
        # The first token whose cumulative mass exceeds u * total: never a zero-mass one.
        pick = torch.searchsorted(cdf, (u * cdf[:, -1]).unsqueeze(1), right=True)
        pick = pick.clamp_(max=scores.shape[-1] - 1)
        out = torch.full_like(scores, float("-inf"))
        return out.scatter_(1, pick, 0.0)


class TagGrammar:
    """A logits processor that keeps a completion's tags in their order
    (:func:`~grounder.policy.contract.next_tags`): of ``<think>``, ``</think>``,
    ``<answer>``, ``</answer>``, only the next one due may be sampled, and ``</answer>``
    not right after ``<answer>`` (an empty answer). The tiny grounder otherwise closes a
    think block with ``</answer>`` on some instructions worded unlike its training data,
    and the contract then falls back on the tail of its thinking.

    Each row is read from its own generated tokens only, so rows stay independent of
    each other (the batch invariance of :class:`RowSampler`).

    Args:
        tag_ids: the token id of each tag in :data:`~grounder.policy.contract.TAGS`.
        thinking: the completion thinks first.
        prompt_length: tokens of the (left-padded) prompt, after which generation starts.
    """

    def __init__(self, tag_ids: dict[str, int], thinking: bool, prompt_length: int) -> None:
        self.tag_ids = dict(tag_ids)
        self.tag_of = {i: t for t, i in self.tag_ids.items()}
        self.thinking = bool(thinking)
        self.prompt_length = int(prompt_length)

    @classmethod
    def for_tokenizer(cls, tokenizer: Any, thinking: bool,
                      prompt_length: int) -> TagGrammar | None:
        """The grammar over ``tokenizer``'s tag tokens; None when a tag is not one token
        of its vocabulary (a grammar over split tags would need a trie: not constrained)."""
        vocab = tokenizer.get_vocab()
        if not all(t in vocab for t in TAGS):
            return None
        return cls({t: vocab[t] for t in TAGS}, thinking, prompt_length)

    def __call__(self, input_ids: Any, scores: Any) -> Any:
        """Scores with the tags not due next set to ``-inf``."""
        generated = input_ids[:, self.prompt_length:].tolist()
        for row, tokens in enumerate(generated):
            written = [self.tag_of[t] for t in tokens if t in self.tag_of]
            allowed = next_tags(written, self.thinking)
            if tokens and tokens[-1] == self.tag_ids["<answer>"]:
                allowed = allowed - {"</answer>"}
            for tag, token in self.tag_ids.items():
                if tag not in allowed:
                    scores[row, token] = float("-inf")
        return scores


class PolicyLoadError(RuntimeError):
    """The policy model or checkpoint cannot be loaded."""


@dataclass
class PolicyConfig:
    """Configuration of a :class:`CommandPolicy`.

    Attributes:
        model: ``embedded`` (the shipped tiny grounder, :data:`EMBEDDED_DIR`; default),
            or a hub name / local path of a VLM (``Qwen/Qwen3.5-9B`` for real use);
            ignored with ``tiny``.
        tiny: build a tiny random-init Qwen-VL (``tiny_kind``) instead of loading.
        tiny_kind: ``qwen2_vl``, ``qwen2_5_vl`` or ``qwen3_vl``.
        adapter: optional LoRA adapter folder (a trained grounder) loaded with PEFT.
        prompt_set: ``guided`` or ``simple``.
        thinking: let the model reason in ``<think>`` before answering; None = the model's
            own default (:func:`default_thinking`).
        prior_rules: ``derived``, ``derived_v3``, ``reference``, ``none`` or a rules file;
            None = the model's own (:func:`default_prior_rules`).
        vla_name: backend name of the VLA the commands are for (sets the length limit).
        mode: ``eval`` (150-char tail fallback) or ``train`` (200).
        temperature / top_p / top_k: sampling (paper's evaluation values); 0 = greedy.
        max_new_tokens: generation budget (None: 48, or 160 when thinking).
        tag_grammar: decode under :class:`TagGrammar` (the contract's tags only in their
            order); GRPO samples its candidates without it (its format reward teaches the
            order), so a trained policy is judged on what it writes freely there.
        seed: base seed of sampling.
        dtype: torch dtype name for real models (a warm-started grounder is always float32).
    """

    model: str = DEFAULT_MODEL
    tiny: bool = False
    tiny_kind: str = "qwen2_vl"
    adapter: str | None = None
    prompt_set: str = "guided"
    thinking: bool | None = None
    prior_rules: str | None = None
    vla_name: str | None = None
    mode: str = "eval"
    temperature: float = 0.6
    top_p: float = 0.95
    top_k: int = 20
    max_new_tokens: int | None = None
    tag_grammar: bool = True
    seed: int = 0
    dtype: str = "bfloat16"


@dataclass
class PolicyOutput:
    """One generated command: the raw completion and its parse."""

    instruction: str
    completion: str
    parsed: ParsedCommand
    extra: dict = field(default_factory=dict)

    @property
    def command(self) -> str:
        """The text the VLA receives."""
        return self.parsed.command


class CommandPolicy:
    """A VLM command policy.

    Args:
        model: an image-text-to-text model with ``generate``.
        tokenizer: its tokenizer (with a chat template).
        image_processor: a Qwen-VL image processor (``Qwen2VLImageProcessorPil``) —
            inputs are built here, as the processors cannot be built without
            torchvision, which does not import beside the CPU torch; or None when ``processor`` is given.
        processor: a full multimodal processor (real models where it loads).
        config: a :class:`PolicyConfig`.

    Attributes:
        row_sampling: sample each row with its own generator (:class:`RowSampler`; the
            default). False restores the earlier batch-dependent sampler — one
            ``torch.manual_seed`` per call and HF's batched multinomial, so a row's sample
            depends on the rows beside it — for ``benchmarks/policy_batch_invariance.py``.
    """

    row_sampling: bool = True

    def __init__(self, model: Any, tokenizer: Any, image_processor: Any = None, *,
                 processor: Any = None, config: PolicyConfig | None = None) -> None:
        self.model = model
        self.tokenizer = tokenizer
        self.image_processor = image_processor
        self.processor = processor
        self.config = config or PolicyConfig()
        if self.config.thinking is None:
            self.config = replace(self.config, thinking=not self.config.tiny
                                  and default_thinking(self.config.model))
        if self.config.prior_rules is None:
            self.config = replace(self.config, prior_rules=DEFAULT_PRIOR if self.config.tiny
                                  else default_prior_rules(self.config.model))
        self.prior_text = load_prior_rules(self.config.prior_rules) if (
            self.config.prompt_set == "guided") else ""
        self.counter = FallbackCounter()
        self.max_tokens = token_limit(self.config.vla_name)
        vocab = tokenizer.get_vocab()
        self._suppress = [vocab[t] for t in PLACEHOLDERS if t in vocab]
        self._image_token = "<|image_pad|>"

    # ---- prompts -------------------------------------------------------------------------
    def messages(self, instruction: str) -> list[dict]:
        """The chat messages for one instruction."""
        c = self.config
        return build_messages(instruction, prompt_set=c.prompt_set, thinking=c.thinking,
                              prior_rules=self.prior_text)

    def prompt(self, instruction: str) -> str:
        """The chat-template text of one instruction (image placeholder unexpanded)."""
        return self.tokenizer.apply_chat_template(
            self.messages(instruction), tokenize=False, add_generation_prompt=True,
            enable_thinking=self.config.thinking)

    def encode(self, images: np.ndarray, instructions: Sequence[str]) -> dict[str, Any]:
        """Model inputs for a batch (left-padded for generation)."""
        from PIL import Image

        prompts = [self.prompt(i) for i in instructions]
        pil = [Image.fromarray(np.asarray(im, np.uint8)) for im in images]
        if self.processor is not None:
            return dict(self.processor(text=prompts, images=pil, return_tensors="pt",
                                       padding=True))
        vis = self.image_processor(images=pil, return_tensors="pt")
        merge = getattr(self.image_processor, "merge_size", 2)
        texts = []
        for prompt, thw in zip(prompts, vis["image_grid_thw"]):
            n = int(thw.prod()) // (merge * merge)
            texts.append(prompt.replace(self._image_token, self._image_token * n, 1))
        enc = self.tokenizer(texts, return_tensors="pt", padding=True, padding_side="left")
        # Token types (0 text, 1 image), as a Qwen-VL processor returns them: without
        # them a forward pass with images fails and generation falls back to 1-D positions
        # for the image tokens instead of Qwen-VL's 3-D (M-RoPE) positions.
        image_id = self.tokenizer.convert_tokens_to_ids(self._image_token)
        mm_types = (enc["input_ids"] == image_id).int()
        return {**dict(enc), "mm_token_type_ids": mm_types,
                "pixel_values": vis["pixel_values"], "image_grid_thw": vis["image_grid_thw"]}

    # ---- generation ----------------------------------------------------------------------
    def generate(self, images: np.ndarray, instructions: Sequence[str], *,
                 num_return_sequences: int = 1, seed: int | None = None,
                 count: bool = True) -> list[PolicyOutput]:
        """Commands for a batch of (first frame, instruction); ``num_return_sequences``
        samples per row (a GRPO group), row-major. Never raises on a bad completion.

        Batch-invariant: row ``i``'s ``j``-th sample is drawn with its own generator,
        seeded by :func:`row_seed` from ``seed`` (default ``config.seed``), the row's
        instruction and image and ``j`` (:class:`RowSampler`), so it is the same whatever
        other rows share the call, in any order; greedy decoding (``temperature`` 0) needs
        no seed (and its group of ``num_return_sequences`` is copies of one completion).
        Two rows with the same instruction and image get the same samples.
        """
        import torch

        c = self.config
        images = np.asarray(images)
        if images.ndim == 3:
            images = images[None]
        if len(images) != len(instructions):
            raise ValueError(f"{len(images)} images but {len(instructions)} instructions")
        inputs = self.encode(images, instructions)
        base = c.seed if seed is None else seed
        sample = c.temperature > 0
        gen_kwargs: dict[str, Any] = dict(
            max_new_tokens=c.max_new_tokens or (160 if c.thinking else 48), do_sample=sample,
            num_return_sequences=num_return_sequences if sample else 1,
            pad_token_id=self.tokenizer.pad_token_id,
            suppress_tokens=self._suppress or None)
        grammar = (TagGrammar.for_tokenizer(self.tokenizer, c.thinking,
                                            inputs["input_ids"].shape[1])
                   if c.tag_grammar else None)
        # Greedy or HF's own sampler run these before their warpers; RowSampler after them.
        procs: list[Any] = [grammar] if grammar is not None else []
        if sample and not self.row_sampling:  # the batch-dependent sampler (benchmarks)
            torch.manual_seed(base)
            gen_kwargs.update(temperature=c.temperature, top_p=c.top_p, top_k=c.top_k)
        elif sample:
            # Each row's token is drawn by RowSampler; HF's multinomial is forced to it.
            seeds = [row_seed(base, instruction, image, j)
                     for image, instruction in zip(images, instructions)
                     for j in range(num_return_sequences)]
            gen_kwargs.update(NEUTRAL_WARPERS)
            procs = row_sampler(seeds, c.temperature, c.top_k, c.top_p, first=procs)
        if procs:
            from transformers import LogitsProcessorList

            gen_kwargs["logits_processor"] = LogitsProcessorList(procs)
        with torch.no_grad():
            out = self.model.generate(**inputs, **gen_kwargs)
        new = out[:, inputs["input_ids"].shape[1]:]
        texts = self.tokenizer.batch_decode(new, skip_special_tokens=False)
        if not sample:  # a greedy group: HF refuses num_return_sequences > 1; all alike
            texts = [t for t in texts for _ in range(num_return_sequences)]
        eos = self.tokenizer.eos_token or "<|im_end|>"
        outputs = []
        for k, text in enumerate(texts):
            text = text.split(eos)[0].replace(self.tokenizer.pad_token or "\0", "")
            instruction = instructions[k // num_return_sequences]
            parsed = parse_completion(text, instruction, mode=c.mode,
                                      max_tokens=self.max_tokens, thinking=c.thinking)
            if count:
                self.counter.add(parsed)
            outputs.append(PolicyOutput(instruction, text, parsed))
        return outputs

    def describe(self) -> dict[str, Any]:
        """A JSON-ready description for logs and table notes."""
        c = self.config
        return {"model": "tiny-" + c.tiny_kind if c.tiny else c.model,
                "adapter": shown_path(c.adapter),
                "prompt_set": c.prompt_set, "thinking": c.thinking,
                "prior_rules": c.prior_rules if c.prompt_set == "guided" else None,
                "tag_grammar": c.tag_grammar}


def shown_path(path: str | Path | None) -> str | None:
    """``path`` as a result file records it: relative to the repository when inside it
    (a shipped adapter), so that no machine's absolute path is written."""
    if path is None:
        return None
    root = Path(__file__).resolve().parents[2]
    resolved = Path(path).resolve()
    return str(resolved.relative_to(root)) if resolved.is_relative_to(root) else str(path)


def load_embedded(path: str | Path = EMBEDDED_DIR) -> tuple[Any, Any, Any]:
    """(model, tokenizer, image_processor) of a folder written by
    :mod:`grounder.recipes.warm_start` (the shipped :data:`EMBEDDED_DIR` by default).

    The image processor is rebuilt from the saved ``preprocessor_config.json`` as the PIL
    class (no AutoProcessor: it needs torchvision). Always float32: the model
    is tiny and CPU bf16 is slower.

    Raises:
        PolicyLoadError: the folder or one of its files is missing / unreadable.
    """
    from transformers import AutoModelForImageTextToText, PreTrainedTokenizerFast
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import (
        Qwen2VLImageProcessorPil,
    )

    folder = Path(path)
    needed = ("config.json", "model.safetensors", "tokenizer.json", "preprocessor_config.json")
    missing = [f for f in needed if not (folder / f).is_file()]
    if missing:
        raise PolicyLoadError(
            f"no embedded grounder at {folder} ({', '.join(missing)} missing); train it with "
            "`python -m grounder.recipes.warm_start` (see grounder/policy/embedded/DATA.md)")
    try:
        model = AutoModelForImageTextToText.from_pretrained(folder).float().eval()
        tokenizer = PreTrainedTokenizerFast.from_pretrained(folder)
        image_processor = Qwen2VLImageProcessorPil.from_pretrained(folder)
    except (OSError, ValueError) as err:
        raise PolicyLoadError(f"cannot load the embedded grounder at {folder}: "
                              f"{str(err).splitlines()[0]}") from None
    return model, tokenizer, image_processor


def model_fields(name: str) -> dict[str, Any]:
    """The :class:`PolicyConfig` fields of a policy-model name as the CLIs take it:
    ``tiny`` / ``tiny-qwen2_5_vl`` (random-init, of that kind), ``embedded``, or a hub id /
    folder."""
    tiny = name.startswith("tiny")
    kind = name.split("-", 1)[1] if tiny and "-" in name else "qwen2_vl"
    return {"model": name, "tiny": tiny, "tiny_kind": kind}


def _model_folder(model: str | Path) -> Path:
    """The folder a policy-model name points at (:data:`EMBEDDED_MODELS` by name)."""
    return EMBEDDED_MODELS.get(str(model), Path(model))


def warm_start_config(model: str | Path) -> dict[str, Any] | None:
    """The ``train_config.json`` of a grounder that :mod:`grounder.recipes.warm_start`
    wrote (``embedded`` or a folder), or None for any other model."""
    import json

    meta = _model_folder(model) / "train_config.json"
    if not meta.is_file():
        return None
    saved = json.loads(meta.read_text())
    return saved if "think_fraction" in saved else None


def default_thinking(model: str) -> bool:
    """Whether a policy model thinks by default: a warm-started grounder (the embedded one
    or a folder of its kind) does when its warm start put a ``<think>`` on most rows
    (``think_fraction``), as the shipped one is trained; any other model answers directly
    (the paper's setting)."""
    saved = warm_start_config(model)
    return saved is not None and float(saved.get("think_fraction", 0.0)) >= 0.5


def default_prior_rules(model: str) -> str:
    """The prior rules a policy model's guided prompt carries by default: those its warm
    start was trained with (a warm-started grounder's ``train_config.json``), else
    ``derived``. A grounder prompted with other rules than it learnt reads a prompt it
    never saw."""
    saved = warm_start_config(model)
    return str(saved.get("prior_rules") or DEFAULT_PRIOR) if saved else DEFAULT_PRIOR


def adapter_settings(adapter: str | Path) -> dict[str, Any]:
    """The :class:`PolicyConfig` fields an adapter was trained with (base model, prompt
    set, thinking, prior rules), from the ``grounder_policy.json`` that
    :mod:`grounder.train` writes beside it; empty for an adapter without one."""
    import json

    meta = Path(adapter) / ADAPTER_SETTINGS_FILE
    if not meta.is_file():
        return {}
    saved = json.loads(meta.read_text())
    out: dict[str, Any] = {k: saved[k] for k in ("prompt_set", "thinking", "prior_rules")
                           if k in saved}
    if saved.get("policy_model") is not None:
        out.update(model_fields(saved["policy_model"]))
    return out


def load_policy(config: PolicyConfig | None = None, **overrides: Any) -> CommandPolicy:
    """Build a :class:`CommandPolicy` from a config (fields overridable by keyword).

    With an ``adapter`` that carries its training settings (:func:`adapter_settings`), the
    base model and prompt are the adapter's: a LoRA only works on the model it was
    trained on, with the prompt it was trained under.

    Raises:
        PolicyLoadError: the model path / adapter does not exist or does not load.
    """
    import dataclasses

    config = dataclasses.replace(config or PolicyConfig(), **overrides)
    if config.adapter is not None:
        if not Path(config.adapter).is_dir():
            raise PolicyLoadError(f"no policy adapter at {config.adapter}")
        config = dataclasses.replace(config, **adapter_settings(config.adapter))
    if config.tiny:
        from grounder.policy.tiny import build_tiny_qwen_vl

        model, tokenizer, image_processor = build_tiny_qwen_vl(config.tiny_kind, config.seed)
        processor = None
    elif config.model in EMBEDDED_MODELS or warm_start_config(config.model) is not None:
        # The embedded grounder or another warm-start folder: loaded alike (float32), so a
        # candidate grounder is measured as it would run once shipped (not in bf16).
        model, tokenizer, image_processor = load_embedded(_model_folder(config.model))
        processor = None
    else:
        import torch
        from transformers import AutoModelForImageTextToText, AutoProcessor, AutoTokenizer

        local = Path(config.model)
        if (local.exists() or config.model.startswith((".", "/"))) and not (
                local / "config.json").is_file():
            raise PolicyLoadError(f"no policy model at {config.model} (config.json missing)")
        try:
            model = AutoModelForImageTextToText.from_pretrained(
                config.model, dtype=getattr(torch, config.dtype)).eval()
            tokenizer = AutoTokenizer.from_pretrained(config.model)
        except OSError as err:
            raise PolicyLoadError(f"cannot load policy model {config.model!r}: "
                                  f"{str(err).splitlines()[0]}") from None
        try:
            processor, image_processor = AutoProcessor.from_pretrained(config.model), None
        except Exception:  # noqa: BLE001 — no torchvision: build inputs ourselves
            from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import (
                Qwen2VLImageProcessorPil,
            )

            processor = None
            if (local / "preprocessor_config.json").is_file():
                # A saved tiny grounder (warm_start / GRPO output): keep its image size.
                image_processor = Qwen2VLImageProcessorPil.from_pretrained(local)
            else:
                patch = getattr(getattr(model.config, "vision_config", None), "patch_size", 14)
                image_processor = Qwen2VLImageProcessorPil(patch_size=patch)
    if config.adapter is not None:
        from peft import PeftModel

        model = PeftModel.from_pretrained(model, config.adapter).eval()
    return CommandPolicy(model, tokenizer, image_processor, processor=processor, config=config)
