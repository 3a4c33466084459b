"""The embedded default VLA: MiniVLA, trained here by behaviour cloning and shipped.

``load_minivla()`` loads the shipped weights (``grounder/vla/minivla/weights``); pass
``checkpoint=`` for a retrained one (``python -m grounder.recipes.train_minivla``), a shipped
version by name (:data:`NAMED_CHECKPOINTS`: ``minivla-v1`` and ``minivla-v2`` reproduce the
tables measured on earlier weights) or ``tiny=True`` for a random-init model of the same
classes (tests).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from grounder.vla.base import VLAError

if TYPE_CHECKING:
    from grounder.vla.token_backend import OpenVLAFormatVLA

WEIGHTS_DIR = Path(__file__).parent / "weights"
WEIGHTS_V1_DIR = Path(__file__).parent / "weights_v1"
WEIGHTS_V2_DIR = Path(__file__).parent / "weights_v2"
# Shipped versions by name; the default (no checkpoint, or ``minivla``) is ``weights``,
# also named by its version (``minivla-v3``) so that a run pinned to it keeps its VLA when
# a later version ships. v1 acts on the place word only; v2 follows colour and place from
# the gripper but cannot pick from the table. Both stay loadable so their tables can be
# reproduced.
NAMED_CHECKPOINTS: dict[str, Path] = {"minivla": WEIGHTS_DIR, "minivla-v1": WEIGHTS_V1_DIR,
                                      "minivla-v2": WEIGHTS_V2_DIR, "minivla-v3": WEIGHTS_DIR}
# What an OpenVLA-format checkpoint folder must hold.
REQUIRED_FILES = ("config.json", "model.safetensors", "tokenizer.json")


def resolve_checkpoint(checkpoint: str | Path | None) -> Path:
    """A checkpoint name (:data:`NAMED_CHECKPOINTS`) or folder -> its folder.

    Raises:
        VLAError: one line naming what the folder lacks.
    """
    path = NAMED_CHECKPOINTS.get(str(checkpoint), None) if checkpoint is not None else None
    path = path or (Path(checkpoint) if checkpoint is not None else WEIGHTS_DIR)
    if not path.is_dir():
        raise VLAError(f"no VLA checkpoint at {checkpoint} (not a folder, nor a shipped "
                       f"MiniVLA: {', '.join(NAMED_CHECKPOINTS)}); train one with "
                       "python -m grounder.recipes.train_minivla")
    missing = [f for f in REQUIRED_FILES if not (path / f).is_file()]
    if missing:
        raise VLAError(f"{path} is not an OpenVLA-format checkpoint: {', '.join(missing)} "
                       "missing")
    return path


def build_tiny_minivla(seed: int = 0, image_size: int = 96, state_dim: int = 0):
    """A random-init MiniVLA and its tokenizer (no training data needed), for tests;
    ``state_dim`` > 0 makes one that reads robot states (statistics of random ones)."""
    import numpy as np
    import torch

    from grounder.vla.action_tokens import compute_norm_stats, compute_state_stats
    from grounder.vla.minivla.modeling import MiniVLAForActionPrediction, tiny_config
    from grounder.vla.minivla.tokenizer import train_tokenizer

    corpus = [f"put the carrot on the {c} board on the {p}" for c in
              ("red", "green", "blue", "yellow") for p in ("left", "middle", "right")]
    tokenizer = train_tokenizer(corpus * 4, vocab_size=300)
    rng = np.random.default_rng(seed)
    stats = {"vlg_suite": compute_norm_stats(rng.uniform(-1, 1, (256, 7)),
                                             np.array([True] * 6 + [False]))}
    if state_dim:
        stats["vlg_suite"]["proprio"] = compute_state_stats(rng.uniform(0, 0.3, (256, state_dim)))
    torch.manual_seed(seed)
    cfg = tiny_config(vocab_size=len(tokenizer), image_size=image_size, vision_dim=32,
                      vision_layers=1, llm_dim=32, llm_layers=2, heads=2,
                      bos_token_id=tokenizer.bos_token_id, eos_token_id=tokenizer.eos_token_id,
                      pad_token_id=tokenizer.pad_token_id, norm_stats=stats)
    cfg.state_dim = state_dim
    return MiniVLAForActionPrediction(cfg).eval(), tokenizer


def load_minivla(checkpoint: str | Path | None = None, *, tiny: bool = False,
                 unnorm_key: str | None = None, device: str = "cpu", seed: int = 0,
                 threads: int | None = None, tiny_state_dim: int = 0):
    """The MiniVLA backend (an :class:`~grounder.vla.token_backend.OpenVLAFormatVLA`);
    ``tiny_state_dim`` > 0 makes the tiny model one that reads robot states.

    Raises:
        VLAError: the checkpoint folder does not exist or lacks weights.
    """
    import torch
    from transformers import PreTrainedTokenizerFast

    from grounder.vla.minivla.modeling import MiniVLAForActionPrediction
    from grounder.vla.token_backend import OpenVLAFormatVLA, resize_normalize

    if threads:
        torch.set_num_threads(threads)
    if tiny:
        model, tokenizer = build_tiny_minivla(seed, state_dim=tiny_state_dim)
        checkpoint = "tiny-random"
        fingerprint = None
    else:
        path = resolve_checkpoint(checkpoint)
        model = MiniVLAForActionPrediction.from_pretrained(path)
        if not getattr(model.config, "norm_stats", None):
            raise VLAError(f"{path} is not an OpenVLA-format checkpoint: config.json has no "
                           "norm_stats (the action un-normalisation statistics)")
        tokenizer = PreTrainedTokenizerFast.from_pretrained(path)
        checkpoint = checkpoint_label(checkpoint, path)
        fingerprint = weights_sha256(path)
    cfg = model.config
    size = cfg.vision_config.image_size
    return OpenVLAFormatVLA(
        model, tokenizer, resize_normalize(size, cfg.image_mean, cfg.image_std),
        norm_stats=cfg.norm_stats, unnorm_key=unnorm_key, vocab_size=cfg.text_config.vocab_size,
        n_bins=cfg.n_action_bins, device=device, name="minivla", checkpoint=checkpoint,
        weights_fingerprint=fingerprint,
    )


def checkpoint_label(checkpoint: str | Path | None, path: Path) -> str:
    """How logs and result files name a checkpoint: a shipped one by its name (no
    machine's absolute path), any other folder as the user gave it."""
    if checkpoint is None:
        return "minivla"
    if str(checkpoint) in NAMED_CHECKPOINTS:
        return str(checkpoint)
    shipped = {p.resolve(): name for name, p in NAMED_CHECKPOINTS.items()}
    return shipped.get(path.resolve(), str(checkpoint))


def load_named_minivlas(pairs: str) -> Iterator[tuple[str, OpenVLAFormatVLA]]:
    """``NAME=CHECKPOINT,...`` (a bare ``CHECKPOINT`` names itself; a checkpoint is a
    shipped name or a folder) as ``[(name, vla), ...]``, each loaded when reached: the
    comparisons of several checkpoints in ``benchmarks/`` hold one in memory at a time."""
    for item in pairs.split(","):
        name, path = item.split("=", 1) if "=" in item else (item, item)
        yield name, load_minivla(path)


def weights_sha256(folder: str | Path) -> str:
    """First 16 hex digits of the sha256 over a checkpoint's ``*.safetensors`` files."""
    import hashlib

    digest = hashlib.sha256()
    for f in sorted(Path(folder).glob("*.safetensors")):
        digest.update(f.read_bytes())
    return digest.hexdigest()[:16]
