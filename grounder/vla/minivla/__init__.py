"""The embedded default VLA: MiniVLA, trained here by behaviour cloning and shipped.

``load_minivla()`` loads the shipped weights (``grounder/vla/minivla/weights``); pass
``checkpoint=`` for a retrained one (``python -m grounder.vla.train_minivla``) or
``tiny=True`` for a random-init model of the same classes (tests).
"""

from __future__ import annotations

from pathlib import Path

from grounder.vla.base import VLAError

WEIGHTS_DIR = Path(__file__).parent / "weights"


def build_tiny_minivla(seed: int = 0, image_size: int = 96):
    """A random-init MiniVLA and its tokenizer (no training data needed), for tests."""
    import numpy as np
    import torch

    from grounder.vla.action_tokens import compute_norm_stats
    from grounder.vla.minivla.modeling import MiniVLAForActionPrediction, tiny_config
    from grounder.vla.minivla.tokenizer import train_tokenizer

    corpus = [f"put the carrot on the {c} board on the {p}" for c in
              ("red", "green", "blue", "yellow") for p in ("left", "middle", "right")]
    tokenizer = train_tokenizer(corpus * 4, vocab_size=300)
    rng = np.random.default_rng(seed)
    stats = {"vlg_suite": compute_norm_stats(rng.uniform(-1, 1, (256, 7)),
                                             np.array([True] * 6 + [False]))}
    torch.manual_seed(seed)
    cfg = tiny_config(vocab_size=len(tokenizer), image_size=image_size, vision_dim=32,
                      vision_layers=1, llm_dim=32, llm_layers=2, heads=2,
                      bos_token_id=tokenizer.bos_token_id, eos_token_id=tokenizer.eos_token_id,
                      pad_token_id=tokenizer.pad_token_id, norm_stats=stats)
    return MiniVLAForActionPrediction(cfg).eval(), tokenizer


def load_minivla(checkpoint: str | Path | None = None, *, tiny: bool = False,
                 unnorm_key: str | None = None, device: str = "cpu", seed: int = 0,
                 threads: int | None = None):
    """The MiniVLA backend (an :class:`~grounder.vla.token_backend.OpenVLAFormatVLA`).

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
        model, tokenizer = build_tiny_minivla(seed)
        checkpoint = "tiny-random"
        fingerprint = None
    else:
        path = Path(checkpoint) if checkpoint is not None else WEIGHTS_DIR
        if not (path / "config.json").is_file():
            raise VLAError(f"no MiniVLA checkpoint at {path} (config.json missing); train one "
                           "with python -m grounder.vla.train_minivla")
        model = MiniVLAForActionPrediction.from_pretrained(path)
        tokenizer = PreTrainedTokenizerFast.from_pretrained(path)
        checkpoint = str(path)
        fingerprint = weights_sha256(path)
    cfg = model.config
    size = cfg.vision_config.image_size
    return OpenVLAFormatVLA(
        model, tokenizer, resize_normalize(size, cfg.image_mean, cfg.image_std),
        norm_stats=cfg.norm_stats, unnorm_key=unnorm_key, vocab_size=cfg.text_config.vocab_size,
        n_bins=cfg.n_action_bins, device=device, name="minivla", checkpoint=checkpoint,
        weights_fingerprint=fingerprint,
    )


def weights_sha256(folder: str | Path) -> str:
    """First 16 hex digits of the sha256 over a checkpoint's ``*.safetensors`` files."""
    import hashlib

    digest = hashlib.sha256()
    for f in sorted(Path(folder).glob("*.safetensors")):
        digest.update(f.read_bytes())
    return digest.hexdigest()[:16]
