"""``load_openvla`` on a tiny OpenVLA-format remote-code checkpoint, built offline.

The checkpoint folder is laid out as OpenVLA's: ``config.json`` whose ``auto_map`` names a
class in a modeling file copied into the folder (MiniVLA's modeling code plus a subclass
with OpenVLA's transformers-5 quirks: an argument-less ``tie_weights``, a
``_supports_sdpa`` property that touches ``language_model``, its own
``prepare_inputs_for_generation``), safetensors weights, tokenizer files and a
``preprocessor_config.json`` in the Prismatic format. Loading it exercises the
trust_remote_code path and the compatibility layer.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch

from grounder.vla import openvla
from grounder.vla.base import VLAError
from grounder.vla.minivla import build_tiny_minivla
from grounder.vla.minivla import modeling as minivla_modeling
from grounder.vla.openvla import (
    apply_transformers5_compat,
    layer_output_tensor,
    load_openvla,
    openvla_image_transform,
    patch_remote_class,
)
from grounder.vla.token_backend import OpenVLAFormatVLA, resize_normalize

torch.set_num_threads(1)
SIZE = 96  # build_tiny_minivla's image size
COMMANDS = ["put the carrot on the red board", "put the carrot on the blue board on the left"]

# OpenVLA's remote-code quirks under transformers 5, on MiniVLA's modules, and its batch-1
# generation: prepare_inputs_for_generation feeds only the last token once the cache holds
# the prompt, and predict_action is generate() + de-tokenisation + un-normalisation.
REMOTE_SUBCLASS = '''

import numpy as np


class OpenVLAStyleMiniVLA(MiniVLAForActionPrediction):
    """MiniVLA with the signatures and the predict_action of OpenVLA's 4.40-era class."""

    @property
    def _supports_sdpa(self):
        return self.language_model._supports_sdpa  # fails if read before __init__ sets it

    def tie_weights(self):  # no keyword arguments, as OpenVLA's override
        self.language_model.tie_weights()

    def prepare_inputs_for_generation(self, input_ids=None, past_key_values=None,
                                      pixel_values=None, attention_mask=None, **kwargs):
        cached = past_key_values is not None and past_key_values.get_seq_length() > 0
        if cached:  # the image and prompt are in the cache: the language model alone
            return {"input_ids": input_ids[:, -1:], "past_key_values": past_key_values,
                    "use_cache": True}
        return {"input_ids": input_ids, "attention_mask": attention_mask,
                "pixel_values": pixel_values, "use_cache": kwargs.get("use_cache")}

    def predict_action(self, input_ids, unnorm_key=None, **kwargs):
        """OpenVLA's predict_action for a tokenizer without Llama-2's trailing space."""
        n_dims = len(self.norm_stats[unnorm_key]["action"]["q01"])
        generated = self.generate(input_ids, max_new_tokens=n_dims, **kwargs)
        tokens = generated[0, -n_dims:].cpu().numpy()
        bins = np.linspace(-1, 1, self.config.n_action_bins)
        centres = (bins[:-1] + bins[1:]) / 2.0
        index = np.clip(self.vocab_size - tokens - 1, 0, centres.shape[0] - 1)
        normalized = centres[index]
        stats = self.norm_stats[unnorm_key]["action"]
        mask = np.asarray(stats.get("mask", np.ones_like(stats["q01"], dtype=bool)))
        high, low = np.array(stats["q99"]), np.array(stats["q01"])
        actions = np.where(mask, 0.5 * (normalized + 1) * (high - low) + low, normalized)
        self.last_generated = generated[0, -n_dims:].tolist()
        return actions
'''


def _tiny_model(scale: float = 100.0) -> tuple:
    """build_tiny_minivla with its ``lm_head`` scaled by ``scale``.

    A random init (``scale=1``) gives near-flat action logits; scaling ``lm_head`` by 100
    makes them peaky, so greedy actions depend on the weights (e.g. on an adapter);
    ``scale=0`` makes every logit equal, so greedy decoding is decided by tie-breaking.
    """
    model, tokenizer = build_tiny_minivla(seed=0)
    with torch.no_grad():
        model.language_model.lm_head.weight.mul_(scale)
    return model, tokenizer


def _images(n: int, seed: int = 0, size: int = SIZE) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def _write_checkpoint(folder: Path, model: torch.nn.Module, tokenizer: object) -> Path:
    """Save ``model`` as an OpenVLA-format remote-code checkpoint folder."""
    folder.mkdir(parents=True)
    source = Path(minivla_modeling.__file__).read_text()
    (folder / "modeling_tiny_openvla.py").write_text(source + REMOTE_SUBCLASS)
    model.config.auto_map = {
        "AutoConfig": "modeling_tiny_openvla.MiniVLAConfig",
        "AutoModelForVision2Seq": "modeling_tiny_openvla.OpenVLAStyleMiniVLA",
    }
    model.config.architectures = ["OpenVLAStyleMiniVLA"]
    model.save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    # Prismatic's preprocessor_config.json (single SigLIP-style backbone, no resize needed).
    (folder / "preprocessor_config.json").write_text(json.dumps({
        "image_processor_type": "PrismaticImageProcessor", "use_fused_vision_backbone": False,
        "image_resize_strategy": "resize-naive", "input_sizes": [[3, SIZE, SIZE]],
        "interpolations": ["bicubic"], "means": [[0.5, 0.5, 0.5]], "stds": [[0.5, 0.5, 0.5]],
    }))
    return folder


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The in-memory tiny MiniVLA, its tokenizer, and its remote-code checkpoint folder."""
    model, tokenizer = _tiny_model()
    folder = _write_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny-openvla", model,
                               tokenizer)
    cfg = model.config
    reference = OpenVLAFormatVLA(
        model, tokenizer, resize_normalize(SIZE, cfg.image_mean, cfg.image_std),
        norm_stats=cfg.norm_stats, vocab_size=cfg.text_config.vocab_size,
        n_bins=cfg.n_action_bins, name="minivla")
    return {"model": model, "tokenizer": tokenizer, "folder": folder, "reference": reference}


@pytest.fixture(scope="module")
def loaded(tiny: dict) -> OpenVLAFormatVLA:
    return load_openvla(str(tiny["folder"]))


def test_remote_code_checkpoint_matches_in_process_backend(tiny: dict,
                                                           loaded: OpenVLAFormatVLA) -> None:
    ref = tiny["reference"]
    images = _images(2)
    assert type(loaded.model).__name__ == "OpenVLAStyleMiniVLA"
    assert hasattr(loaded.model, "generate")  # GenerationMixin added for remote code
    assert getattr(type(loaded.model).tie_weights, "_grounder_compat", False)  # wrapped
    assert patch_remote_class(type(loaded.model)) is type(loaded.model)  # idempotent
    assert loaded.append_token_id is None  # not Llama-2's tokenizer
    assert loaded.unnorm_key == "vlg_suite"
    np.testing.assert_array_equal(loaded.act(images, COMMANDS), ref.act(images, COMMANDS))
    np.testing.assert_array_equal(loaded.action_distributions(images, COMMANDS),
                                  ref.action_distributions(images, COMMANDS))
    names = list(loaded.layer_modules())
    assert names[:2] == ["vision", "projector"] and "llm.layer.1" in names


@pytest.mark.parametrize("scale", [100.0, 1.0, 0.0], ids=["peaky", "random-init", "tied"])
def test_greedy_decoding_is_predict_action_token_for_token(scale: float,
                                                            tmp_path: Path) -> None:
    """Batched greedy decoding = the remote class's own predict_action, row by row.

    predict_action is generate(): a batch-1 greedy search whose step is torch.argmax over
    token logits. The backend chooses among the action tokens only, so the reference gets
    the text tokens suppressed (generate's suppress_tokens, passed through predict_action's
    kwargs); on these models nothing else separates the two.
    """
    model, tokenizer = _tiny_model(scale)
    vla = load_openvla(str(_write_checkpoint(tmp_path / "ckpt", model, tokenizer)))
    commands = COMMANDS + ["put the carrot on the green board"]
    images = _images(len(commands), seed=5)
    batched = vla.greedy_prefix(images, commands)  # rows of different lengths, padded
    actions = vla.act(images, commands)
    first = vla.actions.first_id
    rows, _ = vla.prompt_ids(commands)
    for i, row in enumerate(rows):
        ids = torch.tensor([row])
        expected = vla.model.predict_action(
            ids, unnorm_key="vlg_suite", pixel_values=vla.image_transform(images[i: i + 1]),
            attention_mask=torch.ones_like(ids), do_sample=False,
            suppress_tokens=list(range(first)))
        assert batched[i].tolist() == vla.model.last_generated, i
        np.testing.assert_array_equal(actions[i], expected.astype(np.float32))
    # What makes the cases differ: flat logits give every action token almost the same
    # probability, and the lowest id shares its bin centre with the next one, so an argmax
    # over merged centres would always pick that edge bin (token first + 1).
    logits = vla._teacher_forced_logits(images, commands, batched)
    merged_choice = vla._centre_probs(logits).argmax(-1)
    if scale == 0.0:
        assert (batched == first).all()  # ties go to the lowest id, as torch.argmax
        assert (merged_choice == vla.actions.n_values - 1).all()
    elif scale == 1.0:
        assert (merged_choice == vla.actions.n_values - 1).all()
        assert len(np.unique(batched)) > 3  # the token argmax follows the weights


class _CallCounter:
    """Counts forward calls of a module (a forward hook that only counts)."""

    def __init__(self, module: torch.nn.Module) -> None:
        self.calls = 0
        self.handle = module.register_forward_hook(self._hook)

    def _hook(self, *_: object) -> None:
        self.calls += 1


@pytest.mark.parametrize("backbone", ["num_patches", "timm_patch_embed", "unknown"])
def test_capture_runs_the_vision_towers_once_per_batch(backbone: str) -> None:
    """prepare_inputs + the capture forward run the vision backbone once per batch.

    ``timm_patch_embed`` is the layout of OpenVLA's PrismaticVisionBackbone (no
    ``num_patches``; timm featurisers whose ``patch_embed`` knows the patch grid);
    ``unknown`` says nothing, and is counted once on the first batch, then cached.
    """
    from probing.hooks import LayerCapture

    model, tokenizer = _tiny_model()
    tower = model.vision_backbone
    n_patches = tower.num_patches
    if backbone != "num_patches":
        del tower.num_patches
    if backbone == "timm_patch_embed":
        tower.featurizer.patch_embed = torch.nn.Module()
        tower.featurizer.patch_embed.num_patches = n_patches
    cfg = model.config
    vla = OpenVLAFormatVLA(model, tokenizer, resize_normalize(SIZE, cfg.image_mean,
                                                              cfg.image_std),
                           norm_stats=cfg.norm_stats, vocab_size=cfg.text_config.vocab_size)
    counter = _CallCounter(tower)
    images = _images(3)
    commands = COMMANDS + ["put the carrot on the green board"]
    with LayerCapture(vla, ["projector", "llm.layer.1"]) as cap:
        per_batch = []
        for _ in range(2):
            before = counter.calls
            feats = cap.capture(images, commands)
            per_batch.append(counter.calls - before)
    assert feats[("llm.layer.1", "last_prompt")].shape == (3, cfg.text_config.hidden_size)
    # the count used for positions is the model's own: the forward's sequence length
    inputs = vla.prepare_inputs(images, commands)
    out = vla.forward_inputs(inputs)
    assert out.logits.shape[1] == inputs["input_ids"].shape[1] + n_patches
    assert inputs["positions"]["patches"].sum(1).tolist() == [n_patches] * 3
    assert per_batch == ([2, 1] if backbone == "unknown" else [1, 1])


def test_errors_are_one_line_vla_errors(tiny: dict, tmp_path: Path) -> None:
    with pytest.raises(VLAError, match="unnorm_key") as info:
        load_openvla(str(tiny["folder"]), unnorm_key="bridge_orig")
    assert "\n" not in str(info.value) and "vlg_suite" in str(info.value)
    with pytest.raises(VLAError, match="no OpenVLA checkpoint") as info:
        load_openvla(str(tmp_path / "missing"))
    assert "\n" not in str(info.value)
    # Without eager attention, transformers 5 reads _supports_sdpa before language_model exists.
    with pytest.raises(VLAError, match="_supports_sdpa") as info:
        load_openvla(str(tiny["folder"]), attn_implementation="sdpa")
    assert "\n" not in str(info.value)
    with pytest.raises(VLAError, match="no PEFT adapter"):
        load_openvla(str(tiny["folder"]), adapter=str(tmp_path / "no-adapter"))


def test_lora_adapter_changes_actions_and_keeps_layer_names(tiny: dict, tmp_path: Path,
                                                            loaded: OpenVLAFormatVLA) -> None:
    from peft import LoraConfig, get_peft_model

    base, _ = _tiny_model()  # same weights as the checkpoint
    # q_proj/v_proj of the language model only (SigLIP's attention has them too).
    lora = LoraConfig(r=4, lora_alpha=8, target_modules=r".*language_model.*\.(q_proj|v_proj)")
    peft_model = get_peft_model(base, lora)
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for name, param in peft_model.named_parameters():
            if "lora_B" in name:  # zero-initialised: perturb so the adapter matters
                param.copy_(torch.randn(param.shape, generator=gen) * 0.5)
    adapter = tmp_path / "adapter"
    peft_model.save_pretrained(adapter)

    adapted = load_openvla(str(tiny["folder"]), adapter=str(adapter))
    assert type(adapted.model).__name__ == "PeftModel"
    names = dict(adapted.model.named_modules())
    assert any(n.startswith("base_model.model.vision_backbone") for n in names)
    mods = adapted.layer_modules()
    assert list(mods)[:4] == ["vision", "projector", "llm.layer.0", "llm.layer.1"]
    assert mods["vision"] is names["base_model.model.vision_backbone"]
    images = _images(4, seed=3)
    commands = COMMANDS * 2
    assert not np.array_equal(adapted.action_distributions(images, commands),
                              loaded.action_distributions(images, commands))
    assert not np.array_equal(adapted.act(images, commands), loaded.act(images, commands))


def test_compat_is_idempotent_and_reexports_tokenization_names() -> None:
    first = apply_transformers5_compat()
    assert apply_transformers5_compat() == first
    from transformers.tokenization_utils import (  # noqa: F401 — the import is the test
        PaddingStrategy,
        PreTokenizedInput,
        TextInput,
        TruncationStrategy,
    )
    from transformers.tokenization_utils_base import PaddingStrategy as Base

    assert PaddingStrategy is Base


def test_layer_output_tensor_handles_tuples_and_tensors() -> None:
    hidden = torch.randn(2, 5, 8)
    assert layer_output_tensor(hidden) is hidden
    assert layer_output_tensor((hidden, None)) is hidden
    with pytest.raises(TypeError):
        layer_output_tensor(None)


def test_fused_transform_on_constant_image() -> None:
    means = [[0.485, 0.456, 0.406], [0.5, 0.5, 0.5]]
    stds = [[0.229, 0.224, 0.225], [0.5, 0.5, 0.5]]
    transform = openvla_image_transform({
        "use_fused_vision_backbone": True, "image_resize_strategy": "resize-naive",
        "input_sizes": [[3, 224, 224], [3, 224, 224]], "interpolations": ["bicubic"] * 2,
        "means": means, "stds": stds})
    colour = np.array([51, 102, 204], dtype=np.uint8)
    images = np.broadcast_to(colour, (2, 120, 160, 3)).copy()
    pixels = transform(images)
    assert pixels.shape == (2, 6, 224, 224) and pixels.dtype == torch.float32
    expected = [(c / 255 - m) / s for m, s in zip(means, stds) for c, m, s in
                zip(colour.tolist(), m, s)]
    # hand check of channel 0: (51/255 - 0.485) / 0.229 = (0.2 - 0.485) / 0.229
    assert expected[0] == pytest.approx(-1.2445414847, abs=1e-9)
    assert expected[3:] == pytest.approx([-0.6, -0.2, 0.6], abs=1e-9)
    for ch, value in enumerate(expected):
        assert torch.allclose(pixels[:, ch], torch.tensor(value, dtype=torch.float32),
                              atol=1e-6), ch


def test_resize_crop_and_letterbox_shapes() -> None:
    images = _images(1, size=50)
    images = np.concatenate([images, images], axis=2)  # 50 x 100
    for strategy in ("resize-crop", "letterbox"):
        out = openvla_image_transform({"image_resize_strategy": strategy,
                                       "input_sizes": [[3, 32, 32]]}, dtype=torch.bfloat16)(images)
        assert out.shape == (1, 3, 32, 32) and out.dtype == torch.bfloat16


def test_missing_auto_map_is_reported(tiny: dict, tmp_path: Path) -> None:
    folder = tmp_path / "no-auto-map"
    shutil.copytree(tiny["folder"], folder)
    cfg = json.loads((folder / "config.json").read_text())
    cfg.pop("auto_map")
    (folder / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(VLAError):
        load_openvla(str(folder))


# ---- dependency failures, simulated: each is one line naming the fix ---------------------
def _variant(tiny: dict, folder: Path, config_edit=None, modeling_prefix: str = "") -> Path:
    """A copy of the tiny checkpoint with its config.json / modeling file edited."""
    shutil.copytree(tiny["folder"], folder)
    cfg = json.loads((folder / "config.json").read_text())
    if config_edit is not None:
        config_edit(cfg)
    (folder / "config.json").write_text(json.dumps(cfg))
    modeling = folder / "modeling_tiny_openvla.py"
    modeling.write_text(modeling_prefix + modeling.read_text())
    return folder


def _one_line_error(call, *args, **kwargs) -> str:
    with pytest.raises(VLAError) as info:
        call(*args, **kwargs)
    message = str(info.value)
    assert "\n" not in message, message
    return message


def _needs_towers(cfg: dict) -> None:
    # what OpenVLA's config names (its remote code builds timm towers from these)
    cfg["timm_model_ids"] = ["vit_so400m_patch14_siglip_224"]


def test_missing_timm_names_the_openvla_extra(tiny: dict, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "timm", None)  # import timm -> ModuleNotFoundError
    for name, kwargs in (("by-config", {"config_edit": _needs_towers}),
                         ("by-import", {"modeling_prefix": "import timm  # towers\n"})):
        folder = _variant(tiny, tmp_path / name, **kwargs)
        message = _one_line_error(load_openvla, str(folder))
        assert "need timm 0.9.16, which is not installed" in message
        assert f'pip install -e ".[openvla]" "torch=={torch.__version__}"' in message
    # in the pinned environment (transformers 4) the fix is its setup script
    monkeypatch.setattr(openvla, "transformers_major", lambda: 4)
    assert "bash scripts/openvla_env.sh" in _one_line_error(openvla.check_timm)


def test_rejected_timm_version_is_named_and_accepted_ones_load(
        tiny: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = types.ModuleType("timm")
    fake.__version__ = "1.0.31"
    monkeypatch.setitem(sys.modules, "timm", fake)
    folder = _variant(tiny, tmp_path / "towers", config_edit=_needs_towers)
    message = _one_line_error(load_openvla, str(folder))
    assert "timm 1.0.31 is installed" in message
    assert "0.9.10, 0.9.11, 0.9.12, 0.9.16" in message and ".[openvla]" in message
    fake.__version__ = "0.9.16"
    assert openvla.check_timm() == "0.9.16"
    assert load_openvla(str(folder)).unnorm_key == "vlg_suite"


def test_incompatible_peft_fails_before_loading(tiny: dict, tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    # a peft newer than the pinned transformers 4.40.1: its import names what 4.40 lacks
    fake = tmp_path / "site" / "peft"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text(
        "raise ImportError(\"cannot import name 'EncoderDecoderCache' from 'transformers'\")\n")
    for name in [m for m in sys.modules if m == "peft" or m.startswith("peft.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    adapter = tmp_path / "adapter"
    adapter.mkdir()
    (adapter / "adapter_config.json").write_text("{}")
    loads = []
    monkeypatch.setattr(openvla, "_model_class", lambda *a: loads.append(a))
    message = _one_line_error(load_openvla, str(tiny["folder"]), adapter=str(adapter))
    assert "does not import under transformers" in message and "EncoderDecoderCache" in message
    assert "pip install -U peft" in message
    assert loads == []  # failed before the model class was even resolved
    monkeypatch.setattr(openvla, "transformers_major", lambda: 4)
    assert "pip install peft==0.10.0" in _one_line_error(openvla.import_peft)


def test_checkpoint_without_norm_stats_names_the_fix(tiny: dict, tmp_path: Path) -> None:
    folder = _variant(tiny, tmp_path / "no-stats", config_edit=lambda c: c.pop("norm_stats"))
    message = _one_line_error(load_openvla, str(folder))
    assert "no norm_stats" in message and "dataset_statistics.json beside config.json" in message
    # statistics shipped beside the config are found, and a wrong key lists them
    (folder / "dataset_statistics.json").write_text(json.dumps(
        {k: tiny["model"].config.norm_stats["vlg_suite"] for k in ("bridge_orig", "fractal")}))
    message = _one_line_error(load_openvla, str(folder), unnorm_key="vlg_suite")
    assert "choose one of bridge_orig, fractal" in message
    message = _one_line_error(load_openvla, str(folder))
    assert "several datasets" in message and "bridge_orig, fractal" in message


def test_serve_cli_prints_the_fix_on_one_line_and_exits_2(
        tiny: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture) -> None:
    from grounder.vla import serve

    monkeypatch.setitem(sys.modules, "timm", None)
    folder = _variant(tiny, tmp_path / "towers", config_edit=_needs_towers)
    with pytest.raises(SystemExit) as info:
        serve.main(["--vla", "openvla", "--arg", f"checkpoint={folder}", "--port", "0"])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and ".[openvla]" in err, err


# A torchvision built for another torch, as on a CPU-torch machine with PyPI's torchvision:
# its compiled library does not load, and its import registers shape functions for ops
# that only that library defines (what torchvision/_meta_registrations.py does).
FAKE_TORCHVISION_INIT = '''
import torch

__version__ = "0.28.0"

@torch.library.register_fake("torchvision::nms")
def _nms(dets, scores, iou_threshold):
    return dets.new_empty(0, dtype=torch.long)

@torch.library.register_fake("torchvision::qnms")
def _qnms(dets, scores, iou_threshold):
    return dets.new_empty(0, dtype=torch.long)
'''
STUB_SCRIPT = '''
import torch
torch.set_num_threads(1)
try:
    import torchvision
    print("imported without the stub")
except RuntimeError as err:
    print("without the stub:", err)
from grounder.vla import openvla  # applies the stub at import
print("state:", openvla.ensure_torchvision_importable())
try:
    import torchvision
    print("imported", torchvision.__version__)
    torch.ops.torchvision.nms(torch.zeros(1, 4), torch.zeros(1), 0.5)
except Exception as err:
    print("then:", type(err).__name__)
try:
    openvla.check_timm()
except openvla.VLAError as err:
    print("check_timm:", err)
'''


def _fake_torchvision(root: Path, init_source: str) -> Path:
    pkg = root / "torchvision"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(init_source)
    (pkg / "_C.so").write_bytes(b"built for another torch")  # cannot load
    meta = root / "torchvision-0.28.0.dist-info"
    meta.mkdir()
    (meta / "METADATA").write_text("Metadata-Version: 2.1\nName: torchvision\nVersion: 0.28.0\n")
    return root


def _run(script: str, pythonpath: Path) -> str:
    # a fresh interpreter: the stub's op schemas are process-wide
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(pythonpath), str(Path(__file__).resolve().parents[2])]), "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_torchvision_for_another_torch_is_stubbed_only_where_it_cannot_load(
        tmp_path: Path) -> None:
    root = _fake_torchvision(tmp_path / "site", FAKE_TORCHVISION_INIT)
    # timm that imports torchvision as the real one does (its data transforms)
    (root / "timm").mkdir()
    (root / "timm" / "__init__.py").write_text('import torchvision\n__version__ = "0.9.16"\n')
    out = _run(STUB_SCRIPT, root)
    assert "without the stub: operator torchvision::nms does not exist" in out
    assert "state: stubbed" in out and "imported 0.28.0" in out
    assert "then: NotImplementedError" in out  # a stubbed op: a schema with no kernel
    assert "check_timm:" not in out  # timm imports through the stubbed torchvision


def test_torchvision_that_still_cannot_import_is_one_line(tmp_path: Path) -> None:
    root = _fake_torchvision(tmp_path / "site", 'raise RuntimeError("operator '
                             'torchvision::roi_align does not exist")\n')
    (root / "timm").mkdir()
    (root / "timm" / "__init__.py").write_text('import torchvision\n__version__ = "0.9.16"\n')
    out = _run(STUB_SCRIPT, root)
    line = next(x for x in out.splitlines() if x.startswith("check_timm:"))
    assert "cannot import torchvision 0.28.0 beside torch" in line
    assert "pip uninstall -y torchvision timm" in line and ".[openvla]" in line


# ---- timm towers in OpenVLA's layout (run where timm 0.9.x imports) ----------------------
TIMM_SUBCLASS = '''

from functools import partial

import timm


class PrismaticLayoutTowers(nn.Module):
    """Fused timm ViTs as OpenVLA's PrismaticVisionBackbone: each featuriser's forward is
    get_intermediate_layers of its second-to-last block (patch tokens only, the class and
    register tokens dropped), features concatenated; no num_patches attribute."""

    def __init__(self, size, dims):
        super().__init__()
        self.use_fused_vision_backbone = True
        towers = []
        for dim, reg in zip(dims, (4, 0)):
            tower = timm.create_model("vit_small_patch16_224", pretrained=False, num_classes=0,
                                      img_size=size, embed_dim=dim, depth=2, num_heads=2,
                                      reg_tokens=reg)
            layers = partial(tower.get_intermediate_layers, n={len(tower.blocks) - 2})
            tower.forward = lambda x, layers=layers: layers(x)[0]
            towers.append(tower)
        self.featurizer, self.fused_featurizer = towers
        self.embed_dim = sum(dims)

    def forward(self, pixel_values):
        img, fused = torch.split(pixel_values, [3, 3], dim=1)
        return torch.cat([self.featurizer(img), self.fused_featurizer(fused)], dim=2)


class TimmTowerVLA(OpenVLAStyleMiniVLA):
    def __init__(self, config):
        super().__init__(config)
        half = config.vision_config.hidden_size // 2
        self.vision_backbone = PrismaticLayoutTowers(config.vision_config.image_size,
                                                     (half, half))
'''


@pytest.fixture(scope="module")
def timm_vla(tmp_path_factory: pytest.TempPathFactory) -> OpenVLAFormatVLA:
    """A random-init checkpoint whose remote code builds timm towers, loaded."""
    if openvla.ensure_torchvision_importable() == "absent":
        pytest.skip("timm towers need torchvision (pip install -e '.[openvla]')")
    try:
        openvla.check_timm()
    except VLAError as err:
        pytest.skip(f"timm towers need a timm OpenVLA accepts: {err}")
    from transformers.dynamic_module_utils import get_class_from_dynamic_module

    model, tokenizer = _tiny_model(scale=1.0)
    folder = _write_checkpoint(tmp_path_factory.mktemp("timm") / "ckpt", model, tokenizer)
    modeling = folder / "modeling_tiny_openvla.py"
    modeling.write_text(modeling.read_text() + TIMM_SUBCLASS)
    model.config.auto_map["AutoModelForVision2Seq"] = "modeling_tiny_openvla.TimmTowerVLA"
    proc = json.loads((folder / "preprocessor_config.json").read_text())
    proc.update(use_fused_vision_backbone=True, input_sizes=[[3, SIZE, SIZE]] * 2,
                interpolations=["bicubic"] * 2, means=[[0.485, 0.456, 0.406], [0.5] * 3],
                stds=[[0.229, 0.224, 0.225], [0.5] * 3])
    (folder / "preprocessor_config.json").write_text(json.dumps(proc))
    cls = openvla.patch_remote_class(get_class_from_dynamic_module(
        "modeling_tiny_openvla.TimmTowerVLA", str(folder)))
    torch.manual_seed(0)
    cls._from_config(model.config, attn_implementation="eager").save_pretrained(folder)
    return load_openvla(str(folder))


def test_timm_towers_patch_count_greedy_and_hooks(timm_vla: OpenVLAFormatVLA) -> None:
    from probing.hooks import LayerCapture

    vla = timm_vla
    assert vla.num_patches == (SIZE // 16) ** 2  # from patch_embed, with no forward
    images, commands = _images(3, seed=2), COMMANDS + ["put the carrot on the green board"]
    counter = _CallCounter(vla._core.vision_backbone)
    with LayerCapture(vla, ["projector", "llm.layer.0"]) as cap:
        feats = cap.capture(images, commands)
    assert counter.calls == 1
    inputs = vla.prepare_inputs(images, commands)
    out = vla.forward_inputs(inputs)
    assert out.logits.shape[1] == inputs["input_ids"].shape[1] + vla.num_patches
    ref = out.hidden_states[1][torch.arange(3), inputs["positions"]["last_prompt"]]
    np.testing.assert_array_equal(feats[("llm.layer.0", "last_prompt")], ref.float().numpy())
    greedy = vla.greedy_prefix(images, commands)
    first = vla.actions.first_id
    for i, row in enumerate(vla.prompt_ids(commands)[0]):
        ids = torch.tensor([row])
        vla.model.predict_action(ids, unnorm_key="vlg_suite", do_sample=False,
                                 pixel_values=vla.image_transform(images[i: i + 1]),
                                 attention_mask=torch.ones_like(ids),
                                 suppress_tokens=list(range(first)))
        assert greedy[i].tolist() == vla.model.last_generated
