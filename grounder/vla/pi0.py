"""pi0 / pi0.5 backend around transformers' own ``PI0ForConditionalGeneration``.

pi0 is a PaliGemma VLM (SigLIP vision tower, projector, Gemma LM) whose per-layer KV cache
conditions a Gemma "action expert" that integrates a flow from Gaussian noise to an action
chunk (``num_inference_steps`` Euler steps, 10 by default). This module drives it
without transformers' ``PI0Processor``: that processor's image processor is a
``TorchvisionBackend`` and torchvision does not import beside the CPU torch here, so the
numeric preprocessing is replicated with PIL + numpy (see :func:`preprocess_images`).

Prompt layout (one camera), as in openpi / lerobot::

    [<image> x n_patches] [BOS] command "\\n" [<pad> ...]      # pi0, 48 text tokens
    [<image> x n_patches] [BOS] "Task: {command}, State: ..;\\nAction: " [<pad> ...]  # pi0.5

The text part (BOS included) is always right-padded to exactly ``max_prompt_tokens``, so a
row's computation never depends on its batch-mates (exact common random numbers across
batches). A longer prompt is cut to the limit as openpi's ``PaligemmaTokenizer`` does (the
tail, pi0's "\\n" included, is dropped), with a warning once per command and a count in
``truncated_commands``; ``long_prompt="error"`` raises a one-line :class:`VLAError` instead.
(transformers' ``PI0Processor`` applies ``max_length=48`` to the whole string, image tokens
included, without truncation, so it never enforces the text limit: openpi's rule is the
one the checkpoints were trained with.)

Tests use ``load_pi0(tiny=True)``: a random-init model a few hundred KB in size and a
byte-level BPE tokenizer trained locally, so nothing is downloaded;
``load_pi0(tiny=True, published_layout=True)`` keeps the published configs' layout (224 px
images in 14 px patches, 8-head multi-query Gemma attention shared by VLM and expert,
50-step chunks of 32-dim actions) at a few hundred thousand parameters.
"""

from __future__ import annotations

import json
import warnings
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image

from grounder.vla.base import (
    ACTION_DIM,
    ContinuousVLA,
    VLAError,
    WhiteBoxVLA,
    check_batch,
    check_images,
)

__all__ = [
    "PI0VLA",
    "build_tiny_pi0",
    "load_pi0",
    "preprocess_images",
    "tiny_tokenizer",
]

# PI0ImageProcessor constants (IMAGENET_STANDARD_MEAN/STD): pixels end up in [-1, 1].
_IMAGE_MEAN = np.array([0.5, 0.5, 0.5], dtype=np.float32)
_IMAGE_STD = np.array([0.5, 0.5, 0.5], dtype=np.float32)
# openpi's defaults: pi0 tokenises the prompt to 48 tokens, pi0.5 to 200 (state is in it).
_DEFAULT_PROMPT_TOKENS = {"pi0": 48, "pi05": 200}
_STATE_BINS = 256  # pi0.5 discretises the normalised state into 256 bins in the prompt


# ---- preprocessing ------------------------------------------------------------------------
def preprocess_images(images: np.ndarray, image_size: int) -> np.ndarray:
    """uint8 (B, H, W, 3) -> float32 (B, 3, S, S) pixel values, as ``PI0ImageProcessor`` does.

    The processor (torchvision backend) resizes keeping the aspect ratio so the image fits
    in ``S x S`` (bicubic), rescales by 1/255, normalises with mean = std = 0.5, then pads
    bottom/right with 0 *after* normalisation (i.e. mid-grey). Here PIL's bicubic resize
    stands in for torchvision's antialiased bicubic: values agree to within resampling
    round-off, not bit for bit.
    """
    out = np.zeros((len(images), 3, image_size, image_size), dtype=np.float32)
    for i, img in enumerate(images):
        h, w = img.shape[:2]
        scale = min(image_size / h, image_size / w)
        # int() truncation as in transformers' get_image_size_for_max_height_width
        nh, nw = max(1, int(h * scale)), max(1, int(w * scale))
        pil = Image.fromarray(img)
        if (nh, nw) != (h, w):
            pil = pil.resize((nw, nh), Image.Resampling.BICUBIC)
        arr = (np.asarray(pil, dtype=np.float32) / 255.0 - _IMAGE_MEAN) / _IMAGE_STD
        out[i, :, :nh, :nw] = arr.transpose(2, 0, 1)
    return out


def _clean_command(command: str) -> str:
    # openpi's PaligemmaTokenizer (and transformers' PI05Processor) clean the task this way;
    # a newline inside the command would otherwise collide with pi0's "\n" terminator.
    return command.strip().replace("_", " ").replace("\n", " ")


class _Norm:
    """Affine (un)normalisation from dataset statistics: mean/std or q01/q99."""

    def __init__(self, stats: dict[str, Any], prefer: str, dim: int, what: str):
        has_q = "q01" in stats and "q99" in stats
        has_ms = "mean" in stats and "std" in stats
        if not (has_q or has_ms):
            raise VLAError(f"{what} stats need 'mean'+'std' or 'q01'+'q99', got {sorted(stats)}")
        self.mode = "quantile" if has_q and (prefer == "quantile" or not has_ms) else "mean_std"
        keys = ("q01", "q99") if self.mode == "quantile" else ("mean", "std")
        a, b = (np.asarray(stats[k], dtype=np.float64).reshape(-1) for k in keys)
        if len(a) < dim or len(b) < dim:
            raise VLAError(f"{what} stats have {len(a)} dims, need at least {dim}")
        self.a, self.b = a, b

    def normalize(self, x: np.ndarray) -> np.ndarray:
        a, b = self.a[: x.shape[-1]], self.b[: x.shape[-1]]
        if self.mode == "quantile":  # PI05Processor.normalize: map [q01, q99] to [-1, 1]
            return 2.0 * (x - a) / np.where(b - a == 0, 1e-8, b - a) - 1.0
        return (x - a) / (b + 1e-8)  # PI0Processor.normalize

    def unnormalize(self, x: np.ndarray) -> np.ndarray:
        a, b = self.a[: x.shape[-1]], self.b[: x.shape[-1]]
        if self.mode == "quantile":
            return (x + 1.0) / 2.0 * np.where(b - a == 0, 1e-8, b - a) + a
        return x * (b + 1e-8) + a


def _split_stats(stats: dict[str, Any] | None) -> tuple[dict | None, dict | None]:
    """``{"action": {...}, "state": {...}}`` (openpi's ``"actions"`` too, also inside its
    ``{"norm_stats": ...}`` file), flat action stats, or processor-config keys."""
    if not stats:
        return None, None
    if isinstance(stats.get("norm_stats"), dict):  # openpi's norm_stats.json
        stats = stats["norm_stats"]
    if "action" in stats or "actions" in stats or "state" in stats:
        return stats.get("action", stats.get("actions")), stats.get("state")
    action = {k.removeprefix("actions_"): v for k, v in stats.items() if k.startswith("actions_")}
    state = {k.removeprefix("state_"): v for k, v in stats.items() if k.startswith("state_")}
    if action or state:  # PI0Processor / PI05Processor attribute names
        action = {k: v for k, v in action.items() if v is not None}
        state = {k: v for k, v in state.items() if v is not None}
        return action or None, state or None
    return stats, None


# ---- the backend --------------------------------------------------------------------------
class PI0VLA(ContinuousVLA, WhiteBoxVLA):
    """pi0 (or pi0.5) as a :class:`ContinuousVLA` and :class:`WhiteBoxVLA`.

    Attributes:
        model: the ``PI0ForConditionalGeneration`` / ``PI05ForConditionalGeneration``.
        tokenizer: a fast tokenizer (offsets are used to find the command's tokens).
        variant: ``"pi0"`` (state through the expert's state token) or ``"pi05"`` (state
            discretised into the prompt).
        chunk_size: actions per chunk (``config.chunk_size``).
        max_prompt_tokens: text tokens (BOS included) the prompt is cut and padded to.
        num_inference_steps: Euler steps of the flow (default ``config.num_inference_steps``).
        long_prompt: ``"truncate"`` (openpi's rule: cut to ``max_prompt_tokens``, warn once
            per command) or ``"error"`` (a one-line :class:`VLAError` naming the lengths).
        require_state_stats: states passed without state statistics are an error (a real
            checkpoint was trained on normalised states; raw ones would be silently wrong).
        truncated_commands: ``Counter`` command -> how many times it was truncated.
    """

    name = "pi0"

    def __init__(
        self,
        model: Any,
        tokenizer: Any,
        *,
        action_dim: int = ACTION_DIM,
        max_prompt_tokens: int | None = None,
        unnorm_stats: dict[str, Any] | None = None,
        checkpoint: str | None = None,
        long_prompt: str = "truncate",
        require_state_stats: bool = False,
        num_inference_steps: int | None = None,
    ) -> None:
        if long_prompt not in ("truncate", "error"):
            raise VLAError(f"long_prompt must be 'truncate' or 'error', got {long_prompt!r}")
        cfg = model.config
        self.model = model.eval()
        self.tokenizer = tokenizer
        self.checkpoint = checkpoint
        self.variant = "pi05" if cfg.model_type == "pi05" else "pi0"
        self.chunk_size = int(cfg.chunk_size)
        self.max_action_dim = int(cfg.max_action_dim)
        self.max_state_dim = int(getattr(cfg, "max_state_dim", 0) or 0)  # pi0.5 has none
        self.num_inference_steps = int(num_inference_steps or cfg.num_inference_steps)
        if not 1 <= action_dim <= self.max_action_dim:
            raise VLAError(f"action_dim must be in 1..{self.max_action_dim}, got {action_dim}")
        self.action_dim = int(action_dim)
        self.max_prompt_tokens = int(max_prompt_tokens or _DEFAULT_PROMPT_TOKENS[self.variant])
        vision = cfg.vlm_config.vision_config
        self.image_size = int(vision.image_size)
        self.num_image_tokens = (self.image_size // int(vision.patch_size)) ** 2
        self.image_token_id = int(cfg.vlm_config.image_token_id)
        self.pad_token_id = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else 0
        self.bos_token_id = tokenizer.bos_token_id
        prefer = "quantile" if self.variant == "pi05" else "mean_std"
        action_stats, state_stats = _split_stats(unnorm_stats)
        self.action_norm = (
            _Norm(action_stats, prefer, self.action_dim, "action") if action_stats else None
        )
        self.state_norm = _Norm(state_stats, prefer, 1, "state") if state_stats else None
        self.long_prompt = long_prompt
        self.require_state_stats = bool(require_state_stats)
        self.truncated_commands: Counter[str] = Counter()
        self._warned: set[str] = set()
        p = next(model.parameters())
        self.device, self.dtype = p.device, p.dtype
        # transformers 5.27: PI0ForConditionalGeneration.model (PI0Model) .vlm (PaliGemmaModel)
        self._vlm = model.model.vlm
        self._llm_layers = self._vlm.language_model.layers
        self._expert_layers = model.model.dit.layers

    # -- prompt ----------------------------------------------------------------------------
    def _prompt_text(self, command: str, state_tokens: str | None) -> tuple[str, int, int]:
        """Text after BOS and the [start, end) character span of the command in it."""
        task = _clean_command(command)
        if self.variant == "pi05":  # PI05Processor.build_prompts
            head = "Task: "
            tail = (f", State: {state_tokens}" if state_tokens is not None else "") + ";\nAction: "
        else:  # PI0Processor.build_prompts / openpi: command then "\n"
            head, tail = "", "\n"
        return head + task + tail, len(head), len(head) + len(task)

    def _encode(
        self, commands: list[str], states: np.ndarray | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Token ids (B, P), attention mask, command-token mask and last-token index."""
        P, B = self.max_prompt_tokens, len(commands)
        ids = torch.full((B, P), self.pad_token_id, dtype=torch.long)
        mask = torch.zeros((B, P), dtype=torch.long)
        instr = torch.zeros((B, P), dtype=torch.bool)
        last = torch.zeros(B, dtype=torch.long)
        state_strs: list[str | None] = [None] * B
        if self.variant == "pi05" and states is not None:
            # PI05Processor: bucketize the [-1, 1]-normalised state into 256 bins
            bins = np.linspace(-1, 1, _STATE_BINS + 1)[:-1]
            disc = np.digitize(states, bins, right=False) - 1
            state_strs = [" ".join(map(str, row.tolist())) for row in disc]
        for b, command in enumerate(commands):
            text, c0, c1 = self._prompt_text(command, state_strs[b])
            enc = self.tokenizer(text, add_special_tokens=False, return_offsets_mapping=True)
            toks, offs = list(enc["input_ids"]), list(enc["offset_mapping"])
            if self.bos_token_id is not None:
                toks, offs = [self.bos_token_id, *toks], [(0, 0), *offs]
            if len(toks) > P:
                if self.long_prompt == "error":
                    raise VLAError(
                        f"{self.variant}: command makes a {len(toks)}-token prompt (BOS and "
                        f"template included), over the limit of {P}; shorten it or pass "
                        f"long_prompt='truncate': {command[:60]!r}"
                    )
                # openpi / lerobot cut the whole text (BOS ... "\n") to the limit
                toks, offs = toks[:P], offs[:P]
                self.truncated_commands[command] += 1
                if command not in self._warned:
                    self._warned.add(command)
                    warnings.warn(
                        f"{self.variant}: command truncated to {P} prompt tokens: {command[:60]!r}",
                        stacklevel=4,
                    )
            n = len(toks)
            ids[b, :n] = torch.tensor(toks, dtype=torch.long)
            mask[b, :n] = 1
            last[b] = n - 1
            for t, (s, e) in enumerate(offs):
                # BOS has an empty span; a token belongs to the command if it overlaps it
                if e > s and s < c1 and e > c0:
                    instr[b, t] = True
        return ids, mask, instr, last

    def _states(self, states: np.ndarray | None, batch: int) -> np.ndarray | None:
        if states is None:
            return None
        states = np.asarray(states, dtype=np.float64)
        if states.ndim == 1:
            states = states[None]
        if states.ndim != 2 or len(states) != batch:
            raise VLAError(f"states must be (B={batch}, state_dim), got {tuple(states.shape)}")
        if self.max_state_dim and states.shape[1] > self.max_state_dim:
            raise VLAError(
                f"state_dim {states.shape[1]} > model max_state_dim {self.max_state_dim}"
            )
        if self.state_norm is None and self.require_state_stats:
            raise VLAError(
                f"{self.checkpoint or self.variant}: states given but no state statistics to "
                "normalise them; pass unnorm_stats with a 'state' entry (e.g. openpi's "
                "norm_stats.json)"
            )
        return self.state_norm.normalize(states) if self.state_norm else states

    def _inputs(
        self, images: np.ndarray, commands: Sequence[str], states: np.ndarray | None
    ) -> dict[str, Any]:
        images = check_images(images)
        commands = check_batch(images, commands)
        B = len(commands)
        states = self._states(states, B)
        ids, text_mask, instr, last = self._encode(commands, states)
        n_img = self.num_image_tokens
        img_ids = torch.full((B, n_img), self.image_token_id, dtype=torch.long)
        pixels = torch.from_numpy(preprocess_images(images, self.image_size))
        zeros = torch.zeros((B, n_img), dtype=torch.bool)
        inputs: dict[str, Any] = {
            "input_ids": torch.cat([img_ids, ids], 1).to(self.device),
            "attention_mask": torch.cat([torch.ones_like(img_ids), text_mask], 1).to(self.device),
            "pixel_values": pixels[:, None].to(self.device, self.dtype),  # one camera
            "pixel_attention_mask": torch.ones((B, 1), dtype=torch.bool, device=self.device),
            "positions": {
                "last_prompt": last + n_img,
                "instruction": torch.cat([zeros, instr], 1),
                "patches": torch.cat([~zeros, torch.zeros_like(instr)], 1),
            },
        }
        if self.variant == "pi0":  # pi0.5 has its state in the prompt
            st = np.zeros((B, self.max_state_dim), dtype=np.float32)
            if states is not None:
                st[:, : states.shape[1]] = states  # zero-pad to max_state_dim
            inputs["state"] = torch.from_numpy(st).to(self.device, self.dtype)
        return inputs

    # -- ContinuousVLA ---------------------------------------------------------------------
    def noise_shape(self, batch: int) -> tuple[int, ...]:
        """(batch, chunk_size, max_action_dim): noise lives in the model's padded action space."""
        return (int(batch), self.chunk_size, self.max_action_dim)

    def sample_actions(self, images: np.ndarray, commands: Sequence[str], noise: np.ndarray,
                       *, states: np.ndarray | None = None) -> np.ndarray:
        """Integrate the flow from caller-supplied ``noise``: same noise -> common random numbers.

        ``noise`` is (B, chunk_size, max_action_dim), or (chunk_size, max_action_dim) to share
        one draw across all rows. Returns float32 (B, chunk_size, action_dim), un-normalised
        with the action stats if any.
        """
        inputs = self._inputs(images, commands, states)
        B = inputs["input_ids"].shape[0]
        noise_t = torch.as_tensor(np.asarray(noise), dtype=self.dtype)
        if noise_t.ndim == 2:
            noise_t = noise_t.expand(B, *noise_t.shape)
        if tuple(noise_t.shape) != self.noise_shape(B):
            raise VLAError(
                f"noise must have shape {self.noise_shape(B)} (or {self.noise_shape(B)[1:]}), "
                f"got {tuple(noise_t.shape)}"
            )
        kwargs = {k: v for k, v in inputs.items() if k != "positions"}
        with torch.no_grad():
            out = self.model.sample_actions(
                noise=noise_t.to(self.device), num_steps=self.num_inference_steps, **kwargs
            )
        actions = out[..., : self.action_dim].float().cpu().numpy()
        if self.action_norm:
            actions = self.action_norm.unnormalize(actions)
        return actions.astype(np.float32)

    def act(self, images: np.ndarray, commands: Sequence[str], *,
            states: np.ndarray | None = None, temperature: float = 0.0,
            seed: int | None = None) -> np.ndarray:
        """Action chunks float32 (B, chunk_size, action_dim) from fresh N(0, I) noise.

        Flow matching has no greedy decode, so ``temperature`` is accepted for the protocol
        and ignored: every call samples as pi0 does. ``seed`` draws the noise from
        ``torch.Generator().manual_seed(seed)`` (reproducible); for a deterministic
        zero-noise trajectory call :meth:`sample_actions` with zeros.
        """
        del temperature
        images = check_images(images)
        gen = torch.Generator().manual_seed(int(seed)) if seed is not None else None
        noise = torch.randn(self.noise_shape(len(images)), generator=gen, dtype=torch.float32)
        return self.sample_actions(images, commands, noise.numpy(), states=states)

    # -- WhiteBoxVLA -----------------------------------------------------------------------
    def layer_modules(self) -> dict[str, Any]:
        """``vision``, ``projector``, ``llm.layer.{i}`` (VLM decoder) and ``expert.layer.{i}``.

        A decoder layer's output is the residual stream that ``output_hidden_states`` reports
        as entry ``i + 1``, except for the last layer: transformers reports the stream after
        the final norm there (``model.model.vlm.language_model.norm``, hookable by that path).
        """
        mods: dict[str, Any] = {
            "vision": self._vlm.vision_tower,
            "projector": self._vlm.multi_modal_projector,
        }
        mods.update({f"llm.layer.{i}": layer for i, layer in enumerate(self._llm_layers)})
        mods.update({f"expert.layer.{i}": layer for i, layer in enumerate(self._expert_layers)})
        return mods

    def prepare_inputs(
        self, images: np.ndarray, commands: Sequence[str], states: np.ndarray | None = None
    ) -> dict[str, Any]:
        """Inputs for one VLM-prefix forward (image + prompt), plus ``positions``.

        ``positions``: ``last_prompt`` LongTensor (B,) index of the last real text token
        (pi0's "\\n" unless truncated); ``instruction`` BoolTensor (B, T) marking the
        command's own tokens (not BOS or the template); ``patches`` BoolTensor (B, T)
        marking the image tokens. T = image tokens + ``max_prompt_tokens``.
        """
        return self._inputs(images, commands, states)

    def forward_inputs(self, inputs: dict[str, Any]) -> Any:
        """Run the VLM over the prefix, as ``sample_actions`` does before the flow (no grad).

        Returns the PaliGemma ``BaseModelOutputWithPast``; hooks on ``vision``,
        ``projector`` and ``llm.layer.{i}`` fire (``expert.layer.{i}`` do not).
        """
        ids, mask = inputs["input_ids"], inputs["attention_mask"]
        with torch.no_grad():
            embeds = self.model.model.embed_prefix(
                ids, inputs["pixel_values"], inputs["pixel_attention_mask"]
            )
            # token_type_ids all 0 = one bidirectional prefix block, as PI0 hardcodes it
            return self._vlm(
                inputs_embeds=embeds,
                attention_mask=mask,
                position_ids=mask.cumsum(-1) - 1,
                token_type_ids=torch.zeros_like(ids),
                use_cache=False,
            )

    def describe(self) -> dict[str, Any]:
        """Protocol description plus checkpoint, variant and sampler settings."""
        d = super().describe()
        d.update(
            checkpoint=self.checkpoint,
            variant=self.variant,
            num_inference_steps=self.num_inference_steps,
            max_prompt_tokens=self.max_prompt_tokens,
            long_prompt=self.long_prompt,
            unnorm=self.action_norm.mode if self.action_norm else None,
        )
        return d


# ---- tiny offline model -------------------------------------------------------------------
_TINY_CORPUS = [
    "pick up the red cube and place it on the green plate",
    "put the blue block in the bowl",
    "open the top drawer",
    "close the microwave door",
    "push the yellow button to the left",
    "move the spoon next to the cup",
    "stack the small box on the large box",
    "grasp the bottle and lift it up",
    "place the apple in the basket on the right",
    "turn the faucet off, then wipe the table",
]


def tiny_tokenizer(vocab_size: int = 320) -> Any:
    """A byte-level BPE with PaliGemma-like specials (``<pad> <eos> <bos> <unk> <image>``).

    Trained in-process on a few robot commands, so any text encodes (bytes fall back) and
    offsets are available.
    """
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    specials = ["<pad>", "<eos>", "<bos>", "<unk>", "<image>"]
    tok = Tokenizer(models.BPE(unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        special_tokens=specials,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(_TINY_CORPUS * 4, trainer=trainer)
    return PreTrainedTokenizerFast(
        tokenizer_object=tok,
        pad_token="<pad>",
        eos_token="<eos>",
        bos_token="<bos>",
        unk_token="<unk>",
    )


def _published_layout(vocab_size: int) -> dict[str, Any]:
    """Config kwargs with the published pi0 / pi0.5 layout: Gemma widths / 32, depth 2.

    What is kept from ``lerobot/pi0_base`` / ``pi05_base`` (transformers' config defaults,
    openpi's ``Pi0Config``): 224 px images in 14 px patches (256 image tokens); SigLIP with
    16 heads and a 3.74x MLP; a Gemma VLM with 8 query heads over one KV head (multi-query),
    head_dim x heads = hidden and an 8x MLP; an expert half the VLM's width with the same
    heads and head_dim (it attends to the VLM's per-layer KV cache) and a 4x MLP; as many
    expert layers as VLM layers; 50-step chunks in 32-dim action (and pi0 state) spaces,
    10 flow steps; the image token id one past the text vocabulary, as in the published
    configs (its embedding is never looked up: image features replace it). The vocabulary
    is the tokenizer's, not Gemma's 257 152 tokens.
    """
    # SigLIP 1152 -> 64: 1152 / 32 = 36 does not split into 16 whole heads; 64 = 16 heads of 4
    vlm_width, expert_width, vision_width = 2048 // 32, 1024 // 32, 64
    head_dim = vlm_width // 8
    vlm_text = {
        "model_type": "gemma",
        "hidden_size": vlm_width,
        "num_hidden_layers": 2,
        "intermediate_size": 8 * vlm_width,
        "num_attention_heads": 8,
        "num_key_value_heads": 1,
        "head_dim": head_dim,
        "vocab_size": vocab_size,
    }
    expert = {
        **vlm_text,
        "hidden_size": expert_width,
        "intermediate_size": 4 * expert_width,
    }
    expert.pop("vocab_size")  # the config copies the VLM's
    vlm = {
        "model_type": "paligemma",
        "text_config": vlm_text,
        "vision_config": {
            "model_type": "siglip_vision_model",
            "hidden_size": vision_width,
            "intermediate_size": round(vision_width * 4304 / 1152),
            "patch_size": 14,
            "image_size": 224,
            "num_hidden_layers": 2,
            "num_attention_heads": 16,
            "vision_use_head": False,
        },
        "projection_dim": vlm_width,
        "image_token_id": vocab_size,
    }
    return {"vlm_config": vlm, "dit_config": expert, "chunk_size": 50, "max_action_dim": 32,
            "num_inference_steps": 10}


def build_tiny_pi0(
    variant: str = "pi0",
    *,
    tokenizer: Any = None,
    seed: int = 0,
    chunk_size: int | None = None,
    published_layout: bool = False,
) -> tuple[Any, Any]:
    """A random-init pi0/pi0.5 small enough for CPU tests, and its tokenizer.

    Default: 2 Gemma layers (hidden 32) in both the VLM and the expert (the expert attends
    to the VLM's per-layer KV cache, so layer count, KV heads and head_dim must match), a
    1-layer SigLIP on 32x32 images with 8x8 patches (16 image tokens), 8-dim state/action
    spaces, 4-step chunks. ``published_layout=True``: the published configs' layout shrunk
    in width and depth (see :func:`_published_layout`), about 0.4 M parameters.
    ``initializer_range`` is raised so that random weights react visibly to the prompt.
    """
    from transformers import (
        PI0Config,
        PI0ForConditionalGeneration,
        PI05Config,
        PI05ForConditionalGeneration,
    )

    tokenizer = tokenizer or tiny_tokenizer()
    if published_layout:
        common = _published_layout(len(tokenizer))
        if chunk_size is not None:
            common["chunk_size"] = chunk_size
        state_dim = 32
    else:
        gemma = {
            "model_type": "gemma",
            "hidden_size": 32,
            "num_hidden_layers": 2,
            "intermediate_size": 64,
            "num_attention_heads": 2,
            "num_key_value_heads": 1,
            "head_dim": 16,
            "initializer_range": 0.2,
        }
        vlm = {
            "model_type": "paligemma",
            "text_config": {**gemma, "vocab_size": len(tokenizer)},
            "vision_config": {
                "model_type": "siglip_vision_model",
                "hidden_size": 32,
                "intermediate_size": 64,
                "patch_size": 8,
                "image_size": 32,
                "num_hidden_layers": 1,
                "num_attention_heads": 2,
                "vision_use_head": False,
            },
            "projection_dim": 32,
            "image_token_id": tokenizer.convert_tokens_to_ids("<image>"),
        }
        common = {"vlm_config": vlm, "dit_config": gemma, "chunk_size": chunk_size or 4,
                  "max_action_dim": 8}
        state_dim = 8
    # raised in every sub-config so random weights react visibly to the prompt
    common["initializer_range"] = 0.2
    common["vlm_config"]["initializer_range"] = 0.2
    common["vlm_config"]["text_config"]["initializer_range"] = 0.2
    common["dit_config"]["initializer_range"] = 0.2
    if variant == "pi05":
        cls, cfg = PI05ForConditionalGeneration, PI05Config(**common)
    elif variant == "pi0":
        cls, cfg = PI0ForConditionalGeneration, PI0Config(**common, max_state_dim=state_dim)
    else:
        raise VLAError(f"unknown pi0 variant {variant!r}; choose pi0 or pi05")
    with torch.random.fork_rng(devices=[]):  # seeded init without touching the global RNG
        torch.manual_seed(seed)
        model = cls(cfg).eval()
    return model, tokenizer


# ---- loading ------------------------------------------------------------------------------
_STATS_FILES = ("processor_config.json", "preprocessor_config.json", "norm_stats.json")


def _looks_like_path(checkpoint: str) -> bool:
    return checkpoint.startswith(("/", ".", "~")) or checkpoint.count("/") > 1


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def _stats_in(cfg: dict[str, Any]) -> dict[str, Any] | None:
    """The statistics a processor config (``actions_*`` / ``state_*`` keys) or openpi's
    ``norm_stats.json`` (``{"norm_stats": {"actions": ..., "state": ...}}``) holds."""
    if isinstance(cfg.get("norm_stats"), dict):
        return cfg
    keys = {k: v for k, v in cfg.items() if k.startswith(("actions_", "state_"))}
    return keys if any(v is not None for v in keys.values()) else None


def _read_stats_file(f: Path) -> dict[str, Any]:
    """Statistics from a JSON file named by the caller; one-line errors."""
    try:
        cfg = json.loads(f.read_text())
    except (OSError, ValueError) as e:
        raise VLAError(f"cannot read unnorm_stats file {f}: {_one_line(e)}") from e
    stats = _stats_in(cfg) if isinstance(cfg, dict) else None
    if stats is None:
        raise VLAError(f"{f} holds no dataset statistics (expected openpi's "
                       "{'norm_stats': {'actions': ..., 'state': ...}} or actions_*/state_* keys)")
    return stats


def _local_stats(path: Path) -> dict[str, Any] | None:
    """Dataset statistics beside the weights: ``PI0Processor.save_pretrained``'s config, or
    openpi's ``norm_stats.json`` (top level or its ``assets/<dataset>/`` folder)."""
    for name in _STATS_FILES:
        f = path / name
        if f.is_file():
            try:
                cfg = json.loads(f.read_text())
            except (OSError, ValueError):
                continue
            stats = _stats_in(cfg) if isinstance(cfg, dict) else None
            if stats is not None:
                return stats
    assets = sorted(path.glob("assets/*/norm_stats.json"))
    if len(assets) > 1:  # one per training dataset: which one is the user's robot
        raise VLAError(f"{path} has statistics for several datasets; pass unnorm_stats=<one "
                       f"of {', '.join(str(a) for a in assets)}>")
    return _read_stats_file(assets[0]) if assets else None


def _resolve_stats(unnorm_stats: dict[str, Any] | str | Path | None) -> dict[str, Any] | None:
    if unnorm_stats is None or isinstance(unnorm_stats, dict):
        return unnorm_stats
    f = Path(unnorm_stats).expanduser()
    if f.is_dir():
        stats = _local_stats(f)
        if stats is None:
            raise VLAError(f"no dataset statistics in {f} (looked for {', '.join(_STATS_FILES)}"
                           " and assets/*/norm_stats.json)")
        return stats
    if not f.is_file():
        raise VLAError(f"unnorm_stats file not found: {unnorm_stats}")
    return _read_stats_file(f)


def _check_checkpoint_format(path: Path, checkpoint: str) -> None:
    """Name the checkpoint formats a pi0 user meets that are not transformers' own."""
    if not path.is_dir():
        return
    config = path / "config.json"
    if not config.is_file():
        if (path / "params").is_dir() or (path / "_CHECKPOINT_METADATA").exists():
            raise VLAError(f"{checkpoint} is an openpi (JAX) checkpoint, not a transformers one: "
                           "serve it with openpi's scripts/serve_policy.py and use --vla remote")
        raise VLAError(f"{checkpoint} has no config.json; load_pi0 needs a transformers "
                       "PI0 / PI05 checkpoint folder (config.json with model_type pi0 or pi05)")
    try:
        raw = json.loads(config.read_text())
    except (OSError, ValueError) as e:
        raise VLAError(f"cannot read {config}: {_one_line(e)}") from e
    if isinstance(raw, dict) and "model_type" not in raw and "type" in raw:
        raise VLAError(f"{checkpoint} is a LeRobot policy checkpoint (config.json 'type': "
                       f"{raw['type']!r}), not transformers' format (config.json 'model_type': "
                       "'pi0'); serve it with LeRobot or openpi and use --vla remote")
    model_type = raw.get("model_type") if isinstance(raw, dict) else None
    if model_type is not None and model_type not in ("pi0", "pi05"):
        hint = "; it is OpenVLA-format: use --vla openvla" if "auto_map" in raw else ""
        raise VLAError(f"{checkpoint} is a {model_type!r} model, not pi0/pi05 (load_pi0 "
                       f"loads PI0ForConditionalGeneration / PI05ForConditionalGeneration){hint}")


def load_pi0(
    checkpoint: str | None = None,
    *,
    tiny: bool = False,
    published_layout: bool = False,
    device: str = "cpu",
    dtype: torch.dtype | str | None = None,
    unnorm_stats: dict[str, Any] | str | Path | None = None,
    raw_actions: bool = False,
    action_dim: int = ACTION_DIM,
    max_prompt_tokens: int | None = None,
    long_prompt: str = "truncate",
    num_inference_steps: int | None = None,
    tokenizer: Any = None,
    variant: str = "pi0",
    **kw: Any,
) -> PI0VLA:
    """Build the pi0 backend.

    Args:
        checkpoint: a transformers-format PI0/PI05 checkpoint (hub id or local folder).
        tiny: build a tiny random-init model instead (tests; no files, no network).
        published_layout: with ``tiny``, keep the published configs' layout (see
            :func:`build_tiny_pi0`).
        device: torch device.
        dtype: weights dtype; default float32 on CPU, bfloat16 elsewhere.
        unnorm_stats: dataset statistics to un-normalise actions (and normalise states):
            ``{"action": {...}, "state": {...}}`` (or openpi's ``"actions"``) or flat action
            stats, each with ``mean``/``std`` (pi0: ``a * std + mean``) or ``q01``/``q99``
            (pi0.5: ``(a + 1) / 2 * (q99 - q01) + q01``); pi0 prefers mean/std and pi0.5
            quantiles when both are given, as transformers' processors do. Or the path of
            a JSON file holding them (openpi's ``norm_stats.json``, a processor config).
            Default for a local checkpoint: ``processor_config.json``'s ``actions_*`` /
            ``state_*`` entries, else ``norm_stats.json`` or ``assets/<dataset>/norm_stats.json``.
        raw_actions: a checkpoint without statistics is not an error: actions come back
            in the model's normalised space and states are passed as given.
        action_dim: leading dims of the model's padded action space to return.
        max_prompt_tokens: text-token limit (BOS included); default 48 (pi0) / 200 (pi0.5).
        long_prompt: ``"truncate"`` (openpi's rule, warns once per command) or ``"error"``.
        num_inference_steps: Euler steps of the flow; default the config's (10).
        tokenizer: tokenizer object or path; default the checkpoint's own.
        variant: ``pi0`` or ``pi05`` (only with ``tiny``; checkpoints carry their type).
        **kw: passed to ``from_pretrained`` (e.g. ``attn_implementation``, ``revision``).

    Raises:
        VLAError: one line, naming the fix: a missing checkpoint, a LeRobot or openpi
            (JAX) checkpoint or another model type in its place, no dataset statistics,
            no tokenizer, weights that do not load.
    """
    if dtype is None:
        dtype = torch.float32 if str(device).startswith("cpu") else torch.bfloat16
    elif isinstance(dtype, str):
        dtype = getattr(torch, dtype)
    options = dict(action_dim=action_dim, max_prompt_tokens=max_prompt_tokens,
                   long_prompt=long_prompt, num_inference_steps=num_inference_steps)
    if tiny:
        model, tok = build_tiny_pi0(variant, tokenizer=tokenizer,
                                    published_layout=published_layout)
        model = model.to(device=device, dtype=dtype)
        return PI0VLA(model, tok, unnorm_stats=_resolve_stats(unnorm_stats), checkpoint=None,
                      **options)
    if not checkpoint:
        raise VLAError("pi0 needs a checkpoint (hub id or local folder), or tiny=True")
    path = Path(checkpoint).expanduser()
    if not path.exists() and _looks_like_path(checkpoint):
        raise VLAError(f"pi0 checkpoint not found: {checkpoint}")
    _check_checkpoint_format(path, checkpoint)
    from transformers import AutoConfig, AutoTokenizer, PI0ForConditionalGeneration
    from transformers import PI05ForConditionalGeneration as PI05

    source = str(path) if path.exists() else checkpoint
    try:
        hub_kw = {
            k: kw[k] for k in ("revision", "token", "cache_dir", "local_files_only") if k in kw
        }
        cfg = AutoConfig.from_pretrained(source, **hub_kw)
    except (OSError, ValueError) as e:
        raise VLAError(f"cannot load pi0 config from {checkpoint}: {_one_line(e)}") from e
    if cfg.model_type not in ("pi0", "pi05"):
        raise VLAError(f"{checkpoint} is a {cfg.model_type!r} model, not pi0/pi05 "
                       "(load_pi0 loads PI0ForConditionalGeneration / PI05ForConditionalGeneration)")
    # statistics before weights: a 7 GB load should not end in "no statistics"
    stats = _resolve_stats(unnorm_stats)
    if stats is None and path.is_dir():
        stats = _local_stats(path)
    if stats is None and not raw_actions:
        where = (f"none in {checkpoint} ({', '.join(_STATS_FILES)}, assets/*/norm_stats.json)"
                 if path.is_dir() else f"{checkpoint} is not a local folder")
        raise VLAError(f"no dataset statistics to un-normalise pi0's actions: {where}; put "
                       "openpi's norm_stats.json beside config.json, pass unnorm_stats=<its "
                       "path or a dict>, or raw_actions=True for normalised actions")
    if tokenizer is None or isinstance(tokenizer, str):
        try:
            tokenizer = AutoTokenizer.from_pretrained(tokenizer or source, **hub_kw)
        except (OSError, ValueError, TypeError) as e:
            raise VLAError(f"no tokenizer at {tokenizer or checkpoint} ({_one_line(e)}); pass "
                           "tokenizer=<folder or hub id of the PaliGemma tokenizer>") from e
    if not getattr(tokenizer, "is_fast", False):
        raise VLAError("pi0 needs a fast tokenizer (offsets locate the command's tokens)")
    cls = PI05 if cfg.model_type == "pi05" else PI0ForConditionalGeneration
    try:
        model = cls.from_pretrained(source, dtype=dtype, **kw).to(device)
    except (OSError, ValueError) as e:
        raise VLAError(f"cannot load pi0 from {checkpoint}: {_one_line(e)}") from e
    return PI0VLA(model, tokenizer, unnorm_stats=stats, checkpoint=checkpoint,
                  require_state_stats=not raw_actions, **options)
