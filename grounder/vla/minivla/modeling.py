"""MiniVLA: OpenVLA's architecture in miniature, from transformers classes.

``vision_backbone`` (a SigLIP vision tower; features of its second-to-last block, as
OpenVLA's featurisers) -> ``projector`` (3-layer MLP, OpenVLA's fused-backbone projector)
-> ``language_model`` (``LlamaForCausalLM``). The sequence is ``[BOS] + patch embeddings
+ prompt tokens``; actions are the last ``n_action_bins`` ids of the vocabulary, so the
model is an OpenVLA-format checkpoint: the same backend code drives MiniVLA and OpenVLA.

A MiniVLA with ``state_dim > 0`` also reads the robot's state, as pi0 does: a
``state_projector`` turns it into one more input token after the patches
(``[BOS] + patches + state + prompt``). A missing state (``states=None``, or a NaN row) is
a learned token, so the same weights serve callers that have no state (the analyses,
which compare commands on images) and the closed loop, which passes it.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import nn
from transformers import (
    LlamaConfig,
    LlamaForCausalLM,
    PretrainedConfig,
    PreTrainedModel,
    SiglipVisionConfig,
    SiglipVisionModel,
)
from transformers.utils import ModelOutput


class MiniVLAConfig(PretrainedConfig):
    """Configuration of :class:`MiniVLAForActionPrediction`.

    Args:
        vision_config: a :class:`SiglipVisionConfig` (dict or object).
        text_config: a :class:`LlamaConfig` (dict or object); its ``vocab_size`` includes
            the action tokens at the end.
        n_action_bins: action discretisation (OpenVLA: 256).
        norm_stats: ``{dataset_key: {"action": {q01, q99, mask, ...}}}`` as OpenVLA.
        image_mean, image_std: per-channel normalisation of [0, 1] pixels.
        state_dim: size of the robot state the model reads (0: none, as OpenVLA); states
            arrive normalised to [-1, 1] by ``norm_stats[key]["proprio"]``.
    """

    model_type = "minivla"

    def __init__(self, vision_config: dict | None = None, text_config: dict | None = None,
                 n_action_bins: int = 256, norm_stats: dict | None = None,
                 image_mean: tuple = (0.5, 0.5, 0.5), image_std: tuple = (0.5, 0.5, 0.5),
                 state_dim: int = 0, **kwargs) -> None:
        if isinstance(vision_config, PretrainedConfig):
            vision_config = vision_config.to_dict()
        if isinstance(text_config, PretrainedConfig):
            text_config = text_config.to_dict()
        self.vision_config = SiglipVisionConfig(**(vision_config or {}))
        self.text_config = LlamaConfig(**(text_config or {}))
        self.n_action_bins = n_action_bins
        self.norm_stats = norm_stats or {}
        self.image_mean = list(image_mean)
        self.image_std = list(image_std)
        self.state_dim = state_dim
        super().__init__(**kwargs)

    def to_dict(self) -> dict:
        out = super().to_dict()
        out["vision_config"] = self.vision_config.to_dict()
        out["text_config"] = self.text_config.to_dict()
        return out


class MiniVLAProjector(nn.Module):
    """OpenVLA's fused projector: Linear -> GELU -> Linear -> GELU -> Linear."""

    def __init__(self, vision_dim: int, llm_dim: int) -> None:
        super().__init__()
        hidden = 4 * vision_dim
        self.fc1 = nn.Linear(vision_dim, hidden)
        self.fc2 = nn.Linear(hidden, llm_dim)
        self.fc3 = nn.Linear(llm_dim, llm_dim)
        self.act = nn.GELU()

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        return self.fc3(self.act(self.fc2(self.act(self.fc1(patches)))))


class MiniVLAStateProjector(nn.Module):
    """The robot state as one input token: Fourier features of each normalised dimension
    -> Linear -> GELU -> Linear; a learned token (``missing``) stands in for an absent state.

    The features resolve a few millimetres of hand height (the highest frequency's period
    is 1/128 of the normalised range), which a linear layer on the raw scalar would have to
    learn from scratch. Weights are drawn from N(0, 1/fan_in) (:meth:`reset_parameters`):
    at transformers' N(0, 0.02) the token is ~400x smaller than a patch token, and a model
    continued from one that reads no state learns to ignore it.

    The token also conditions every text token: ``to_text`` (zero at init, so a model
    continued from one without a state starts unchanged) maps it to a shift of each prompt
    and action-token embedding. Measured, a policy continued from one that reads no state
    fits its decisions from the image and leaves a token it must learn to attend to unread;
    the shift puts the state on the path of every action token.
    """

    n_frequencies = 8

    def __init__(self, state_dim: int, llm_dim: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(state_dim * (1 + 2 * self.n_frequencies), llm_dim)
        self.fc2 = nn.Linear(llm_dim, llm_dim)
        self.act = nn.GELU()
        self.missing = nn.Parameter(torch.zeros(llm_dim))
        self.to_text = nn.Linear(llm_dim, llm_dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Linear weights from N(0, 1/fan_in), biases 0; ``missing`` from N(0, 1);
        ``to_text`` zero."""
        for layer in (self.fc1, self.fc2):
            nn.init.normal_(layer.weight, std=layer.in_features ** -0.5)
            nn.init.zeros_(layer.bias)
        nn.init.normal_(self.missing)
        nn.init.zeros_(self.to_text.weight)
        nn.init.zeros_(self.to_text.bias)

    def features(self, states: torch.Tensor) -> torch.Tensor:
        """(B, state_dim) -> (B, state_dim * (1 + 2 * n_frequencies))."""
        # computed, not a buffer: a from_pretrained model does not restore unsaved buffers
        freqs = torch.pi * 2.0 ** torch.arange(self.n_frequencies, dtype=states.dtype,
                                                device=states.device)
        angles = states[..., None] * freqs
        return torch.cat([states, angles.sin().flatten(-2), angles.cos().flatten(-2)], -1)

    def forward(self, states: torch.Tensor | None, batch: int
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(token, shift)``, each (B, 1, llm_dim), of normalised ``states``
        (B, state_dim), from one pass of the MLP: the input token after the patches and
        the shift of the text embeddings. Rows with a NaN, or every row when ``states``
        is None, get the missing-state token and no shift."""
        if states is None:
            token = self.missing.expand(batch, 1, -1)
            return token, token.new_zeros(token.shape)
        states = states.to(self.fc1.weight.dtype)
        known = ~torch.isnan(states).any(-1, keepdim=True)
        tokens = self.fc2(self.act(self.fc1(self.features(torch.nan_to_num(states)))))
        token = torch.where(known, tokens, self.missing.to(tokens.dtype)).unsqueeze(1)
        return token, (self.to_text(token) * known[:, None]).to(token.dtype)


class MiniVLAVisionBackbone(nn.Module):
    """SigLIP vision tower returning its second-to-last block's patch features."""

    def __init__(self, config: SiglipVisionConfig) -> None:
        super().__init__()
        self.featurizer = SiglipVisionModel(config)
        self.embed_dim = config.hidden_size
        self.num_patches = (config.image_size // config.patch_size) ** 2

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        out = self.featurizer(pixel_values=pixel_values, output_hidden_states=True)
        return out.hidden_states[-2]


@dataclass
class MiniVLAOutput(ModelOutput):
    """Output of :meth:`MiniVLAForActionPrediction.forward` (OpenVLA's field names)."""

    loss: torch.Tensor | None = None
    logits: torch.Tensor | None = None
    past_key_values: object | None = None
    hidden_states: tuple[torch.Tensor, ...] | None = None
    projector_features: torch.Tensor | None = None


class MiniVLAForActionPrediction(PreTrainedModel):
    """The embedded VLA. Module names mirror OpenVLA's ``OpenVLAForActionPrediction``."""

    config_class = MiniVLAConfig
    base_model_prefix = "minivla"
    main_input_name = "input_ids"
    _no_split_modules = ["LlamaDecoderLayer", "SiglipEncoderLayer"]

    def __init__(self, config: MiniVLAConfig) -> None:
        super().__init__(config)
        self.vision_backbone = MiniVLAVisionBackbone(config.vision_config)
        self.projector = MiniVLAProjector(config.vision_config.hidden_size,
                                          config.text_config.hidden_size)
        self.language_model = LlamaForCausalLM(config.text_config)
        if config.state_dim:
            self.state_projector = MiniVLAStateProjector(config.state_dim,
                                                         config.text_config.hidden_size)
        self.post_init()

    @property
    def norm_stats(self) -> dict:
        """OpenVLA-style ``norm_stats`` (saved in the config)."""
        return self.config.norm_stats

    @property
    def vocab_size(self) -> int:
        """Text vocabulary size; the last ``n_action_bins`` ids are action tokens."""
        return self.config.text_config.vocab_size

    @property
    def n_state_tokens(self) -> int:
        """Input tokens the robot state takes after the patches (0 or 1)."""
        return 1 if self.config.state_dim else 0

    def get_input_embeddings(self) -> nn.Module:
        return self.language_model.get_input_embeddings()

    def state_inputs(self, states: torch.Tensor | None, batch: int
                     ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The state's ``(token, text shift)`` (:class:`MiniVLAStateProjector`), computed
        once per batch and shared by :meth:`visual_tokens` and :meth:`embed_text`; None
        for a model that reads no state."""
        if not self.config.state_dim:
            return None
        return self.state_projector(states, batch)

    def embed_text(self, input_ids: torch.Tensor,
                   state: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """Token embeddings of ``input_ids``, shifted by ``state``'s text shift
        (:meth:`state_inputs`; None: no shift, as for a missing state)."""
        embeds = self.get_input_embeddings()(input_ids)
        if state is None:
            return embeds
        return embeds + state[1].to(embeds.dtype)

    def visual_tokens(self, pixel_values: torch.Tensor,
                      state: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """The tokens between BOS and the prompt: projected patches, then (a model with
        ``state_dim``) ``state``'s token (:meth:`state_inputs`; None: the missing one)."""
        projected = self.projector(self.vision_backbone(pixel_values))
        if not self.config.state_dim:
            return projected
        if state is None:
            state = self.state_inputs(None, projected.shape[0])
        return torch.cat([projected, state[0].to(projected.dtype)], dim=1)

    def forward(
        self,
        input_ids: torch.Tensor | None = None,
        attention_mask: torch.Tensor | None = None,
        pixel_values: torch.Tensor | None = None,
        labels: torch.Tensor | None = None,
        past_key_values: object | None = None,
        use_cache: bool | None = None,
        output_hidden_states: bool = False,
        output_projector_features: bool = False,
        position_ids: torch.Tensor | None = None,
        states: torch.Tensor | None = None,
        **kwargs,
    ) -> MiniVLAOutput:
        """OpenVLA's forward: ``[BOS] + projected patches (+ state) + input_ids[:, 1:]``.

        With ``pixel_values=None`` the language model runs alone (cached decoding).
        ``states``: normalised robot states (B, state_dim), read when ``state_dim`` > 0.
        """
        # Only forward a cache when there is one (transformers 5 deprecates the keyword).
        cache = {"past_key_values": past_key_values} if past_key_values is not None else {}
        state = self.state_inputs(states, len(input_ids))
        if pixel_values is None:
            text = ({"inputs_embeds": self.embed_text(input_ids, state)}
                    if state is not None else {"input_ids": input_ids})
            out = self.language_model(**text, attention_mask=attention_mask,
                                      use_cache=use_cache, position_ids=position_ids,
                                      labels=labels, output_hidden_states=output_hidden_states,
                                      **cache)
            return MiniVLAOutput(loss=out.loss, logits=out.logits,
                                 past_key_values=out.past_key_values,
                                 hidden_states=out.hidden_states)
        projected = self.visual_tokens(pixel_values, state)
        embeds = self.embed_text(input_ids, state)
        mm = torch.cat([embeds[:, :1], projected, embeds[:, 1:]], dim=1)
        n_patches = projected.shape[1]
        mm_mask = None
        if attention_mask is not None:
            ones = attention_mask.new_ones((attention_mask.shape[0], n_patches))
            mm_mask = torch.cat([attention_mask[:, :1], ones, attention_mask[:, 1:]], dim=1)
        mm_labels = None
        if labels is not None:
            ignore = labels.new_full((labels.shape[0], n_patches), -100)
            mm_labels = torch.cat([labels[:, :1], ignore, labels[:, 1:]], dim=1)
        out = self.language_model(inputs_embeds=mm, attention_mask=mm_mask, labels=mm_labels,
                                  use_cache=use_cache, output_hidden_states=output_hidden_states,
                                  **cache)
        return MiniVLAOutput(
            loss=out.loss, logits=out.logits, past_key_values=out.past_key_values,
            hidden_states=out.hidden_states,
            projector_features=(projected[:, :projected.shape[1] - self.n_state_tokens]
                                if output_projector_features else None),
        )


def scale_init_by_fan_in(model: MiniVLAForActionPrediction,
                         vision: bool = False) -> MiniVLAForActionPrediction:
    """Re-draw every linear weight of the projector and the language model (and with
    ``vision`` the vision tower's too) from N(0, 1/fan_in), in place; returns ``model``.

    The transformers default (N(0, 0.02) whatever the width) suits large pretrained models.
    At this model's widths each of the projector's three layers shrinks its input about
    3x, so the gradient of the last prompt state reaching the vision tower is ~20x smaller
    than with fan-in scaling: a fresh MiniVLA then learns from language alone (a place
    word) while the image moves no prediction for hundreds of steps.
    """
    parts = ("projector", "language_model") + (("vision_backbone",) if vision else ())
    for name, module in model.named_modules():
        if name.startswith(parts):
            _fan_in_normal_(module)
    return model


def _fan_in_normal_(module: nn.Module) -> None:
    """Draw ``module``'s weight from N(0, 1/fan_in) in place if it is a linear layer."""
    if isinstance(module, nn.Linear):
        nn.init.normal_(module.weight, std=module.in_features ** -0.5)


def with_image_size(model: MiniVLAForActionPrediction,
                    image_size: int) -> MiniVLAForActionPrediction:
    """A copy of ``model`` for ``image_size`` px inputs: same patch size, the vision
    tower's learned position grid resized bicubically (as ViTs are fine-tuned at a new
    resolution), every other weight kept."""
    vision = model.config.vision_config
    if image_size % vision.patch_size:
        raise ValueError(f"image_size {image_size} is not a multiple of the patch size "
                         f"{vision.patch_size}")
    old_side = vision.image_size // vision.patch_size
    new_side = image_size // vision.patch_size
    config = copy.deepcopy(model.config)
    config.vision_config.image_size = image_size
    resized = MiniVLAForActionPrediction(config)
    state = model.state_dict()
    key = "vision_backbone.featurizer.embeddings.position_embedding.weight"
    grid = state[key].T.reshape(1, -1, old_side, old_side)
    grid = nn.functional.interpolate(grid, size=(new_side, new_side), mode="bicubic",
                                     align_corners=False)
    state[key] = grid.reshape(-1, new_side * new_side).T.contiguous()
    resized.load_state_dict(state)
    return resized


def with_state_input(model: MiniVLAForActionPrediction,
                     state_dim: int | None = None) -> MiniVLAForActionPrediction:
    """A copy of ``model`` that also reads the robot state (``state_dim``: the suite's,
    :data:`grounder.envs.proprio.STATE_DIM`, by default): a fresh state projector, every
    other weight kept."""
    if state_dim is None:
        from grounder.envs.proprio import STATE_DIM

        state_dim = STATE_DIM
    config = copy.deepcopy(model.config)
    config.state_dim = state_dim
    extended = _rebuilt(model, config, ("state_projector.",))
    extended.state_projector.reset_parameters()  # post_init drew it from N(0, 0.02)
    return extended


def _rebuilt(model: MiniVLAForActionPrediction, config: MiniVLAConfig,
             new_prefixes: tuple[str, ...]) -> MiniVLAForActionPrediction:
    """A model built from ``config`` holding every weight of ``model``; only parameters
    under ``new_prefixes`` may be new (raises ``ValueError`` otherwise)."""
    extended = MiniVLAForActionPrediction(config)
    missing, unexpected = extended.load_state_dict(model.state_dict(), strict=False)
    if unexpected or any(not k.startswith(new_prefixes) for k in missing):
        raise ValueError(f"cannot extend the model: missing {missing}, unexpected {unexpected}")
    return extended


def with_extra_layers(model: MiniVLAForActionPrediction,
                      n_layers: int) -> MiniVLAForActionPrediction:
    """A copy of ``model`` with ``n_layers`` more language-model decoder layers after its
    own, each the identity at init: their attention and MLP output projections are zero,
    so the residual stream passes through them unchanged (block expansion, as in LLaMA
    Pro). New capacity that leaves every action the model takes as it was until training
    moves it. The new layers' other weights are drawn from N(0, 1/fan_in)
    (:func:`scale_init_by_fan_in`); every other weight is kept."""
    if n_layers < 1:
        raise ValueError(f"n_layers must be >= 1, got {n_layers}")
    config = copy.deepcopy(model.config)
    old = config.text_config.num_hidden_layers
    config.text_config.num_hidden_layers = old + n_layers
    grown = _rebuilt(model, config, tuple(f"language_model.model.layers.{i}."
                                          for i in range(old, old + n_layers)))
    for layer in grown.language_model.model.layers[old:]:
        layer.apply(_fan_in_normal_)
        nn.init.zeros_(layer.self_attn.o_proj.weight)
        nn.init.zeros_(layer.mlp.down_proj.weight)
    return grown


def tiny_config(vocab_size: int, image_size: int = 128, patch_size: int = 16,
                vision_dim: int = 128, vision_layers: int = 3, llm_dim: int = 192,
                llm_layers: int = 4, heads: int = 4, bos_token_id: int = 1,
                eos_token_id: int = 2, pad_token_id: int = 0,
                norm_stats: dict | None = None) -> MiniVLAConfig:
    """The shipped MiniVLA's configuration (small enough to train on two CPU cores)."""
    vision = SiglipVisionConfig(
        image_size=image_size, patch_size=patch_size, hidden_size=vision_dim,
        intermediate_size=4 * vision_dim, num_hidden_layers=vision_layers,
        num_attention_heads=max(vision_dim // 64, 2), num_channels=3,
    )
    text = LlamaConfig(
        vocab_size=vocab_size, hidden_size=llm_dim, intermediate_size=int(2.75 * llm_dim),
        num_hidden_layers=llm_layers, num_attention_heads=heads, num_key_value_heads=heads,
        max_position_embeddings=512, bos_token_id=bos_token_id, eos_token_id=eos_token_id,
        pad_token_id=pad_token_id, tie_word_embeddings=False,
    )
    return MiniVLAConfig(vision_config=vision.to_dict(), text_config=text.to_dict(),
                         norm_stats=norm_stats, bos_token_id=bos_token_id,
                         eos_token_id=eos_token_id, pad_token_id=pad_token_id)
