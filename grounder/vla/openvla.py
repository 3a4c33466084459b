"""OpenVLA-format checkpoints (``openvla/openvla-7b``, RL4VLA, local folders) as a VLA backend.

:func:`load_openvla` loads a checkpoint's own remote-code class (the ``auto_map`` entry of
its ``config.json``), its tokenizer and ``norm_stats``, and wraps them in
:class:`~grounder.vla.token_backend.OpenVLAFormatVLA` (batched teacher-forced inference,
exact action-token distributions, hookable layers)::

    from grounder.vla.openvla import load_openvla
    vla = load_openvla("openvla/openvla-7b", unnorm_key="bridge_orig", device="cuda",
                       dtype="bfloat16")
    actions = vla.act(images, ["put the carrot on the plate"])      # (B, 7) float32

Two environments run it:

- **transformers 5** (this project's ``.venv``): :func:`apply_transformers5_compat` patches
  the breakages of OpenVLA's 4.40-era remote code. The real OpenVLA vision towers need
  ``timm`` 0.9.x (the class accepts 0.9.10-0.9.12 and 0.9.16); install it without
  replacing the installed torch::

      pip install -e ".[openvla]" "torch==$(python -c 'import torch; print(torch.__version__)')"

  (plain ``pip install timm==0.9.16`` lets pip swap a CPU torch for the CUDA build).
- **the pinned environment** ``.venv-openvla`` (``scripts/openvla_env.sh``: torch 2.13.0,
  transformers 4.40.1, tokenizers 0.19.1, timm 0.9.10, peft 0.10.0): the versions OpenVLA
  was released with. Serve the model from there and drive it from the grounder over the
  websocket::

      .venv-openvla/bin/python -m grounder.vla.serve --vla openvla \\
          --arg checkpoint=openvla/openvla-7b --arg unnorm_key=bridge_orig --port 8000
      # grounder side (project .venv): --vla remote --arg host=localhost --arg port=8000

timm imports torchvision, and PyPI's torchvision (built against CUDA torch) cannot load
its compiled ops beside the CPU torch wheel: its import then dies on
``operator torchvision::nms does not exist`` while registering shape functions for ops
that OpenVLA never calls. :func:`ensure_torchvision_importable` defines those op schemas
(without kernels) when, and only when, ``torchvision._C`` cannot load, so both routes run
on CPU machines; every other failure of these routes is a one-line :class:`VLAError`
naming the fix (:func:`check_timm`, :func:`import_peft`).

The image transform reproduces OpenVLA's ``PrismaticImageProcessor`` (timm's
Resize -> CenterCrop -> ToTensor -> Normalize per vision backbone, channel-stacked for
fused DINOv2+SigLIP backbones) with PIL alone, from ``preprocessor_config.json`` read as
JSON (``AutoProcessor`` needs timm/torchvision and fails under transformers 5).
"""

from __future__ import annotations

import functools
import inspect
import json
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from grounder.vla.base import VLAError

LLAMA2_SPACE_ID = 29871  # Llama-2's bare "▁": OpenVLA's predict_action appends it to prompts
LLAMA2_VOCAB = 32000
# Model-class keys of ``auto_map`` in preference order (OpenVLA uses AutoModelForVision2Seq).
AUTO_MAP_KEYS = ("AutoModelForVision2Seq", "AutoModelForImageTextToText",
                 "AutoModelForCausalLM", "AutoModel")
# Fallback normalisation per timm featuriser family, when no preprocessor_config.json exists.
_TIMM_NORMS = {
    "dinov2": ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225)),
    "siglip": ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5)),
    "clip": ((0.48145466, 0.4578275, 0.40821073), (0.26862954, 0.26130258, 0.27577711)),
    "in1k": ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5)),
}
_TOKENIZATION_NAMES = ("PaddingStrategy", "PreTokenizedInput", "TextInput", "TruncationStrategy")
_COMPAT_DONE: list[str] = []  # names of the process-wide patches applied so far
# timm releases OpenVLA's PrismaticForConditionalGeneration accepts (it raises on others).
OPENVLA_TIMM_VERSIONS = ("0.9.10", "0.9.11", "0.9.12", "0.9.16")
# The torchvision ops whose shape functions torchvision registers without first checking
# that its compiled library loaded (torchvision/_meta_registrations.py): their schemas must
# exist for `import torchvision` to finish. OpenVLA never calls either.
TORCHVISION_STUB_SCHEMAS = (
    "nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
    "qnms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
)
# peft for the pinned transformers 4.40.1: later releases import names 4.40 lacks
# (EncoderDecoderCache, ...).
PEFT_FOR_TRANSFORMERS4 = "0.10.0"
_TORCHVISION_STUB: list[Any] = []  # the torch.library.Library holding the stub schemas


# ---- hooks -------------------------------------------------------------------------------
def layer_output_tensor(output: Any) -> torch.Tensor:
    """The hidden-state tensor of a decoder layer's forward-hook output.

    Decoder layers return a tuple ``(hidden_states, ...)`` under transformers 4.40 and a
    bare tensor under 5.x; hooks that read activations call this so that they
    work in both environments. ``ModelOutput``-like objects give ``last_hidden_state``.
    """
    if isinstance(output, torch.Tensor):
        return output
    if isinstance(output, (tuple, list)) and output and isinstance(output[0], torch.Tensor):
        return output[0]
    hidden = getattr(output, "last_hidden_state", None)
    if isinstance(hidden, torch.Tensor):
        return hidden
    raise TypeError(f"no hidden-state tensor in a layer output of type {type(output).__name__}")


# ---- transformers 5 compatibility --------------------------------------------------------
def transformers_major() -> int:
    """Major version of the installed transformers."""
    import transformers

    return int(transformers.__version__.split(".")[0])


def apply_transformers5_compat() -> list[str]:
    """Process-wide patches that let OpenVLA's 4.40-era remote code import under transformers 5.

    Idempotent; a no-op under transformers < 5. Per-class patches (generation mixin,
    ``tie_weights``) are applied to each loaded class by :func:`patch_remote_class`, and
    ``_supports_sdpa`` is dodged by loading with ``attn_implementation="eager"``.

    Returns:
        The names of the patches now in force.
    """
    if transformers_major() < 5 or _COMPAT_DONE:
        return list(_COMPAT_DONE)
    import importlib

    import transformers.tokenization_utils_base as base

    # Breakage 1: processing_prismatic.py does
    # ``from transformers.tokenization_utils import PaddingStrategy, PreTokenizedInput,
    # TextInput, TruncationStrategy``; in 5.x ``tokenization_utils`` is a legacy alias module
    # without them (they live in ``tokenization_utils_base``). Re-export them there.
    legacy = sys.modules.get("transformers.tokenization_utils")
    if legacy is None:
        legacy = importlib.import_module("transformers.tokenization_utils")
    for name in _TOKENIZATION_NAMES:
        if name not in vars(legacy):
            setattr(legacy, name, getattr(base, name))
    _COMPAT_DONE.append("tokenization_utils_exports")
    return list(_COMPAT_DONE)


def _accepts(fn: Callable, names: Sequence[str]) -> bool:
    """Whether ``fn`` takes every keyword in ``names`` (or ``**kwargs``)."""
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return True
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return True
    have = {p.name for p in params}
    return all(n in have for n in names)


def patch_remote_class(cls: type) -> type:
    """Make a 4.40-era remote model class load and generate under transformers 5.

    Returns the class to instantiate (possibly a new subclass); idempotent.
    """
    if transformers_major() < 5:
        return cls
    # Breakage 2: PreTrainedModel no longer inherits GenerationMixin, so the class
    # has no generate() (predict_action needs it). Add the mixin exactly as transformers'
    # own Auto classes do for remote code they load (add_generation_mixin_to_remote_model).
    from transformers.models.auto.auto_factory import add_generation_mixin_to_remote_model

    cls = add_generation_mixin_to_remote_model(cls)
    # Breakage 4 (3 is _supports_sdpa, see load_openvla): post_init() / from_pretrained() call
    # tie_weights(missing_keys=..., recompute_mapping=...), but OpenVLA's override takes no
    # arguments. Wrap it to drop the keywords it does not accept.
    original = cls.tie_weights
    if not getattr(original, "_grounder_compat", False) and not _accepts(
            original, ("missing_keys", "recompute_mapping")):
        accepted = set(inspect.signature(original).parameters)

        @functools.wraps(original)
        def tie_weights(self: Any, *args: Any, **kwargs: Any) -> Any:
            return original(self, *args, **{k: v for k, v in kwargs.items() if k in accepted})

        tie_weights._grounder_compat = True  # type: ignore[attr-defined]
        cls.tie_weights = tie_weights
    return cls


# ---- optional dependencies: one-line errors naming the fix -------------------------------
def _installed_version(dist: str) -> str | None:
    """The installed version of distribution ``dist`` without importing it (None: absent)."""
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _timm_fix() -> str:
    """The command that installs a timm OpenVLA accepts in the running environment."""
    if transformers_major() >= 5:
        # Pinning the installed torch keeps pip from replacing a CPU wheel with the CUDA
        # build (several GB) to satisfy the newest torchvision.
        return (f"pip install -e \".[openvla]\" \"torch=={torch.__version__}\" "
                "(timm 0.9.16 and the torchvision of this torch)")
    return "bash scripts/openvla_env.sh (the pinned environment, timm 0.9.10)"


def _op_exists(qualified: str) -> bool:
    namespace, name = qualified.split("::")
    try:
        getattr(getattr(torch.ops, namespace), name)
    except (AttributeError, RuntimeError):
        return False
    return True


def ensure_torchvision_importable() -> str:
    """Let ``import torchvision`` succeed beside a torch whose build it does not match.

    PyPI's torchvision is compiled against PyPI's (CUDA) torch; beside the CPU torch wheel
    its ``_C`` library fails to load, and ``import torchvision`` then dies registering
    shape functions for :data:`TORCHVISION_STUB_SCHEMAS`. Only in that case, define those
    schemas without kernels (calling them raises torch's "could not run" error); nothing
    else of torchvision's compiled ops is touched, and timm's ViTs use none of them.

    Returns:
        ``absent`` (no torchvision), ``imported`` (already imported), ``native`` (its
        ``_C`` loads) or ``stubbed``.
    """
    import importlib.util

    if "torchvision" in sys.modules:
        return "imported"
    spec = importlib.util.find_spec("torchvision")
    if spec is None or not spec.submodule_search_locations:
        return "absent"
    if _TORCHVISION_STUB:
        return "stubbed"
    folder = Path(next(iter(spec.submodule_search_locations)))
    libs = sorted(folder.glob("_C*.so")) + sorted(folder.glob("_C*.pyd"))
    if libs:
        try:
            torch.ops.load_library(str(libs[0]))  # what torchvision's own import does
            return "native"
        except (OSError, RuntimeError, ImportError):
            pass  # a build for another torch: fall through to the stub
    lib = torch.library.Library("torchvision", "FRAGMENT")
    for schema in TORCHVISION_STUB_SCHEMAS:
        if not _op_exists("torchvision::" + schema.split("(")[0]):
            lib.define(schema)
    _TORCHVISION_STUB.append(lib)
    return "stubbed"


def check_timm() -> str:
    """Import timm as OpenVLA's remote code will, and check its version.

    Returns:
        The timm version.

    Raises:
        VLAError: one line naming the install command, when timm is absent, does not
            import (torchvision that cannot load beside this torch) or is a release that
            OpenVLA's class rejects.
    """
    state = ensure_torchvision_importable()
    try:
        import timm
    except ModuleNotFoundError as err:
        if err.name != "timm":  # timm is there, one of its imports is not
            raise VLAError(f"timm does not import ({_one_line(err)}): {_timm_fix()}") from err
        raise VLAError(f"OpenVLA's vision towers need timm {OPENVLA_TIMM_VERSIONS[-1]}, "
                       f"which is not installed: {_timm_fix()}") from err
    except Exception as err:  # noqa: BLE001 — reported in one line with the fix
        tv = _installed_version("torchvision")
        if tv is not None and ("torchvision" in str(err) or state == "stubbed"):
            raise VLAError(f"timm cannot import torchvision {tv} beside torch "
                           f"{torch.__version__} ({_one_line(err)}): pip uninstall -y "
                           f"torchvision timm, then {_timm_fix()}") from err
        raise VLAError(f"timm does not import ({_one_line(err)}): {_timm_fix()}") from err
    version = str(getattr(timm, "__version__", "unknown"))
    if version not in OPENVLA_TIMM_VERSIONS:
        raise VLAError(f"timm {version} is installed, but OpenVLA's class accepts only timm "
                       f"{', '.join(OPENVLA_TIMM_VERSIONS)}: {_timm_fix()}")
    return version


def import_peft() -> Any:
    """``peft.PeftModel``, or a one-line :class:`VLAError` naming the peft to install.

    Run before loading the model, so that an adapter that cannot be applied fails in
    seconds rather than after minutes of loading a 7B checkpoint.
    """
    import transformers

    version = _installed_version("peft")
    fix = (f"pip install peft=={PEFT_FOR_TRANSFORMERS4} (the release for transformers 4.40; "
           "scripts/openvla_env.sh pins it)" if transformers_major() < 5
           else "pip install -U peft")
    if version is None:
        raise VLAError(f"adapters need peft, which is not installed: {fix}")
    try:
        from peft import PeftModel
    except Exception as err:  # noqa: BLE001
        raise VLAError(f"peft {version} does not import under transformers "
                       f"{transformers.__version__} ({_one_line(err)}): {fix}") from err
    return PeftModel


def _remote_code_needs_timm(checkpoint: str) -> bool:
    """Whether the checkpoint's remote code imports timm (OpenVLA's Prismatic towers).

    Read from the raw ``config.json`` (its ``timm_model_ids``) and the modules its
    ``auto_map`` names, before anything imports them: the config class may live in the
    same file as the model.
    """
    found = _checkpoint_file(checkpoint, "config.json")
    if found is None:
        return False
    try:
        raw = json.loads(found.read_text())
    except (OSError, ValueError):
        return False
    if raw.get("timm_model_ids"):
        return True
    for ref in (raw.get("auto_map") or {}).values():
        ref = ref[0] if isinstance(ref, (list, tuple)) else ref
        if not isinstance(ref, str) or "." not in ref:
            continue
        module = ref.split("--")[-1].rsplit(".", 1)[0]
        source = _checkpoint_file(checkpoint, module.replace(".", "/") + ".py")
        if source is not None and any(
                line.strip().startswith(("import timm", "from timm"))
                for line in source.read_text(errors="replace").splitlines()):
            return True
    return False


# ---- image transform ---------------------------------------------------------------------
def _pil_interpolation(name: str | None) -> int:
    from PIL import Image

    table = {"bicubic": Image.BICUBIC, "bilinear": Image.BILINEAR, "nearest": Image.NEAREST,
             "lanczos": Image.LANCZOS, "box": Image.BOX, "hamming": Image.HAMMING}
    key = (name or "bicubic").lower()
    if key not in table:
        raise VLAError(f"unsupported image interpolation {name!r}")
    return table[key]


def openvla_image_transform(processor_config: Mapping[str, Any], image_size: int | None = None,
                            dtype: torch.dtype | None = None
                            ) -> Callable[[np.ndarray], torch.Tensor]:
    """OpenVLA's ``PrismaticImageProcessor`` without timm/torchvision.

    For each vision backbone ``i`` (two for fused DINOv2+SigLIP): resize (``resize-naive``:
    to ``s x s``; ``resize-crop``: shorter side to ``s``, then centre crop; ``letterbox``:
    pad to square with the mean colour first), scale to [0, 1], normalise with
    ``means[i]`` / ``stds[i]``; the results are concatenated on the channel axis
    (3 channels per backbone), as the processor's ``torch.vstack``.

    Args:
        processor_config: the checkpoint's ``preprocessor_config.json`` (keys
            ``image_resize_strategy``, ``input_sizes``, ``interpolations``, ``means``,
            ``stds``).
        image_size: overrides every backbone's input size.
        dtype: cast ``pixel_values`` to the model's dtype (e.g. bfloat16).

    Returns:
        uint8 (B, H, W, 3) -> float (B, 3 * n_backbones, s, s).
    """
    from PIL import Image

    strategy = processor_config.get("image_resize_strategy", "letterbox")
    if strategy not in ("resize-naive", "resize-crop", "letterbox"):
        raise VLAError(f"image resize strategy {strategy!r} is not supported")
    means = [tuple(m) for m in processor_config.get("means") or [(0.5, 0.5, 0.5)]]
    stds = [tuple(s) for s in processor_config.get("stds") or [(0.5, 0.5, 0.5)]]
    sizes = [int(s[-1]) for s in processor_config.get("input_sizes") or [(3, 224, 224)]]
    interps = processor_config.get("interpolations") or ["bicubic"] * len(means)
    if image_size is not None:
        sizes = [int(image_size)] * len(sizes)
    if not (len(means) == len(stds) == len(sizes) == len(interps)):
        raise VLAError("preprocessor config: means, stds, input_sizes and interpolations "
                       "must have one entry per vision backbone")
    modes = [_pil_interpolation(i) for i in interps]
    # The processor overwrites its letterbox fill in its per-backbone loop: the last wins.
    fill = tuple(int(x * 255) for x in means[-1])
    norm = [(torch.tensor(m, dtype=torch.float32).view(3, 1, 1),
             torch.tensor(s, dtype=torch.float32).view(3, 1, 1)) for m, s in zip(means, stds)]

    def one_backbone(img: Image.Image, size: int, mode: int) -> Image.Image:
        if strategy == "resize-naive":
            return img.resize((size, size), mode)
        # torchvision Resize(int): shorter side -> size, longer side truncated.
        w, h = img.size
        if w <= h:
            new_w, new_h = size, int(size * h / w)
        else:
            new_w, new_h = int(size * w / h), size
        img = img.resize((new_w, new_h), mode)
        # torchvision center_crop: offsets rounded half-to-even, like Python's round().
        left, top = int(round((new_w - size) / 2.0)), int(round((new_h - size) / 2.0))
        return img.crop((left, top, left + size, top + size))

    def transform(images: np.ndarray) -> torch.Tensor:
        batch = []
        for arr in np.asarray(images):
            img = Image.fromarray(np.ascontiguousarray(arr)).convert("RGB")
            if strategy == "letterbox":
                # letterbox_pad_transform: int((max - w) / 2) on each side, mean-colour fill.
                (w, h), side = img.size, max(img.size)
                hp, vp = int((side - w) / 2), int((side - h) / 2)
                padded = Image.new("RGB", (w + 2 * hp, h + 2 * vp), fill)
                padded.paste(img, (hp, vp))
                img = padded
            chans = []
            for size, mode, (m, s) in zip(sizes, modes, norm):
                out = one_backbone(img, size, mode)
                x = torch.from_numpy(np.array(out, dtype=np.uint8)).permute(2, 0, 1).float()
                chans.append((x.div(255) - m) / s)  # to_tensor then Normalize, in float32
            batch.append(torch.cat(chans, dim=0))
        pixels = torch.stack(batch)
        return pixels.to(dtype) if dtype is not None else pixels

    return transform


def processor_config_from_model_config(config: Any) -> dict[str, Any]:
    """A ``preprocessor_config.json`` equivalent for checkpoints that ship none.

    OpenVLA configs name their timm featurisers (``timm_model_ids``, ``image_sizes``,
    ``image_resize_strategy``); MiniVLA configs carry ``image_mean`` / ``image_std`` and a
    ``vision_config.image_size`` (resized bilinearly, as :func:`load_minivla` does).
    """
    ids = getattr(config, "timm_model_ids", None)
    if ids:
        means, stds = [], []
        for tid in ids:
            family = next((k for k in _TIMM_NORMS if k in tid), "siglip")
            means.append(_TIMM_NORMS[family][0])
            stds.append(_TIMM_NORMS[family][1])
        sizes = list(getattr(config, "image_sizes", None) or [224] * len(ids))
        return {"image_resize_strategy": getattr(config, "image_resize_strategy", "letterbox"),
                "input_sizes": [(3, s, s) for s in sizes], "interpolations": ["bicubic"] * len(ids),
                "means": means, "stds": stds}
    vision = getattr(config, "vision_config", None)
    size = getattr(vision, "image_size", None) or 224
    return {"image_resize_strategy": "resize-naive", "input_sizes": [(3, size, size)],
            "interpolations": ["bilinear"],
            "means": [tuple(getattr(config, "image_mean", (0.5, 0.5, 0.5)))],
            "stds": [tuple(getattr(config, "image_std", (0.5, 0.5, 0.5)))]}


# ---- loading -----------------------------------------------------------------------------
def _one_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}"


def _checkpoint_file(checkpoint: str, name: str) -> Path | None:
    """``name`` inside a local folder or the hub cache of ``checkpoint``; None if absent."""
    local = Path(checkpoint).expanduser()
    if local.is_dir():
        path = local / name
        return path if path.is_file() else None
    try:
        from transformers.utils import cached_file

        found = cached_file(checkpoint, name, _raise_exceptions_for_missing_entries=False,
                            _raise_exceptions_for_connection_errors=False)
    except Exception:  # noqa: BLE001 — an absent optional file is not an error
        return None
    return Path(found) if found else None


def _looks_local(checkpoint: str) -> bool:
    # Hub ids are "org/name"; anything else path-like is a folder that must exist.
    return (checkpoint.startswith((".", "/", "~")) or Path(checkpoint).expanduser().exists()
            or checkpoint.count("/") != 1)


def _resolve_dtype(dtype: Any) -> torch.dtype | None:
    if dtype is None or isinstance(dtype, torch.dtype):
        return dtype
    name = str(dtype).removeprefix("torch.")
    value = getattr(torch, name, None)
    if not isinstance(value, torch.dtype):
        raise VLAError(f"unknown dtype {dtype!r} (use e.g. float32, bfloat16, float16)")
    return value


def is_llama2_tokenizer(tokenizer: Any) -> bool:
    """Whether ``tokenizer`` is Llama-2's (id 29871 is the bare ``▁`` of a 32000+ vocab)."""
    if len(tokenizer) < LLAMA2_VOCAB:
        return False
    try:
        return tokenizer.convert_ids_to_tokens(LLAMA2_SPACE_ID) == "▁"
    except (IndexError, KeyError, TypeError, ValueError):
        return False


def _model_class(config: Any, checkpoint: str, trust_remote_code: bool) -> type:
    auto_map = getattr(config, "auto_map", None) or {}
    ref = next((auto_map[k] for k in AUTO_MAP_KEYS if k in auto_map), None)
    if ref is None:
        raise VLAError(f"{checkpoint}: config.json has no auto_map model class "
                       f"({', '.join(AUTO_MAP_KEYS)}); not an OpenVLA-format remote-code "
                       "checkpoint")
    if not trust_remote_code:
        raise VLAError(f"{checkpoint}: OpenVLA-format checkpoints run their own code; pass "
                       "trust_remote_code=True")
    if isinstance(ref, (list, tuple)):
        ref = ref[0]
    # transformers 5 has no AutoModelForVision2Seq: resolve the auto_map entry directly
    # (works offline for local folders and for hub checkpoints already in the cache).
    from transformers.dynamic_module_utils import get_class_from_dynamic_module

    return get_class_from_dynamic_module(ref, checkpoint)


def _norm_stats(config: Any, checkpoint: str) -> dict:
    stats = dict(getattr(config, "norm_stats", None) or {})
    # Fine-tuned checkpoints (OpenVLA's finetune.py, RL4VLA) may ship them beside the config.
    extra = _checkpoint_file(checkpoint, "dataset_statistics.json")
    if extra is not None:
        stats.update(json.loads(extra.read_text()))
    return stats


def load_openvla(checkpoint: str, *, unnorm_key: str | None = None, device: str = "cpu",
                 dtype: Any = None, adapter: str | None = None,
                 attn_implementation: str = "eager", trust_remote_code: bool = True,
                 image_size: int | None = None) -> Any:
    """Load any OpenVLA-format checkpoint as an :class:`OpenVLAFormatVLA`.

    Args:
        checkpoint: a hub id (``openvla/openvla-7b``; must be in the local HF cache when
            offline) or a local folder with ``config.json`` (whose ``auto_map`` names the
            model class), the modeling file(s), weights and tokenizer files.
        unnorm_key: the ``norm_stats`` dataset whose statistics un-normalise actions
            (``bridge_orig`` ...); optional when there is exactly one.
        device: torch device for the model and its inputs.
        dtype: model dtype (``torch.bfloat16`` or its name); pixel values are cast to it.
        adapter: a PEFT LoRA adapter folder, applied with ``PeftModel.from_pretrained``
            (layer names then gain ``base_model.model.``; the backend unwraps them).
        attn_implementation: ``eager`` by default: under transformers 5 anything else makes
            the constructor read OpenVLA's ``_supports_sdpa`` property before
            ``language_model`` exists.
        trust_remote_code: must be true: the checkpoint's own class is the model.
        image_size: overrides the processor's input size.

    Returns:
        An :class:`~grounder.vla.token_backend.OpenVLAFormatVLA` named ``openvla``.

    Raises:
        VLAError: one line naming the fix, for a missing checkpoint / adapter, a checkpoint
            without ``norm_stats``, an unknown ``unnorm_key`` (the available ones listed), a
            checkpoint that is not OpenVLA-format, a missing or rejected timm, a
            torchvision that cannot import beside this torch, or a peft that cannot import.
    """
    checkpoint = str(checkpoint)
    if _looks_local(checkpoint) and not (Path(checkpoint).expanduser() / "config.json").is_file():
        raise VLAError(f"no OpenVLA checkpoint at {checkpoint} (config.json missing)")
    if adapter is not None and not (Path(adapter).expanduser() / "adapter_config.json").is_file():
        raise VLAError(f"no PEFT adapter at {adapter} (adapter_config.json missing)")
    torch_dtype = _resolve_dtype(dtype)
    if _looks_local(checkpoint):
        checkpoint = str(Path(checkpoint).expanduser().resolve())
    # Before anything imports torchvision (timm, or transformers' own lazy imports): a
    # torchvision built for another torch would otherwise end the process's import of it.
    ensure_torchvision_importable()
    peft_model = import_peft() if adapter is not None else None  # fail before the weights
    if _remote_code_needs_timm(checkpoint):
        check_timm()
    apply_transformers5_compat()

    from transformers import AutoConfig, AutoTokenizer

    from grounder.vla.token_backend import OpenVLAFormatVLA

    try:
        config = AutoConfig.from_pretrained(checkpoint, trust_remote_code=trust_remote_code)
    except Exception as err:  # noqa: BLE001 — hub/IO/remote-code errors, reported in one line
        raise VLAError(f"cannot load the config of {checkpoint}: {_one_line(err)}") from err
    norm_stats = _norm_stats(config, checkpoint)
    if not norm_stats:
        raise VLAError(f"{checkpoint}: no norm_stats in config.json or dataset_statistics.json; "
                       "put the fine-tuning run's dataset_statistics.json beside config.json")
    if unnorm_key is None and len(norm_stats) > 1:
        raise VLAError(f"{checkpoint} has several datasets in norm_stats; pass unnorm_key, one "
                       f"of {', '.join(sorted(norm_stats))}")
    if unnorm_key is not None and unnorm_key not in norm_stats:
        raise VLAError(f"unnorm_key {unnorm_key!r} not in norm_stats of {checkpoint}; choose "
                       f"one of {', '.join(sorted(norm_stats))}")

    try:
        cls = patch_remote_class(_model_class(config, checkpoint, trust_remote_code))
    except VLAError:
        raise
    except Exception as err:  # noqa: BLE001 — the remote code's own imports, in one line
        raise VLAError(f"cannot import the model class of {checkpoint}: "
                       f"{_one_line(err)}") from err
    kwargs: dict[str, Any] = {"config": config, "attn_implementation": attn_implementation}
    if torch_dtype is not None:
        # transformers 5 renamed torch_dtype to dtype
        kwargs["dtype" if transformers_major() >= 5 else "torch_dtype"] = torch_dtype
    try:
        model = cls.from_pretrained(checkpoint, **kwargs)
        # trust_remote_code here too: AutoTokenizer reads config.json's auto_map and would
        # otherwise prompt on stdin.
        tokenizer = AutoTokenizer.from_pretrained(checkpoint, trust_remote_code=trust_remote_code)
    except Exception as err:  # noqa: BLE001
        raise VLAError(f"cannot load {checkpoint}: {_one_line(err)}") from err
    if peft_model is not None:
        try:
            model = peft_model.from_pretrained(model, str(Path(adapter).expanduser()))
        except Exception as err:  # noqa: BLE001
            raise VLAError(f"cannot apply adapter {adapter}: {_one_line(err)}") from err

    proc_file = _checkpoint_file(checkpoint, "preprocessor_config.json")
    proc = (json.loads(proc_file.read_text()) if proc_file is not None
            else processor_config_from_model_config(config))
    transform = openvla_image_transform(proc, image_size, torch_dtype)
    text_vocab = config.text_config.vocab_size - int(getattr(config, "pad_to_multiple_of", 0) or 0)
    return OpenVLAFormatVLA(
        model, tokenizer, transform, norm_stats=norm_stats, unnorm_key=unnorm_key,
        vocab_size=text_vocab, n_bins=int(getattr(config, "n_action_bins", 256)),
        append_token_id=LLAMA2_SPACE_ID if is_llama2_tokenizer(tokenizer) else None,
        device=device, name="openvla", checkpoint=checkpoint,
    )


# At import, not only in load_openvla: transformers 5 imports torchvision (when installed)
# on its first model-class import, e.g. LlamaConfig for a MiniVLA or a tiny test model,
# and a torchvision built for another torch turns that into "Could not import module
# 'LlamaConfig'". Cheap (a find_spec, and the dlopen that importing torchvision does).
ensure_torchvision_importable()
