"""Tiny but real torch VLA backends for testing the server without the real models.

Import this module (``--import tests/vla/tiny_backends.py`` on the server CLI) to
register ``test_token`` (a :class:`TokenActionVLA`) and ``test_continuous`` (a
:class:`ContinuousVLA`). Both are random-init networks over an 8x8-pooled image and
hashed command words, fully determined by ``seed`` — so a served copy and an in-process
copy built with the same seed give bit-identical outputs.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Sequence

import numpy as np
import torch
from torch.nn import functional as F

from grounder.vla.base import (
    ACTION_DIM,
    ContinuousVLA,
    TokenActionVLA,
    VLAError,
    check_batch,
    check_images,
    register_vla,
)

POOL = 8  # images are average-pooled to POOL x POOL
WORD_BUCKETS = 64
FEATURES = POOL * POOL * 3 + WORD_BUCKETS
HIDDEN = 64


def _params(seed: int, *shapes: tuple[int, ...]) -> list[torch.Tensor]:
    """Gaussian parameters (scaled by fan-in) from one seeded generator."""
    gen = torch.Generator().manual_seed(seed)
    return [torch.randn(*shape, generator=gen) / np.sqrt(shape[0]) for shape in shapes]


def _features(images: np.ndarray, commands: Sequence[str]) -> torch.Tensor:
    """(B, FEATURES): pooled pixels in [0, 1] plus a signed hashed bag of words."""
    x = torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0
    pixels = F.adaptive_avg_pool2d(x, POOL).flatten(1)
    words = torch.zeros(len(commands), WORD_BUCKETS)
    for row, command in enumerate(commands):
        for word in command.lower().split():
            # blake2b, not hash(): str hashes differ between processes (PYTHONHASHSEED)
            digest = hashlib.blake2b(word.encode(), digest_size=4).digest()
            words[row, digest[0] % WORD_BUCKETS] += 1.0 if digest[1] & 1 else -1.0
    return torch.cat([pixels, words], dim=1)


class TinyTokenVLA(TokenActionVLA):
    """Autoregressive action tokens: dim d's logits see the image, command and tokens < d."""

    name = "test_token"

    def __init__(self, seed: int = 0, n_bins: int = 256, delay: float = 0.0) -> None:
        self.n_bins = int(n_bins)
        self.delay = float(delay)  # seconds each act() sleeps: lets tests kill a server mid-call
        self.trunk, self.embed, self.heads = _params(
            seed, (FEATURES, HIDDEN), (self.n_bins, HIDDEN), (ACTION_DIM, HIDDEN, self.n_bins))
        self.embed = self.embed * np.sqrt(self.n_bins) / np.sqrt(HIDDEN)

    def _logits(self, h: torch.Tensor, prefix: torch.Tensor) -> torch.Tensor:
        """(B, D, n_bins) logits, dim d conditioned on the sum of prefix embeddings < d."""
        emb = self.embed[prefix]  # (B, D, H)
        before = torch.cumsum(emb, dim=1) - emb  # exclusive prefix sum
        ctx = torch.tanh(h[:, None] + before)
        return torch.einsum("bdh,dhk->bdk", ctx, self.heads) * 4.0

    @torch.no_grad()
    def act(self, images: np.ndarray, commands: Sequence[str], *,
            states: np.ndarray | None = None, temperature: float = 0.0,
            seed: int | None = None) -> np.ndarray:
        images = check_images(images)
        commands = check_batch(images, commands)
        if self.delay:
            time.sleep(self.delay)
        h = _features(images, commands) @ self.trunk
        gen = torch.Generator().manual_seed(seed if seed is not None else
                                            int(torch.randint(0, 2**31, ())))
        tokens = torch.zeros(len(images), ACTION_DIM, dtype=torch.long)
        for d in range(ACTION_DIM):
            logits = self._logits(h, tokens)[:, d]
            if temperature > 0:
                probs = torch.softmax(logits / temperature, dim=-1)
                tokens[:, d] = torch.multinomial(probs, 1, generator=gen)[:, 0]
            else:
                tokens[:, d] = logits.argmax(-1)
        return self.bin_centers()[tokens.numpy()].astype(np.float32)

    @torch.no_grad()
    def action_distributions(self, images: np.ndarray, commands: Sequence[str],
                             prefix_tokens: np.ndarray | None = None) -> np.ndarray:
        images = check_images(images)
        commands = check_batch(images, commands)
        if prefix_tokens is None:
            greedy = self.act(images, commands)
            prefix_tokens = np.abs(greedy[..., None] - self.bin_centers()).argmin(-1)
        prefix = np.asarray(prefix_tokens)
        if prefix.shape != (len(images), ACTION_DIM) or prefix.dtype.kind not in "iu":
            raise VLAError(f"prefix_tokens must be integer (B, {ACTION_DIM}), "
                           f"got {prefix.dtype} {prefix.shape}")
        if prefix.min(initial=0) < 0 or prefix.max(initial=0) >= self.n_bins:
            raise VLAError(f"prefix_tokens must be in [0, {self.n_bins})")
        h = _features(images, commands) @ self.trunk
        logits = self._logits(h, torch.from_numpy(prefix.astype(np.int64)))
        return torch.softmax(logits.double(), dim=-1).numpy()

    def bin_centers(self) -> np.ndarray:
        return np.linspace(-1.0, 1.0, self.n_bins)


class TinyContinuousVLA(ContinuousVLA):
    """Euler-integrated flow from caller noise to a (chunk, 7) action chunk."""

    name = "test_continuous"
    chunk_size = 4
    state_dim = 8
    steps = 10

    def __init__(self, seed: int = 0) -> None:
        flat = self.chunk_size * ACTION_DIM
        self.trunk, self.state_in, self.w_a, self.w_h = _params(
            seed, (FEATURES, HIDDEN), (self.state_dim, HIDDEN), (flat, flat), (HIDDEN, flat))

    def noise_shape(self, batch: int) -> tuple[int, ...]:
        return (batch, self.chunk_size, ACTION_DIM)

    @torch.no_grad()
    def sample_actions(self, images: np.ndarray, commands: Sequence[str], noise: np.ndarray,
                       *, states: np.ndarray | None = None) -> np.ndarray:
        images = check_images(images)
        commands = check_batch(images, commands)
        noise = np.asarray(noise)
        if noise.shape != self.noise_shape(len(images)):
            raise VLAError(f"noise must have shape {self.noise_shape(len(images))}, "
                           f"got {noise.shape}")
        h = _features(images, commands) @ self.trunk
        if states is not None:
            states = np.asarray(states, dtype=np.float32)
            if states.shape != (len(images), self.state_dim):
                raise VLAError(f"states must be (B, {self.state_dim}), got {states.shape}")
            h = h + torch.from_numpy(states) @ self.state_in
        a = torch.from_numpy(noise.astype(np.float32)).flatten(1)
        cond = torch.tanh(h) @ self.w_h
        for _ in range(self.steps):
            a = a + (torch.tanh(a @ self.w_a + cond) - a) / self.steps
        return a.reshape(noise.shape).numpy().astype(np.float32)

    def act(self, images: np.ndarray, commands: Sequence[str], *,
            states: np.ndarray | None = None, temperature: float = 0.0,
            seed: int | None = None) -> np.ndarray:
        images = check_images(images)
        noise = np.random.default_rng(seed).standard_normal(self.noise_shape(len(images)))
        return self.sample_actions(images, commands, noise.astype(np.float32), states=states)


register_vla("test_token", TinyTokenVLA)
register_vla("test_continuous", TinyContinuousVLA)
