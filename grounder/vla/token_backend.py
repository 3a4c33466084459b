"""The backend for OpenVLA-format models (OpenVLA checkpoints and the embedded MiniVLA).

Any model with OpenVLA's interface — ``forward(input_ids, attention_mask, pixel_values)``
over ``[BOS] + patches + prompt`` returning ``logits``, actions on the last ``n_bins``
vocabulary ids, ``norm_stats`` — is served by :class:`OpenVLAFormatVLA`:

- batched inference by **teacher-forced forwards** (rows right-padded, each row's action
  tokens appended right after its own prompt), never the batch-1 ``generate``;
- exact per-dimension action-token distributions on a shared prefix, from one forward;
- stable layer names for hooks: ``vision``, ``projector``, ``llm.layer.{i}`` (PEFT-wrapped
  models, whose names gain ``base_model.model.``, resolve too);
- a model that reads the robot state (a MiniVLA with ``state_dim``: one token after the
  patches) gets it from :meth:`OpenVLAFormatVLA.act`'s ``states``, normalised by
  ``norm_stats[key]["proprio"]``; OpenVLA reads none, and ignores them.

Decoding chooses among the action **tokens** as OpenVLA's ``predict_action`` does
(``generate``'s greedy step is ``torch.argmax`` over token logits, ties going to the lowest
id), restricted to the action tokens: the whole-vocabulary argmax could pick a stray text
token, which ``predict_action`` clips to an extreme bin; on a well-trained model the two
agree. The lowest action id and its neighbour decode to the same bin centre, so the
exact distributions (:meth:`OpenVLAFormatVLA.action_distributions`) merge their mass, but
an argmax over the merged centres would differ from ``predict_action`` (near-flat logits
would always pick that doubled edge bin).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from grounder.vla.action_tokens import (
    ActionTokenizer,
    normalize_states,
    openvla_prompt,
    unnormalize_actions,
)
from grounder.vla.base import (
    ACTION_DIM,
    TokenActionVLA,
    VLAError,
    WhiteBoxVLA,
    check_batch,
    check_images,
)


def resize_normalize(size: int, mean: Sequence[float], std: Sequence[float]
                     ) -> Callable[[np.ndarray], torch.Tensor]:
    """A PIL-based image transform (no torchvision): uint8 (B,H,W,3) -> float (B,3,s,s)."""
    from PIL import Image

    m = torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1)
    s = torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1)

    def transform(images: np.ndarray) -> torch.Tensor:
        if images.shape[1:3] != (size, size):
            images = np.stack([np.asarray(Image.fromarray(im).resize((size, size),
                                                                     Image.BILINEAR))
                               for im in images])
        # a float copy: frames may come read-only (cached, or from the simulator)
        x = torch.from_numpy(np.asarray(images, dtype=np.float32)).permute(0, 3, 1, 2) / 255.0
        return (x - m) / s

    return transform


def _unwrap(model: Any) -> Any:
    """The OpenVLA-layout module under PEFT's ``base_model.model`` wrapper, if any."""
    inner = model
    for attr in ("base_model", "model"):
        if hasattr(inner, "vision_backbone"):
            break
        inner = getattr(inner, attr, inner)
    return inner


def patch_count(vision_backbone: Any) -> int | None:
    """Visual tokens per image that ``vision_backbone`` emits, read from its modules.

    - a ``num_patches`` attribute (MiniVLA's backbone);
    - OpenVLA's ``PrismaticVisionBackbone``: timm ViT featurisers (``featurizer`` and, when
      fused, ``fused_featurizer``, concatenated on the feature axis so both give the same
      count) whose forward is ``get_intermediate_layers``, which drops the prefix (class /
      register) tokens: the count is ``patch_embed.num_patches``, the patch grid of the
      ``img_size`` the tower was built for.

    Returns None when the backbone says neither (the caller then counts once).
    """
    n = getattr(vision_backbone, "num_patches", None)
    if isinstance(n, int):
        return n
    counts = []
    for attr in ("featurizer", "fused_featurizer"):
        tower = getattr(vision_backbone, attr, None)
        if tower is None:
            continue
        embed = getattr(tower, "patch_embed", None)
        n = getattr(embed, "num_patches", None)
        # A tower built with dynamic_img_size has no fixed grid: count it instead.
        if not isinstance(n, int) or getattr(embed, "dynamic_img_size", False):
            return None
        counts.append(n)
    if not counts or len(set(counts)) != 1:
        return None
    return counts[0]


class OpenVLAFormatVLA(TokenActionVLA, WhiteBoxVLA):
    """A token-action, white-box VLA over an OpenVLA-format model.

    Args:
        model: the torch model (OpenVLA's HF class, MiniVLA, or a PEFT wrapper of either).
        tokenizer: its tokenizer (adds BOS).
        image_transform: uint8 (B, H, W, 3) -> ``pixel_values`` for the model.
        norm_stats: OpenVLA ``norm_stats``; ``unnorm_key`` selects the dataset.
        vocab_size: text vocabulary size whose last ``n_bins`` ids are actions.
        append_token_id: a token to append to every prompt if it is not already last
            (OpenVLA's Llama tokenizer: 29871, the bare space ``predict_action`` adds).
        name: registry name reported by :meth:`describe`.
    """

    def __init__(self, model: Any, tokenizer: Any, image_transform: Callable, *,
                 norm_stats: dict, unnorm_key: str | None = None, vocab_size: int,
                 n_bins: int = 256, append_token_id: int | None = None,
                 device: str = "cpu", name: str = "openvla",
                 checkpoint: str | None = None, expected_image_hw: tuple | None = None,
                 max_batch: int = 64, use_cache: bool = True,
                 weights_fingerprint: str | None = None) -> None:
        self.model = model.to(device).eval()
        self.tokenizer = tokenizer
        self.image_transform = image_transform
        self.norm_stats = norm_stats
        if unnorm_key is None and len(norm_stats) == 1:
            unnorm_key = next(iter(norm_stats))
        if unnorm_key not in norm_stats:
            raise VLAError(f"unnorm_key {unnorm_key!r} not in norm_stats; choose one of "
                           f"{', '.join(sorted(norm_stats)) or '(none)'}")
        self.unnorm_key = unnorm_key
        self.actions = ActionTokenizer(vocab_size, n_bins)
        self.n_bins = n_bins
        self.append_token_id = append_token_id
        self.device = device
        self.name = name
        self.checkpoint = checkpoint
        # Content identity of the weights: a checkpoint folder can be retrained in place,
        # and rollout caches must not mistake the new weights for the old.
        self.weights_fingerprint = weights_fingerprint
        self.expected_image_hw = expected_image_hw
        self.max_batch = max_batch
        self._core = _unwrap(model)
        # The robot-state token(s) a model inserts after the patches (MiniVLA with a
        # state_dim: 1; OpenVLA: 0).
        self.n_state_tokens = int(getattr(self._core, "n_state_tokens", 0))
        self.reads_states = self.n_state_tokens > 0
        if self.reads_states and "proprio" not in norm_stats[unnorm_key]:
            raise VLAError(f"{checkpoint}: the model reads robot states but norm_stats"
                           f"[{unnorm_key!r}] has no proprio statistics")
        self._centre_ids = torch.as_tensor(self.actions.centre_token_ids(), device=device)
        # Patches per image, without running the vision towers where the backbone says
        # (see patch_count); otherwise counted once per pixel shape and cached.
        self.num_patches = patch_count(self._core.vision_backbone)
        self._patch_counts: dict[tuple[int, ...], int] = {}
        # transformers 5 renamed the cache keyword (``cache``); 4.40 has ``past_key_values``.
        params = inspect.signature(self._core.language_model.forward).parameters
        self._cache_kwarg = "cache" if "cache" in params else "past_key_values"
        # The prefill needs logits at each row's last prompt position only; computing the
        # head on every position is ~15 % of a batched call's work (older transformers
        # lack the argument: there the head runs on every position).
        self._keep_kwarg = next((k for k in ("logits_to_keep", "num_logits_to_keep")
                                 if k in params), None)
        self.use_cache = use_cache

    # ---- protocol ------------------------------------------------------------------------
    def describe(self) -> dict[str, Any]:
        extra = ({"weights_sha256": self.weights_fingerprint}
                 if self.weights_fingerprint else {})
        return {**super().describe(), "checkpoint": self.checkpoint, **extra,
                "reads_states": self.reads_states,
                "unnorm_key": self.unnorm_key, "n_bins": self.n_bins,
                "layers": list(self.layer_modules())}

    def bin_centers(self) -> np.ndarray:
        return self.actions.bin_centers.copy()

    def act(self, images: np.ndarray, commands: Sequence[str], *,
            states: np.ndarray | None = None, temperature: float = 0.0,
            seed: int | None = None) -> np.ndarray:
        images = check_images(images, self.expected_image_hw)
        commands = check_batch(images, commands)
        gen = torch.Generator().manual_seed(int(seed)) if seed is not None else None
        tokens = self._decode_chunked(images, commands, temperature, gen,
                                      self._state_tensor(states, len(images)))
        normalized = self.actions.decode(tokens)
        return unnormalize_actions(normalized, self.norm_stats, self.unnorm_key).astype(
            np.float32)

    def action_distributions(self, images: np.ndarray, commands: Sequence[str],
                             prefix_tokens: np.ndarray | None = None, *,
                             states: np.ndarray | None = None) -> np.ndarray:
        """See :meth:`TokenActionVLA.action_distributions`; ``states`` (B, state_dim)
        condition a model that reads them (None: its missing-state token)."""
        images = check_images(images, self.expected_image_hw)
        commands = check_batch(images, commands)
        state = self._state_tensor(states, len(images))
        if prefix_tokens is None:
            prefix_tokens = self._decode_tokens(images, commands, 0.0, None, state)
        else:
            prefix_tokens = np.asarray(prefix_tokens)
            if prefix_tokens.shape != (len(images), ACTION_DIM):
                raise VLAError(f"prefix_tokens must be ({len(images)}, {ACTION_DIM}), got "
                               f"{prefix_tokens.shape}")
        logits = self._teacher_forced_logits(images, commands, prefix_tokens, state)  # (B,7,V)
        return self._centre_probs(logits).double().cpu().numpy()

    def greedy_prefix(self, images: np.ndarray, commands: Sequence[str]) -> np.ndarray:
        """Greedy action token ids (B, 7): one cached decode (see the base class)."""
        images = check_images(images, self.expected_image_hw)
        commands = check_batch(images, commands)
        return self._decode_chunked(images, commands, 0.0, None)

    def tokens_to_bins(self, tokens: np.ndarray) -> np.ndarray:
        """Bin-centre indices of action token ids (for ``prefix_tokens`` bookkeeping)."""
        return self.actions.token_to_bin(tokens)

    def bins_to_tokens(self, bins: np.ndarray) -> np.ndarray:
        """Action token ids of bin-centre indices."""
        return self.actions.bin_to_token(bins)

    # ---- internals -----------------------------------------------------------------------
    def _state_tensor(self, states: np.ndarray | None, batch: int) -> torch.Tensor | None:
        """Normalised states (B, state_dim) for the model, or None: a model that reads
        none ignores them, and a missing state is the model's missing-state token."""
        if states is None or not self.reads_states:
            return None
        states = np.asarray(states, dtype=np.float64)
        dim = self._core.config.state_dim
        if states.ndim == 1:
            states = states[None]
        if states.shape != (batch, dim):
            raise VLAError(f"states must be (B={batch}, {dim}), got {tuple(states.shape)}")
        normed = normalize_states(states, self.norm_stats, self.unnorm_key)
        return torch.as_tensor(normed, dtype=torch.float32, device=self.device)

    def _visual_tokens(self, pixel_values: torch.Tensor, state: Any = None) -> torch.Tensor:
        """The tokens between BOS and the prompt: projected patches (then the state token
        of ``state``, the model's ``state_inputs``)."""
        core = self._core
        if self.reads_states:
            return core.visual_tokens(pixel_values, state)
        return core.projector(core.vision_backbone(pixel_values))

    def _embed_text(self, ids: torch.Tensor, state: Any = None) -> torch.Tensor:
        """Token embeddings (shifted by ``state``, the model's ``state_inputs``)."""
        if self.reads_states:
            return self._core.embed_text(ids, state)
        return self._core.language_model.get_input_embeddings()(ids)

    def prompt_ids(self, commands: Sequence[str]) -> tuple[list[list[int]], list[tuple[int, int]]]:
        """Token ids of each OpenVLA prompt and the (start, end) token span of its
        instruction (from character offsets)."""
        out, spans = [], []
        for cmd in commands:
            prompt = openvla_prompt(cmd)
            enc = self.tokenizer(prompt, return_offsets_mapping=True)
            ids = list(enc["input_ids"])
            lo = prompt.index(cmd.lower()) if cmd else len(prompt)
            hi = lo + len(cmd)
            tok = [i for i, (a, b) in enumerate(enc["offset_mapping"]) if b > lo and a < hi
                   and b > a]
            span = (tok[0], tok[-1] + 1) if tok else (len(ids) - 1, len(ids) - 1)
            if self.append_token_id is not None and ids[-1] != self.append_token_id:
                ids.append(self.append_token_id)
            out.append(ids)
            spans.append(span)
        return out, spans

    def _pad(self, rows: list[list[int]]) -> tuple[torch.Tensor, torch.Tensor]:
        width = max(len(r) for r in rows)
        pad = self.tokenizer.pad_token_id or 0
        ids = torch.full((len(rows), width), pad, dtype=torch.long)
        mask = torch.zeros((len(rows), width), dtype=torch.long)
        for i, r in enumerate(rows):
            ids[i, : len(r)] = torch.tensor(r)
            mask[i, : len(r)] = 1
        return ids.to(self.device), mask.to(self.device)

    @torch.no_grad()
    def _forward(self, pixel_values: torch.Tensor, rows: list[list[int]],
                 states: torch.Tensor | None = None, **kwargs: Any) -> tuple[Any, int]:
        ids, mask = self._pad(rows)
        if self.reads_states:
            kwargs["states"] = states
        out = self.model(input_ids=ids, attention_mask=mask, pixel_values=pixel_values,
                         **kwargs)
        n_patches = out.logits.shape[1] - ids.shape[1]
        return out, n_patches

    def _logits_at(self, logits: torch.Tensor, n_patches: int, lengths: Sequence[int],
                   steps: int) -> torch.Tensor:
        # Text index j sits at combined index j + n_patches (BOS stays at 0); the logits
        # at text index L-1+d predict the d-th token after a row's prompt of length L.
        idx = torch.stack([torch.arange(n - 1, n - 1 + steps) for n in lengths]) + n_patches
        idx = idx.to(logits.device)
        return torch.gather(logits, 1, idx[..., None].expand(-1, -1, logits.shape[-1]))

    def _centre_probs(self, logits: torch.Tensor, temperature: float = 1.0) -> torch.Tensor:
        """Softmax over the action tokens, merged into the ``n_bins - 1`` bin centres."""
        first = self.actions.first_id
        act_logits = logits[..., first: self.actions.vocab_size].float() / max(temperature, 1e-6)
        probs = torch.softmax(act_logits, dim=-1)  # token order: first_id .. vocab-1
        # id = vocab - 1 - k for centre k; the lowest id also decodes to the last centre.
        centre = probs.flip(-1)[..., : self.actions.n_values].clone()
        centre[..., -1] += probs[..., 0]
        return centre

    def _sample(self, logits: torch.Tensor, temperature: float,
                gen: torch.Generator | None) -> np.ndarray:
        """Next action token id of each row, chosen among the action tokens' logits.

        Greedy (``temperature <= 0``) is ``torch.argmax`` over the token logits, as
        ``generate``'s greedy search in ``predict_action`` (ties: the lowest id); sampling
        draws a token from their softmax. Neither merges tokens into bin centres: the fed-
        back token must be the one ``predict_action`` would feed back.
        """
        first = self.actions.first_id
        # float32 as generate's scores (exact for bf16/fp16 logits, so the argmax is unchanged)
        act_logits = logits[..., first: self.actions.vocab_size].float()
        if temperature > 0:
            probs = torch.softmax(act_logits / temperature, dim=-1)
            k = torch.multinomial(probs, 1, generator=gen)[:, 0]
        else:
            k = act_logits.argmax(-1)
        return k.cpu().numpy().astype(np.int64) + first

    def _decode_chunked(self, images: np.ndarray, commands: list[str], temperature: float,
                        gen: torch.Generator | None,
                        states: torch.Tensor | None = None) -> np.ndarray:
        """:meth:`_decode_tokens` in chunks of ``max_batch`` rows (bounds memory)."""
        k = self.max_batch
        return np.concatenate([
            self._decode_tokens(images[i:i + k], commands[i:i + k], temperature, gen,
                                None if states is None else states[i:i + k])
            for i in range(0, len(images), k)])

    def _decode_tokens(self, images: np.ndarray, commands: list[str], temperature: float,
                       gen: torch.Generator | None,
                       states: torch.Tensor | None = None) -> np.ndarray:
        """Greedy / sampled action tokens: the image and prompt are encoded once, then the
        7 tokens are decoded with the language model's KV cache (rows right-padded, each
        row continuing at its own position)."""
        if not self.use_cache:
            return self._decode_tokens_recompute(images, commands, temperature, gen, states)
        core = self._core
        lm = core.language_model
        pixel_values = self.image_transform(images).to(self.device)
        rows, _ = self.prompt_ids(commands)
        lengths = torch.tensor([len(r) for r in rows], device=self.device)
        ids, mask = self._pad(rows)
        with torch.no_grad():
            # the state's token and text shift, once for the prefill and every decode step
            state = core.state_inputs(states, len(rows)) if self.reads_states else None
            projected = self._visual_tokens(pixel_values, state)
            n_patches = projected.shape[1]
            embeds = self._embed_text(ids, state)
            mm = torch.cat([embeds[:, :1], projected.to(embeds.dtype), embeds[:, 1:]], dim=1)
            ones = mask.new_ones((len(rows), n_patches))
            mm_mask = torch.cat([mask[:, :1], ones, mask[:, 1:]], dim=1)
            last = lengths - 1 + n_patches
            keep = {}
            if self._keep_kwarg == "logits_to_keep":  # a tensor of positions: only those
                kept, row_pos = torch.unique(last, return_inverse=True)
                keep = {"logits_to_keep": kept}
            out = lm(inputs_embeds=mm, attention_mask=mm_mask, use_cache=True, **keep)
            if keep:
                logits = out.logits[torch.arange(len(rows)), row_pos]
            else:
                logits = out.logits[torch.arange(len(rows)), last]
            cache = getattr(out, "cache", None) or getattr(out, "past_key_values", None)
            chosen = np.zeros((len(rows), ACTION_DIM), dtype=np.int64)
            for d in range(ACTION_DIM):
                chosen[:, d] = self._sample(logits, temperature, gen)
                if d == ACTION_DIM - 1:
                    break
                tok = torch.as_tensor(chosen[:, d: d + 1], device=self.device)
                mm_mask = torch.cat([mm_mask, mm_mask.new_ones((len(rows), 1))], dim=1)
                pos = (last + 1 + d)[:, None]
                text = ({"inputs_embeds": self._embed_text(tok, state)} if self.reads_states
                        else {"input_ids": tok})
                out = lm(**text, attention_mask=mm_mask, position_ids=pos, use_cache=True,
                         **{self._cache_kwarg: cache})
                cache = getattr(out, "cache", None) or getattr(out, "past_key_values", None)
                logits = out.logits[:, -1]
        return chosen

    def _decode_tokens_recompute(self, images: np.ndarray, commands: list[str],
                                 temperature: float, gen: torch.Generator | None,
                                 states: torch.Tensor | None = None) -> np.ndarray:
        """Reference decoding: one full teacher-forced forward per action token."""
        pixel_values = self.image_transform(images).to(self.device)
        rows, _ = self.prompt_ids(commands)
        lengths = [len(r) for r in rows]
        chosen = np.zeros((len(rows), ACTION_DIM), dtype=np.int64)
        for d in range(ACTION_DIM):
            seqs = [r + chosen[i, :d].tolist() for i, r in enumerate(rows)]
            out, n_patches = self._forward(pixel_values, seqs, states)
            step_logits = self._logits_at(out.logits, n_patches, [n + d for n in lengths], 1)
            chosen[:, d] = self._sample(step_logits[:, 0], temperature, gen)
        return chosen

    def _teacher_forced_logits(self, images: np.ndarray, commands: list[str],
                               prefix_tokens: np.ndarray,
                               states: torch.Tensor | None = None) -> torch.Tensor:
        pixel_values = self.image_transform(images).to(self.device)
        rows, _ = self.prompt_ids(commands)
        lengths = [len(r) for r in rows]
        seqs = [r + prefix_tokens[i, : ACTION_DIM - 1].tolist() for i, r in enumerate(rows)]
        out, n_patches = self._forward(pixel_values, seqs, states)
        return self._logits_at(out.logits, n_patches, lengths, ACTION_DIM)

    # ---- white box -----------------------------------------------------------------------
    def layer_modules(self) -> dict[str, Any]:
        core = self._core
        layers = core.language_model.model.layers
        mods: dict[str, Any] = {"vision": core.vision_backbone, "projector": core.projector}
        mods.update({f"llm.layer.{i}": layer for i, layer in enumerate(layers)})
        return mods

    def patches_per_image(self, pixel_values: torch.Tensor) -> int:
        """Visual tokens the model inserts per image, for ``pixel_values`` of this shape.

        Read from the backbone where it says (:func:`patch_count`: no forward at all);
        otherwise one image is run through vision + projector once per pixel shape and the
        count cached, so a capture batch runs the vision towers once, not twice.
        """
        if self.num_patches is not None:
            return self.num_patches
        key = tuple(pixel_values.shape[1:])
        if key not in self._patch_counts:
            with torch.no_grad():
                patches = self._core.vision_backbone(pixel_values[:1])
                self._patch_counts[key] = int(self._core.projector(patches).shape[1])
        return self._patch_counts[key]

    def prepare_inputs(self, images: np.ndarray, commands: Sequence[str]) -> dict[str, Any]:
        images = check_images(images, self.expected_image_hw)
        commands = check_batch(images, commands)
        rows, spans = self.prompt_ids(commands)
        ids, mask = self._pad(rows)
        pixel_values = self.image_transform(images).to(self.device)
        n_patches = self.patches_per_image(pixel_values)
        inserted = n_patches + self.n_state_tokens  # (the state token: missing here)
        total = ids.shape[1] + inserted
        b = len(rows)
        instruction = torch.zeros((b, total), dtype=torch.bool)
        patches = torch.zeros((b, total), dtype=torch.bool)
        patches[:, 1: 1 + n_patches] = True
        last = torch.zeros(b, dtype=torch.long)
        for i, (r, (lo, hi)) in enumerate(zip(rows, spans)):
            instruction[i, lo + inserted: hi + inserted] = True
            last[i] = len(r) - 1 + inserted
        return {"input_ids": ids, "attention_mask": mask, "pixel_values": pixel_values,
                "positions": {"last_prompt": last, "instruction": instruction,
                              "patches": patches}}

    @torch.no_grad()
    def forward_inputs(self, inputs: dict[str, Any]) -> Any:
        return self.model(input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"],
                          pixel_values=inputs["pixel_values"], output_hidden_states=True,
                          output_projector_features=True)
