"""MiniVLA's fan-in initialisation (train_minivla --init-scale fan_in)."""
import torch

from grounder.vla.minivla.modeling import (
    MiniVLAForActionPrediction,
    scale_init_by_fan_in,
    tiny_config,
)


def _vision_gradient(model: MiniVLAForActionPrediction) -> float:
    """Norm of the gradient a random readout of the last prompt state sends to the vision
    tower's patch embedding (random images, one prompt)."""
    torch.manual_seed(1)
    pixels = torch.rand(4, 3, 64, 64) * 2 - 1
    ids = torch.tensor([[1, 5, 6, 7, 8]]).expand(4, -1)
    last = model(input_ids=ids, pixel_values=pixels,
                 output_hidden_states=True).hidden_states[-2][:, -1]
    torch.manual_seed(2)
    (last * torch.randn_like(last)).sum().backward()
    return float(model.vision_backbone.featurizer.embeddings.patch_embedding.weight.grad.norm())


def test_fan_in_init_rescales_projector_and_language_model_only():
    torch.manual_seed(0)
    model = MiniVLAForActionPrediction(tiny_config(vocab_size=300, image_size=64))
    vision_before = {n: p.clone() for n, p in model.vision_backbone.named_parameters()}
    assert scale_init_by_fan_in(model) is model
    fc1 = model.projector.fc1.weight
    assert abs(float(fc1.std()) - fc1.shape[1] ** -0.5) < 0.1 * fc1.shape[1] ** -0.5
    q = model.language_model.model.layers[0].self_attn.q_proj.weight
    assert abs(float(q.std()) - q.shape[1] ** -0.5) < 0.1 * q.shape[1] ** -0.5
    for n, p in model.vision_backbone.named_parameters():
        assert torch.equal(p, vision_before[n]), n


def test_fan_in_init_sends_the_vision_tower_a_larger_gradient():
    torch.manual_seed(0)
    default = MiniVLAForActionPrediction(tiny_config(vocab_size=300, image_size=64))
    torch.manual_seed(0)
    scaled = scale_init_by_fan_in(
        MiniVLAForActionPrediction(tiny_config(vocab_size=300, image_size=64)))
    assert _vision_gradient(scaled) > 5 * _vision_gradient(default)


def test_fan_in_init_with_vision_rescales_the_vision_tower_too():
    torch.manual_seed(0)
    model = scale_init_by_fan_in(
        MiniVLAForActionPrediction(tiny_config(vocab_size=300, image_size=64)), vision=True)
    fc1 = model.vision_backbone.featurizer.encoder.layers[0].mlp.fc1.weight
    assert abs(float(fc1.std()) - fc1.shape[1] ** -0.5) < 0.1 * fc1.shape[1] ** -0.5


def test_named_minivlas_load_lazily_under_their_names(tmp_path) -> None:
    """``NAME=CHECKPOINT`` pairs name their VLA; a bare checkpoint names itself; a bad
    folder fails when it is reached, not before the earlier ones are used."""
    import pytest

    from grounder.vla.base import VLAError
    from grounder.vla.minivla import load_named_minivlas

    loaded = load_named_minivlas(f"v1=minivla-v1,minivla,bad={tmp_path}")
    name, vla = next(loaded)
    assert name == "v1" and vla.checkpoint == "minivla-v1"
    assert next(loaded)[0] == "minivla"
    with pytest.raises(VLAError):
        next(loaded)


def test_every_shipped_version_resolves_by_name_and_the_default_by_its_version() -> None:
    from grounder.vla.minivla import NAMED_CHECKPOINTS, WEIGHTS_DIR, resolve_checkpoint

    assert {"minivla-v1", "minivla-v2", "minivla-v3"} <= set(NAMED_CHECKPOINTS)
    assert resolve_checkpoint(None) == resolve_checkpoint("minivla") == WEIGHTS_DIR
    folders = {resolve_checkpoint(f"minivla-v{v}") for v in (1, 2, 3)}
    assert len(folders) == 3 and resolve_checkpoint("minivla-v3") == WEIGHTS_DIR
