"""Forward hooks on a white-box VLA's stable layer names, reduced to chosen positions.

One forward per batch captures every requested layer; each hook keeps only

- ``last_prompt``: the hidden state at the last prompt position (the one whose logits
  predict the first action token),
- ``instruction``: the mean over the command's own tokens,
- ``patches``: the mean over the visual patch tokens,

so memory per example is O(layers x d), never O(layers x sequence x d)::

    from probing.hooks import LayerCapture
    with LayerCapture(vla, ["projector", "llm.layer.3"]) as cap:
        feats = cap.capture(images, commands)      # {(layer, position): (B, d) float32}

Layers are addressed as nnsight / baukit address them: by the stable short names above, or
by any path of the model's own ``named_modules()`` (``language_model.model.layers.3.mlp``,
``vision_backbone.featurizer.blocks.5``), so a user with a real OpenVLA or pi0 can hook any
submodule. ``vision`` and ``projector`` (and every submodule of theirs) see only the image
(their outputs are patch sequences), so they are reduced to the patch mean whatever
position is asked for; they are the image-feature baseline.

:func:`edit_outputs` replaces layer outputs for the duration of a ``with`` block (the
removable edit hook that activation patching and concept erasure use); on exit the model
computes exactly what it computed before. :class:`EditedVLA` keeps such an edit active on
every call of a VLA, so a rollout (:func:`grounder.rollout.run_episode`) runs closed loop
with it. :class:`FeatureWriter` streams features to ``.npz`` shards plus a
metadata CSV; :func:`load_features` reads them back as a pandas DataFrame (the metadata)
and arrays, as :func:`features_frame` gives them for features in memory.
:func:`random_init_like` builds the same architecture with random weights (the
random-init-model baseline).
"""

from __future__ import annotations

import copy
import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from grounder.names import expand_names
from grounder.vla.base import VLAError, WhiteBoxVLA
from grounder.vla.openvla import layer_output_tensor

POSITIONS: tuple[str, ...] = ("last_prompt", "instruction", "patches")
IMAGE_ONLY_LAYERS: tuple[str, ...] = ("vision", "projector")
Key = tuple[str, str]  # (layer, position)


class LayerError(VLAError, ValueError):
    """A layer or position name that the backend does not have."""


class _StopForward(Exception):
    """Raised by the last hook to fire: the rest of the forward (later layers, the LM
    head's (B, T, vocab) logits) is not needed for probing."""


def layer_sort_key(name: str) -> tuple[int, int, str]:
    """Forward order of stable names: vision, projector, llm.layer.0.., then the rest."""
    m = re.fullmatch(r"llm\.layer\.(\d+)", name)
    if name in IMAGE_ONLY_LAYERS:
        return (0, IMAGE_ONLY_LAYERS.index(name), name)
    if m:
        return (1, int(m.group(1)), name)
    return (2, 0, name)


def default_layers(vla: WhiteBoxVLA) -> list[str]:
    """``vision``, ``projector`` and every ``llm.layer.{i}`` of the backend, in order.

    Other names (pi0's ``expert.layer.{i}``) are left out: the VLM-prefix forward that
    :meth:`WhiteBoxVLA.forward_inputs` runs never reaches them.
    """
    names = [n for n in vla.layer_modules() if n in IMAGE_ONLY_LAYERS or n.startswith("llm.")]
    return sorted(names, key=layer_sort_key)


def model_roots(vla: WhiteBoxVLA) -> list[Any]:
    """The torch modules whose ``named_modules()`` paths name layers: the backend's
    ``model`` (as loaded, e.g. PEFT-wrapped) and, if different, the unwrapped core."""
    roots: list[Any] = []
    for attr in ("model", "_core"):
        mod = getattr(vla, attr, None)
        if isinstance(mod, torch.nn.Module) and all(mod is not r for r in roots):
            roots.append(mod)
    return roots


def module_path(vla: WhiteBoxVLA, name: str) -> Any | None:
    """The module at ``named_modules()`` path ``name`` of the model, or None."""
    for root in model_roots(vla):
        try:
            return root.get_submodule(name)
        except AttributeError:
            continue
    return None


def _example_path(vla: WhiteBoxVLA) -> str:
    """One real ``named_modules()`` path of the model, for error messages: the first LLM
    layer's MLP (or the layer itself) where there is one."""
    first = vla.layer_modules().get("llm.layer.0")
    for root in model_roots(vla):
        for path, module in root.named_modules():
            if module is first:
                return f"{path}.mlp" if hasattr(module, "mlp") else path
        names = [p for p, _ in root.named_modules() if p]
        if names:
            return names[len(names) // 2]
    return "language_model.model.layers.0"


def unknown_layer(vla: WhiteBoxVLA, name: str) -> LayerError:
    """The one-line error for a layer name that is neither short nor a module path."""
    return LayerError(f"unknown layer {name!r}; available: {_summarise(vla.layer_modules())}, "
                      f"or any named_modules() path of the model (e.g. "
                      f"{_example_path(vla)!r})")


def resolve_module(vla: WhiteBoxVLA, name: str) -> Any:
    """The torch module of a short name (``llm.layer.3``) or a ``named_modules()`` path.

    Raises:
        LayerError: one line listing the short names (and that any path works).
    """
    mods = vla.layer_modules()
    if name in mods:
        return mods[name]
    mod = module_path(vla, name) if name else None
    if mod is None:
        raise unknown_layer(vla, name)
    return mod


def is_image_only(vla: WhiteBoxVLA, name: str) -> bool:
    """Whether the module ``name`` sees only the image (``vision``, ``projector`` or a
    submodule of theirs): its output is a patch sequence, not the prompt's."""
    if name in IMAGE_ONLY_LAYERS:
        return True
    mods = vla.layer_modules()
    target = resolve_module(vla, name)
    return any(target is m for n in IMAGE_ONLY_LAYERS if n in mods
               for m in mods[n].modules())


def resolve_layers(vla: WhiteBoxVLA, spec: str | Sequence[str] | None) -> list[str]:
    """Parse ``--layers``: ``all`` (default), or comma-separated stable names or
    ``named_modules()`` paths; ``llm`` expands to every ``llm.layer.{i}``.

    Raises:
        LayerError: one line naming the unknown layer and the available ones.
    """
    available = vla.layer_modules()
    if spec is None or spec == "all" or spec == ["all"]:
        return default_layers(vla)

    def members(name: str) -> list[str]:
        names = [n for n in default_layers(vla) if n.startswith("llm.")] if name == "llm" \
            else [name]
        for n in names:
            if n not in available:
                resolve_module(vla, n)  # a module path, or the one-line error
        return names

    out = expand_names(spec, members)
    if not out:
        raise LayerError(f"no layer given; available: {_summarise(available)}")
    return sorted(out, key=layer_sort_key)


def _summarise(names: Iterable[str]) -> str:
    """``vision, projector, llm.layer.0..31`` instead of 34 names."""
    names = sorted(names, key=layer_sort_key)
    groups: dict[str, list[int]] = {}
    plain: list[str] = []
    for n in names:
        m = re.fullmatch(r"(.+\.layer)\.(\d+)", n)
        if m:
            groups.setdefault(m.group(1), []).append(int(m.group(2)))
        else:
            plain.append(n)
    plain += [f"{g}.{min(ix)}..{max(ix)}" for g, ix in groups.items()]
    return ", ".join(plain)


def resolve_positions(spec: str | Sequence[str] | None) -> list[str]:
    """Parse ``--position``: one of :data:`POSITIONS`, a comma list, or ``all``."""
    if spec is None or spec == "all":
        return list(POSITIONS)
    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec)]
    bad = [s for s in items if s not in POSITIONS]
    if bad or not items:
        raise LayerError(f"unknown position {bad[0] if bad else ''!r}; choose from "
                         f"{', '.join(POSITIONS)} or all")
    return list(dict.fromkeys(items))


def _reduce(h: torch.Tensor, positions: dict[str, torch.Tensor], wanted: Sequence[str],
            image_only: bool) -> dict[str, torch.Tensor]:
    """Reduce a (B, T, d) layer output to {position: (B, d) float32 on CPU}."""
    h = h.detach()
    if h.ndim == 2:  # a pooled (B, d) output: nothing to choose
        return {p: h.float().cpu() for p in wanted}
    if image_only:
        # vision / projector outputs hold only the patches: every position is the patch mean
        mean = h.float().mean(dim=1).cpu()
        return {p: mean for p in wanted}
    out: dict[str, torch.Tensor] = {}
    dev = h.device
    for p in wanted:
        if p == "last_prompt":
            idx = positions["last_prompt"].to(dev).long()
            out[p] = h[torch.arange(h.shape[0], device=dev), idx].float().cpu()
        else:
            mask = positions[p].to(dev)
            if mask.shape[1] != h.shape[1]:
                raise VLAError(f"{p} mask covers {mask.shape[1]} positions but the layer "
                               f"output has {h.shape[1]} (a module outside the prompt's "
                               "sequence: hook its parent layer instead)")
            m = mask.to(h.dtype)[..., None]
            # an empty span (e.g. an empty command) gives zeros, not NaN
            out[p] = ((h * m).sum(1) / m.sum(1).clamp_min(1)).float().cpu()
    return out


def _lean_forward(vla: WhiteBoxVLA, inputs: dict[str, Any]) -> None:
    """Run the forward the hooks listen to, without whole-sequence hidden states.

    ``OpenVLAFormatVLA.forward_inputs`` asks for ``output_hidden_states`` (a layers x
    sequence x d tuple): for probing the hooks already keep what is needed, so call the
    OpenVLA-format model's own forward without it. Other backends use their
    ``forward_inputs``.
    """
    from grounder.vla.token_backend import OpenVLAFormatVLA

    if isinstance(vla, OpenVLAFormatVLA):
        with torch.no_grad():
            vla.model(input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"],
                      pixel_values=inputs["pixel_values"])
    else:
        vla.forward_inputs(inputs)


class LayerCapture:
    """A context manager that hooks named layers and returns their reduced outputs.

    Args:
        vla: a :class:`WhiteBoxVLA` backend (MiniVLA, OpenVLA, pi0).
        layers: stable layer names (default: :func:`default_layers`).
        positions: reductions to keep, from :data:`POSITIONS`.
        stop_early: stop the forward once every hooked layer has fired.
    """

    def __init__(self, vla: WhiteBoxVLA, layers: Sequence[str] | None = None,
                 positions: Sequence[str] = POSITIONS, stop_early: bool = True) -> None:
        if not isinstance(vla, WhiteBoxVLA):
            raise VLAError(f"backend {getattr(vla, 'name', type(vla).__name__)!r} is not "
                           "white-box (no layer_modules); probing needs its hidden states")
        self.vla = vla
        self.layers = resolve_layers(vla, list(layers) if layers is not None else None)
        self.positions = resolve_positions(list(positions))
        self.stop_early = stop_early
        self._handles: list[Any] = []
        self._positions_now: dict[str, torch.Tensor] | None = None
        self._captured: dict[str, dict[str, torch.Tensor]] = {}

    def _hook(self, name: str):
        image_only = is_image_only(self.vla, name)

        def hook(module: Any, args: Any, output: Any) -> None:
            if self._positions_now is None:  # a forward outside capture(): ignore it
                return
            if name in self._captured:  # modules reused within one forward: keep the first
                return
            h = layer_output_tensor(output)
            self._captured[name] = _reduce(h, self._positions_now, self.positions, image_only)
            if self.stop_early and len(self._captured) == len(self.layers):
                raise _StopForward

        return hook

    def __enter__(self) -> LayerCapture:
        for name in self.layers:
            module = resolve_module(self.vla, name)
            self._handles.append(module.register_forward_hook(self._hook(name)))
        return self

    def __exit__(self, *exc: Any) -> None:
        for h in self._handles:
            h.remove()
        self._handles.clear()

    def capture(self, images: np.ndarray, commands: Sequence[str]) -> dict[Key, np.ndarray]:
        """One forward over the batch; returns ``{(layer, position): float32 (B, d)}``.

        Raises:
            VLAError: a hooked layer did not run in the forward.
        """
        if not self._handles:
            raise VLAError("LayerCapture.capture() must run inside `with LayerCapture(...)`")
        # prepare_inputs may itself run the vision tower (to count patches): hooks stay
        # silent until the positions of this batch are set.
        inputs = self.vla.prepare_inputs(images, commands)
        self._captured = {}
        self._positions_now = inputs["positions"]
        try:
            _lean_forward(self.vla, inputs)
        except _StopForward:
            pass
        finally:
            self._positions_now = None
        missing = [n for n in self.layers if n not in self._captured]
        if missing:
            raise VLAError(f"layers {', '.join(missing)} did not run in the forward")
        return {(n, p): self._captured[n][p].numpy() for n in self.layers
                for p in self.positions}


def _with_hidden(output: Any, hidden: torch.Tensor) -> Any:
    """A layer's forward output with its hidden-state tensor replaced (the same structure
    :func:`layer_output_tensor` reads: a tensor, a tuple led by one, or a ModelOutput)."""
    if isinstance(output, torch.Tensor):
        return hidden
    if isinstance(output, (tuple, list)) and output and isinstance(output[0], torch.Tensor):
        return type(output)((hidden, *output[1:]))
    if isinstance(getattr(output, "last_hidden_state", None), torch.Tensor):
        output["last_hidden_state"] = hidden  # the module's fresh return value: ours to edit
        return output
    raise TypeError(f"no hidden-state tensor in a layer output of type {type(output).__name__}")


Edit = Callable[[torch.Tensor], torch.Tensor]
"""``edit(hidden) -> new hidden``: one layer's output (B, T, d) in, its replacement out."""


@contextmanager
def edit_outputs(vla: WhiteBoxVLA, edits: dict[str, Edit]) -> Iterator[None]:
    """Replace layer outputs inside a ``with`` block (activation patching, steering).

    ``edits`` maps a short name or ``named_modules()`` path to a function of the layer's
    hidden states (B, T, d) returning the tensor the rest of the forward should see; it
    must return a new tensor, not edit its input in place (the input may be the tensor
    the layer's residual stream keeps). Every forward inside the block is edited. On exit,
    also after an exception, the hooks are removed and nothing else was touched (no
    parameter, no buffer), so the model computes bit for bit what it did before.

    Raises:
        LayerError: an unknown name (before any hook is registered).
    """
    modules = [(resolve_module(vla, name), fn) for name, fn in edits.items()]
    handles = []

    def make_hook(fn: Edit) -> Callable[..., Any]:
        def hook(module: Any, args: Any, output: Any) -> Any:
            return _with_hidden(output, fn(layer_output_tensor(output)))

        return hook

    try:
        for module, fn in modules:
            handles.append(module.register_forward_hook(make_hook(fn)))
        yield
    finally:
        for h in handles:
            h.remove()


def is_decode_step(hidden: torch.Tensor) -> bool:
    """Whether a layer output belongs to a KV-cached decode step (one new token per row),
    not to the forward over the whole prompt. Edits placed at prompt positions apply to the
    prompt's forward only: its edited states reach every later token through the cache, as
    they would if each step recomputed the whole sequence."""
    return hidden.ndim == 3 and hidden.shape[1] == 1


EditsFor = Callable[[np.ndarray, list[str]], dict[str, Edit]]
"""``edits_for(images, commands) -> {layer: edit}``: the edits of one VLA call's batch."""


class EditedVLA:
    """A VLA whose calls (``act``, ``action_distributions``, ``greedy_prefix``) all run
    inside :func:`edit_outputs`, with the edits ``edits_for`` builds for each batch.

    Every other attribute is the wrapped VLA's; ``describe()`` adds ``edit`` (so rollout
    caches keyed on the description never mix edited and unedited runs). The wrapped model
    is untouched between calls: outside them it computes what it computed before.

    Args:
        vla: a :class:`WhiteBoxVLA`.
        edits_for: builds the edits of one batch (may run forwards of its own, e.g. to
            capture another command's states to patch in).
        label: what the edit is, for ``describe()``.
    """

    def __init__(self, vla: WhiteBoxVLA, edits_for: EditsFor, label: str) -> None:
        self.vla = vla
        self.edits_for = edits_for
        self.label = label

    def _edited(self, method: str, images: np.ndarray, commands: Sequence[str],
                *args: Any, **kwargs: Any) -> Any:
        edits = self.edits_for(images, list(commands))
        with edit_outputs(self.vla, edits):
            return getattr(self.vla, method)(images, commands, *args, **kwargs)

    def act(self, images: np.ndarray, commands: Sequence[str], **kwargs: Any) -> np.ndarray:
        """The wrapped VLA's ``act`` with the edits active."""
        return self._edited("act", images, commands, **kwargs)

    def action_distributions(self, images: np.ndarray, commands: Sequence[str],
                             prefix_tokens: np.ndarray | None = None) -> np.ndarray:
        """The wrapped VLA's exact action distributions with the edits active."""
        return self._edited("action_distributions", images, commands, prefix_tokens)

    def greedy_prefix(self, images: np.ndarray, commands: Sequence[str]) -> np.ndarray:
        """The wrapped VLA's greedy action tokens with the edits active."""
        return self._edited("greedy_prefix", images, commands)

    def describe(self) -> dict[str, Any]:
        """The wrapped VLA's description plus ``edit``."""
        return {**self.vla.describe(), "edit": self.label}

    def __getattr__(self, name: str) -> Any:
        if name == "vla":  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.vla, name)


def feature_key(layer: str, position: str) -> str:
    """The ``.npz`` array name of one (layer, position)."""
    return f"{layer}|{position}"


class FeaturesFolderError(ValueError):
    """A features folder whose ``meta.csv`` and shards do not describe one run."""


class FeatureWriter:
    """Streams captured features to ``.npz`` shards and their metadata to a CSV.

    Features are buffered for at most ``shard_size`` examples, then written as
    ``shard_{k:05d}.npz`` (one array per ``layer|position``); ``meta.csv`` gets one row
    per example with its shard and row. Use as a context manager (flushes on exit).

    A run into a folder that holds an earlier run's features **replaces** them: the
    earlier ``meta.csv`` and ``shard_*.npz`` are deleted before the first shard is written
    (other files are left alone). Appending to ``meta.csv`` while numbering shards from 0
    again would pair the new shards with the old rows.
    """

    def __init__(self, folder: str | Path, shard_size: int = 256) -> None:
        self.folder = Path(folder)
        self.shard_size = int(shard_size)
        self._feats: dict[str, list[np.ndarray]] = {}
        self._meta: list[dict[str, Any]] = []
        self._n_buffered = 0
        self._shard = 0
        self._started = False

    def __enter__(self) -> FeatureWriter:
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        self.flush()
        if not self._started and exc_type is None:
            self._start()  # a run that wrote nothing still replaces the earlier one

    def _start(self) -> None:
        """Delete an earlier run's ``meta.csv`` and shards (see the class docstring)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / "meta.csv").unlink(missing_ok=True)
        for shard in self.folder.glob("shard_*.npz"):
            shard.unlink()
        self._started = True

    def add(self, feats: dict[Key, np.ndarray], meta: Sequence[dict[str, Any]]) -> None:
        """Append one batch: ``feats`` from :meth:`LayerCapture.capture`, one meta row each."""
        n = len(meta)
        for (layer, pos), arr in feats.items():
            if len(arr) != n:
                raise ValueError(f"{layer}|{pos}: {len(arr)} rows for {n} metadata rows")
            self._feats.setdefault(feature_key(layer, pos), []).append(arr)
        for i, row in enumerate(meta):
            self._meta.append({**row, "shard": self._shard, "row": self._n_buffered + i})
        self._n_buffered += n
        if self._n_buffered >= self.shard_size:
            self.flush()

    def flush(self) -> None:
        """Write the buffered shard (if any) and its metadata rows."""
        if not self._n_buffered:
            return
        import pandas as pd

        first = not self._started
        if first:
            self._start()
        np.savez(self.folder / f"shard_{self._shard:05d}.npz",
                 **{k: np.concatenate(v) for k, v in self._feats.items()})
        pd.DataFrame(self._meta).to_csv(self.folder / "meta.csv", mode="w" if first else "a",
                                        index=False, header=first)
        self._feats, self._meta, self._n_buffered = {}, [], 0
        self._shard += 1


def load_features(folder: str | Path) -> tuple[Any, dict[str, np.ndarray]]:
    """Read a :class:`FeatureWriter` folder: ``(meta DataFrame, {"layer|position": (N, d)})``
    with rows in the order they were written.

    Raises:
        FeaturesFolderError: ``meta.csv`` and the shards disagree (a folder written by
            two runs of an older writer, or a shard missing): one line.
    """
    import pandas as pd

    folder = Path(folder)
    if not (folder / "meta.csv").is_file():
        raise FeaturesFolderError(f"no meta.csv in {folder}")
    meta = pd.read_csv(folder / "meta.csv")
    if "shard" not in meta or "row" not in meta:
        raise FeaturesFolderError(f"{folder}/meta.csv has no shard/row columns")
    parts: dict[str, list[np.ndarray]] = {}
    shards = pd.to_numeric(meta["shard"], errors="coerce")
    if shards.isna().any():  # a second header row appended mid-file
        raise FeaturesFolderError(f"{folder}/meta.csv mixes runs (a header row inside it); "
                                  "rerun into an empty folder")
    for shard in sorted(shards.unique()):
        path = folder / f"shard_{int(shard):05d}.npz"
        if not path.is_file():
            raise FeaturesFolderError(f"{path.name} is listed in meta.csv but missing")
        rows = pd.to_numeric(meta.loc[shards == shard, "row"]).to_numpy()
        with np.load(path) as z:
            for k in z.files:
                if len(z[k]) != len(rows) or not np.array_equal(rows, np.arange(len(rows))):
                    raise FeaturesFolderError(
                        f"{path.name} holds {len(z[k])} rows but meta.csv lists {len(rows)} "
                        "for it: the folder mixes runs; rerun into an empty folder")
                parts.setdefault(k, []).append(z[k])
    return meta, {k: np.concatenate(v) for k, v in parts.items()}


def features_frame(feats: dict[Key, np.ndarray], meta: Sequence[dict[str, Any]] | None = None
                   ) -> tuple[Any, dict[str, np.ndarray]]:
    """Features in memory (from :func:`extract_features` or :meth:`LayerCapture.capture`) in
    the form :func:`load_features` returns: ``(meta DataFrame, {"layer|position": (N, d)})``.

    ``meta`` has one row per example (default: its ``index``).
    """
    import pandas as pd

    n = {len(v) for v in feats.values()}
    if len(n) > 1:
        raise ValueError(f"feature arrays have different row counts: {sorted(n)}")
    rows = n.pop() if n else 0
    meta = list(meta) if meta is not None else [{"index": i} for i in range(rows)]
    if len(meta) != rows:
        raise ValueError(f"{len(meta)} metadata rows for {rows} feature rows")
    return pd.DataFrame(meta), {feature_key(*k): np.asarray(v) for k, v in feats.items()}


def _glibc_trim() -> Any:
    """``malloc_trim`` of glibc, or None (musl, macOS, Windows)."""
    import ctypes
    import ctypes.util

    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


_MALLOC_TRIM = _glibc_trim()


def release_freed_memory() -> None:
    """Give the heap pages freed by the last forward back to the OS (glibc only).

    Why: glibc keeps freed activation buffers in its heap, so the first pass over new
    inputs grows RSS by 150-250 MB that never comes back (measured at batch 1:
    peak 1.29x model + features without, 1.05x with; ``benchmarks/probing_memory.py``).
    """
    if _MALLOC_TRIM is not None:
        _MALLOC_TRIM(0)


def extract_features(vla: WhiteBoxVLA, images: np.ndarray, commands: Sequence[str], *,
                     layers: Sequence[str] | None = None,
                     positions: Sequence[str] = POSITIONS, batch_size: int = 16,
                     writer: FeatureWriter | None = None,
                     meta: Sequence[dict[str, Any]] | None = None,
                     progress: Any = None) -> dict[Key, np.ndarray]:
    """Features of every (layer, position) for each (image, command) row.

    One forward per batch of ``batch_size`` rows; with a ``writer`` each batch is also
    streamed to disk with its ``meta`` rows. ``progress`` is a tqdm bar (updated per row).

    Returns:
        ``{(layer, position): float32 (N, d)}``.
    """
    commands = list(commands)
    if len(commands) != len(images):
        raise VLAError(f"{len(images)} images but {len(commands)} commands")
    chunks: dict[Key, list[np.ndarray]] = {}
    with LayerCapture(vla, layers, positions) as cap:
        for i in range(0, len(commands), batch_size):
            feats = cap.capture(images[i:i + batch_size], commands[i:i + batch_size])
            for k, v in feats.items():
                chunks.setdefault(k, []).append(v)
            if writer is not None:
                rows = list(meta[i:i + batch_size]) if meta is not None else [
                    {"index": j} for j in range(i, min(i + batch_size, len(commands)))]
                writer.add(feats, rows)
            if progress is not None:
                progress.update(len(feats[next(iter(feats))]))
            release_freed_memory()
    return {k: np.concatenate(v) for k, v in chunks.items()}


def random_init_like(vla: WhiteBoxVLA, seed: int = 7919) -> WhiteBoxVLA:
    """The same backend and architecture (the probed model's own config) with random weights.

    The random-init-model baseline: what a linear probe decodes from an untrained network
    of the same shape (Hewitt & Liang; Voita & Titov) is not knowledge of the model.
    Supported: OpenVLA-format backends (MiniVLA, OpenVLA) and pi0.

    Raises:
        VLAError: for other backends.
    """
    from grounder.vla.token_backend import OpenVLAFormatVLA

    torch.manual_seed(seed)
    if isinstance(vla, OpenVLAFormatVLA):
        core = vla._core  # under PEFT, the wrapped OpenVLA-layout module
        model = type(core)(core.config)
        dtype = next(core.parameters()).dtype
        clone = copy.copy(vla)  # shallow: tokenizer, transform and norm stats are shared
        clone.model = model.to(vla.device, dtype).eval()
        clone._core = clone.model
        clone.checkpoint = f"random-init({vla.checkpoint})"
        return clone
    try:
        from grounder.vla.pi0 import PI0VLA
    except ImportError:  # pragma: no cover — pi0 needs transformers >= 5
        PI0VLA = None  # noqa: N806
    if PI0VLA is not None and isinstance(vla, PI0VLA):
        p = next(vla.model.parameters())
        model = type(vla.model)(vla.model.config).to(p.device, p.dtype)
        return PI0VLA(model, vla.tokenizer, action_dim=vla.action_dim,
                      max_prompt_tokens=vla.max_prompt_tokens,
                      checkpoint=f"random-init({vla.checkpoint})")
    raise VLAError(f"no random-init baseline for backend {vla.name!r} "
                   "(supported: OpenVLA-format, pi0)")
