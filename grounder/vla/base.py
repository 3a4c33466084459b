"""The VLA protocol every backend implements, and the backend registry.

The grounder treats a VLA as a black box: images + commands in, actions out
(:meth:`VLA.act`). The analyses need more, so backends add capabilities:

- :class:`TokenActionVLA` (OpenVLA, MiniVLA): per-dimension action-token distributions
  for given observations and commands, with a shared teacher-forced prefix
  (:meth:`TokenActionVLA.action_distributions`) — exact divergences for ``aliasing``.
- :class:`ContinuousVLA` (pi0): action samples for caller-supplied noise
  (:meth:`ContinuousVLA.sample_actions`) — common random numbers for comparisons.
- :class:`WhiteBoxVLA`: stable layer names (``vision``, ``projector``, ``llm.layer.{i}``)
  mapped to torch modules, for ``probing``'s hooks.

Backends register by name (``minivla``, ``openvla``, ``pi0``, ``remote``) and are imported
lazily, so ``--vla remote`` never imports torch-heavy model code.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

ACTION_DIM = 7  # delta xyz, delta axis-angle, gripper


class VLAError(RuntimeError):
    """A backend cannot serve a request (bad input, missing checkpoint, dead server)."""


class UnknownBackendError(VLAError, ValueError):
    """A ``--vla`` name that no backend registered."""


def check_images(images: np.ndarray, expected_hw: tuple[int, int] | None = None) -> np.ndarray:
    """Validate a batch of RGB images: uint8 (B, H, W, 3); returns it as a numpy array.

    Raises:
        VLAError: on a wrong rank, channel count, dtype or (if given) size.
    """
    images = np.asarray(images)
    if images.ndim == 3:
        images = images[None]
    if images.ndim != 4 or images.shape[-1] != 3:
        raise VLAError(f"images must be (B, H, W, 3) RGB, got shape {tuple(images.shape)}")
    if images.dtype != np.uint8:
        raise VLAError(f"images must be uint8, got {images.dtype}")
    if expected_hw is not None and tuple(images.shape[1:3]) != tuple(expected_hw):
        raise VLAError(
            f"images must be {expected_hw[0]}x{expected_hw[1]}, got "
            f"{images.shape[1]}x{images.shape[2]}"
        )
    return images


def check_batch(images: np.ndarray, commands: Sequence[str]) -> list[str]:
    """Check that there is one command string per image; returns the commands as a list."""
    if isinstance(commands, str):
        commands = [commands]
    commands = list(commands)
    if len(commands) != len(images):
        raise VLAError(f"{len(images)} images but {len(commands)} commands")
    if not all(isinstance(c, str) for c in commands):
        raise VLAError("commands must be strings")
    return commands


class VLA(ABC):
    """A frozen vision-language-action policy.

    Attributes:
        name: registry name of the backend.
        action_dim: size of one action (7 for the suite's ``pd_ee_delta_pose``).
        chunk_size: actions returned per call (1 for OpenVLA-style, >1 for pi0 chunks).
        reads_states: whether :meth:`act` uses the suite's robot state
            (:func:`grounder.envs.proprio.robot_state`); the rollout engine passes
            ``states`` only to backends that read them.
    """

    name: str = "vla"
    action_dim: int = ACTION_DIM
    chunk_size: int = 1
    reads_states: bool = False

    @abstractmethod
    def act(
        self,
        images: np.ndarray,
        commands: Sequence[str],
        *,
        states: np.ndarray | None = None,
        temperature: float = 0.0,
        seed: int | None = None,
    ) -> np.ndarray:
        """Actions for a batch: ``images`` uint8 (B, H, W, 3), one command per image.

        Returns float32 (B, action_dim), or (B, chunk_size, action_dim) when
        ``chunk_size > 1``. ``temperature=0`` is greedy; ``seed`` makes sampling
        reproducible.
        """

    def describe(self) -> dict[str, Any]:
        """A JSON-ready description (backend, checkpoint, capabilities) for logs."""
        return {
            "name": self.name,
            "action_dim": self.action_dim,
            "chunk_size": self.chunk_size,
            "token_actions": isinstance(self, TokenActionVLA),
            "continuous": isinstance(self, ContinuousVLA),
            "white_box": isinstance(self, WhiteBoxVLA),
        }

    def close(self) -> None:  # noqa: B027 — optional hook, most backends hold nothing
        """Release resources (connections, processes)."""


class TokenActionVLA(VLA):
    """A VLA that emits each action dimension as a token over ``n_bins`` bins."""

    n_bins: int = 256

    @abstractmethod
    def action_distributions(
        self,
        images: np.ndarray,
        commands: Sequence[str],
        prefix_tokens: np.ndarray | None = None,
    ) -> np.ndarray:
        """Per-dimension action-token distributions, teacher-forced on a shared prefix.

        Row ``b``, dimension ``d`` is ``p(token_d | image_b, command_b, prefix_b[:d])``
        over the action bins, from one forward per row. ``prefix_tokens`` (B, action_dim)
        are action token ids (``tokens_to_bins`` / ``bins_to_tokens`` convert); by default
        each row's own greedy action is the prefix. Pass the
        same prefix to two commands to compare them exactly (the chain rule then gives
        the joint KL).

        Returns:
            float64 (B, action_dim, n_action_bins) probabilities.
        """

    @abstractmethod
    def bin_centers(self) -> np.ndarray:
        """Normalised action value of each bin (in [-1, 1]), shape (n_action_bins,)."""

    def bins_to_tokens(self, bins: np.ndarray) -> np.ndarray:
        """Prefix tokens (as :meth:`action_distributions` takes them) of bin indices;
        identity unless the backend's tokens are vocabulary ids."""
        return np.asarray(bins)

    def greedy_prefix(self, images: np.ndarray, commands: Sequence[str]) -> np.ndarray:
        """Each row's greedy action as prefix tokens (B, action_dim), ready for
        :meth:`action_distributions` (the shared prefix of exact comparisons).

        The default decodes dimension by dimension through :meth:`action_distributions`
        (``action_dim`` forwards; teacher forcing is causal, so tokens after ``d`` do not
        change dimension ``d``); backends with a cached decoder override it.
        """
        bins = np.zeros((len(images), self.action_dim), dtype=np.int64)
        for d in range(self.action_dim):
            probs = self.action_distributions(images, commands, self.bins_to_tokens(bins))
            bins[:, d] = probs[:, d].argmax(-1)
        return self.bins_to_tokens(bins)


class ContinuousVLA(VLA):
    """A VLA that generates continuous actions from noise (flow matching, diffusion)."""

    @abstractmethod
    def noise_shape(self, batch: int) -> tuple[int, ...]:
        """Shape of the noise tensor :meth:`sample_actions` takes for ``batch`` rows."""

    @abstractmethod
    def sample_actions(
        self,
        images: np.ndarray,
        commands: Sequence[str],
        noise: np.ndarray,
        *,
        states: np.ndarray | None = None,
    ) -> np.ndarray:
        """Actions generated from caller-supplied ``noise`` (common random numbers).

        Returns float32 (B, chunk_size, action_dim).
        """


class WhiteBoxVLA(VLA):
    """A VLA whose torch modules can be hooked under stable names."""

    @abstractmethod
    def layer_modules(self) -> dict[str, Any]:
        """``{stable_name: torch.nn.Module}``: ``vision``, ``projector``, ``llm.layer.{i}``."""

    @abstractmethod
    def prepare_inputs(self, images: np.ndarray, commands: Sequence[str]) -> dict[str, Any]:
        """Model inputs for one forward over the batch, plus ``positions``: a dict of
        index tensors naming the ``last_prompt`` position, the ``instruction`` token span
        mask and the ``patches`` span mask, for hook reductions."""

    @abstractmethod
    def forward_inputs(self, inputs: dict[str, Any]) -> Any:
        """Run the model on :meth:`prepare_inputs` output (no grad)."""


# ---- registry ----------------------------------------------------------------------------
_REGISTRY: dict[str, str | Callable[..., VLA]] = {
    # name -> "module:attr" (imported on first use) or a factory callable
    "minivla": "grounder.vla.minivla:load_minivla",
    "openvla": "grounder.vla.openvla:load_openvla",
    "pi0": "grounder.vla.pi0:load_pi0",
    "remote": "grounder.vla.remote:RemoteVLA",
}


def register_vla(name: str, factory: str | Callable[..., VLA]) -> None:
    """Register a backend factory (or a lazy ``"module:attr"`` path) under ``name``."""
    _REGISTRY[name] = factory


def available_backends() -> tuple[str, ...]:
    """Names accepted by :func:`make_vla` and ``--vla``."""
    return tuple(_REGISTRY)


def make_vla(name: str, **kwargs: Any) -> VLA:
    """Build the backend registered as ``name`` (``minivla``, ``openvla``, ``pi0``, ``remote``).

    Raises:
        UnknownBackendError: one line listing the registered backends.
    """
    if name not in _REGISTRY:
        raise UnknownBackendError(
            f"unknown VLA backend {name!r}; choose one of {', '.join(_REGISTRY)}"
        )
    factory = _REGISTRY[name]
    if isinstance(factory, str):
        module, attr = factory.split(":")
        factory = getattr(importlib.import_module(module), attr)
    return factory(**kwargs)


# Checkpoints used when ``--checkpoint`` is not given (minivla: its shipped weights).
DEFAULT_CHECKPOINTS: dict[str, str] = {"openvla": "openvla/openvla-7b"}


def load_vla(name: str, checkpoint: str | None = None, **kwargs: Any) -> VLA:
    """The frozen VLA named on a command line: ``--vla NAME --checkpoint X``.

    ``checkpoint``: a folder or hub name; None = the backend's default (the shipped
    weights for ``minivla``); ``tiny`` = a random-init tiny model of the backend's class;
    for ``remote`` the server address (``ws://host:port`` or ``host:port``; default
    ``127.0.0.1:8000``). Other keyword arguments go to the backend (e.g. ``device``).

    Raises:
        UnknownBackendError / VLAError: one line.
    """
    if name == "remote":
        address = checkpoint or "127.0.0.1:8000"
        if address.startswith(("ws://", "wss://")):
            return make_vla("remote", host=address, **kwargs)
        host, _, port = address.rpartition(":")
        if not port.isdigit():
            raise VLAError(f"bad VLA server address {address!r}; use host:port or ws://host:port")
        return make_vla("remote", host=host or "127.0.0.1", port=int(port), **kwargs)
    if checkpoint == "tiny":
        return make_vla(name, tiny=True, **kwargs)
    checkpoint = checkpoint or DEFAULT_CHECKPOINTS.get(name)
    return make_vla(name, **kwargs, **({} if checkpoint is None else {"checkpoint": checkpoint}))
