"""A VLA served over a websocket: the client half of ``python -m grounder.vla.serve``.

    vla = make_vla("remote", host="127.0.0.1", port=8000)   # or RemoteVLA(...)
    vla.act(images, commands)                                # same contract as in-process
    isinstance(vla, TokenActionVLA)                          # mirrors the served backend

The client reads the server's metadata on connect and becomes a
:class:`RemoteTokenActionVLA`, :class:`RemoteContinuousVLA` (or both), so analyses that
need ``action_distributions`` / ``sample_actions`` work unchanged against a remote model.
It also talks to an openpi policy server (``openpi=True``, or detected from metadata
that lacks our ``server`` field): only ``infer`` exists there, so :meth:`RemoteVLA.act`
becomes one ``infer`` per row with configurable observation keys.

Wire format (shared with openpi's ``openpi-client``): binary websocket frames, each a
msgpack document; numpy arrays and scalars are maps ``{b"__ndarray__": True, b"data":
<raw bytes>, b"dtype": dtype.str, b"shape": [...]}`` / ``{b"__npgeneric__": True,
b"data": item, b"dtype": dtype.str}``. The server sends a metadata map first; every
request then gets exactly one reply. See :mod:`grounder.vla.serve` for the methods.

Failure policy: every call has a deadline (``timeout``); a dropped connection is
re-dialled once (all calls are pure queries, so repeating one is safe); a dead, hung or
erroring server raises :class:`~grounder.vla.base.VLAError` naming the address — never
a silent zero action.
"""

from __future__ import annotations

import inspect
import threading
import time
import warnings
from collections.abc import Sequence
from typing import Any

import msgpack
import numpy as np
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI
from websockets.sync.client import ClientConnection, connect

from grounder.vla.base import (
    VLA,
    ContinuousVLA,
    TokenActionVLA,
    VLAError,
    check_batch,
    check_images,
)

SERVER_TAG = "grounder.vla.serve"  # metadata["server"]; its absence means an openpi server
PROTOCOL = 1
# websockets >= 17 warns on a plain connect() unless legacy=True; older versions lack the flag
_LEGACY = {"legacy": True} if "legacy" in inspect.signature(connect).parameters else {}

# ---- wire codec (openpi-compatible msgpack + numpy) ----------------------------------------


def _encode_default(obj: Any) -> Any:
    """msgpack ``default`` hook: numpy arrays/scalars in openpi's layout."""
    if isinstance(obj, np.ndarray | np.generic) and obj.dtype.kind in "VOc":
        # object/void/complex would need pickle or a custom layout; openpi rejects them too
        raise TypeError(f"cannot send numpy dtype {obj.dtype} over the wire")
    if isinstance(obj, np.ndarray):
        return {
            b"__ndarray__": True,
            b"data": np.ascontiguousarray(obj).tobytes(),
            b"dtype": obj.dtype.str,
            b"shape": list(obj.shape),
        }
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot send {type(obj).__name__} over the wire")


def _field(obj: dict, key: str) -> Any:
    """``obj[key]`` under a bytes or a str key (peers differ in how they pack map keys)."""
    return obj[key.encode()] if key.encode() in obj else obj[key]


def _has(obj: dict, key: str) -> bool:
    return key.encode() in obj or key in obj


def _decode_hook(obj: dict) -> Any:
    """msgpack ``object_hook``: rebuild numpy values; plain maps pass through."""
    if _has(obj, "__ndarray__"):
        dtype = np.dtype(_field(obj, "dtype"))
        # copy: frombuffer views are read-only, and backends (torch.from_numpy) want writable
        return np.frombuffer(_field(obj, "data"), dtype=dtype).reshape(_field(obj, "shape")).copy()
    if _has(obj, "__npgeneric__"):
        return np.dtype(_field(obj, "dtype")).type(_field(obj, "data"))
    if _has(obj, "nd") and _has(obj, "type") and _has(obj, "data") and _has(obj, "shape"):
        # lebedov's msgpack-numpy layout, so clients using `msgpack_numpy.packb` also work
        dtype = _field(obj, "type")
        dtype = np.dtype(dtype.decode() if isinstance(dtype, bytes) else dtype)
        data = np.frombuffer(_field(obj, "data"), dtype=dtype)
        return data.reshape(_field(obj, "shape")).copy() if _field(obj, "nd") else data[0]
    return obj


def pack(obj: Any) -> bytes:
    """Encode ``obj`` (dicts, lists, str, numbers, numpy values) as one wire frame."""
    return msgpack.packb(obj, default=_encode_default, use_bin_type=True)


def unpack(data: bytes) -> Any:
    """Decode one wire frame (the inverse of :func:`pack`)."""
    return msgpack.unpackb(data, object_hook=_decode_hook, raw=False)


# ---- client -----------------------------------------------------------------------------


class RemoteVLA(VLA):
    """A VLA behind ``python -m grounder.vla.serve`` (or an openpi policy server).

    Args:
        host: server host, or a full ``ws://host:port`` URI (then ``port`` is ignored).
        port: server port.
        timeout: seconds allowed for each call (connect + request + reply).
        connect_retries: extra connection attempts at construction, ``retry_delay``
            seconds apart (e.g. while the server is still loading its model).
        retry_delay: seconds between construction-time attempts.
        openpi: force (``True``) or forbid (``False``) openpi ``infer``-only mode;
            ``None`` detects it from the server's metadata.
        image_key, state_key, prompt_key: observation keys of openpi ``infer`` requests.
        extra_obs: constant entries added to every openpi observation (e.g. a wrist image).
        action_dim, chunk_size: openpi mode only; learned from the first reply if omitted.

    Raises:
        VLAError: the server cannot be reached, or speaks something else.
    """

    name = "remote"

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8000,
        *,
        timeout: float = 30.0,
        connect_retries: int = 2,
        retry_delay: float = 1.0,
        openpi: bool | None = None,
        image_key: str = "observation/image",
        state_key: str = "observation/state",
        prompt_key: str = "prompt",
        extra_obs: dict[str, Any] | None = None,
        action_dim: int | None = None,
        chunk_size: int | None = None,
    ) -> None:
        if timeout <= 0:
            raise VLAError(f"timeout must be > 0 seconds, got {timeout}")
        if connect_retries < 0:
            raise VLAError(f"connect_retries must be >= 0, got {connect_retries}")
        self.uri = host if host.startswith(("ws://", "wss://")) else f"ws://{host}:{port}"
        self.timeout = float(timeout)
        self.image_key, self.state_key, self.prompt_key = image_key, state_key, prompt_key
        self.extra_obs = dict(extra_obs or {})
        self._ws: ClientConnection | None = None
        self._lock = threading.Lock()  # one request in flight per connection
        self._cache: dict[Any, Any] = {}
        self._warned_sampling = False

        try:
            meta = self._dial(retries=connect_retries, delay=retry_delay)
        except _DialError as err:
            raise VLAError(f"cannot reach VLA server at {self._addr()} after "
                           f"{err.attempts} attempt(s): {err.reason}") from None
        self.metadata: dict[str, Any] = meta
        self.openpi = (meta.get("server") != SERVER_TAG) if openpi is None else bool(openpi)
        served = meta.get("describe", {}) if meta.get("server") == SERVER_TAG else {}
        self._served: dict[str, Any] = served
        # a served backend that reads robot states gets them from the rollout engine
        self.reads_states = bool(served.get("reads_states", False))
        self.methods: tuple[str, ...] = ("infer",) if self.openpi else tuple(meta["methods"])
        if self.openpi:
            self.action_dim = int(action_dim) if action_dim else 0  # 0: learn on first reply
            self.chunk_size = int(chunk_size) if chunk_size else 0
            token = continuous = False
        else:
            self.action_dim = int(meta["action_dim"])
            self.chunk_size = int(meta["chunk_size"])
            # from the method list (the server derives it by isinstance), not describe(),
            # which a backend may override
            token = "action_distributions" in self.methods
            continuous = "sample_actions" in self.methods
            if token:
                self.n_bins = int(meta["n_bins"])

        # Mirror the served capabilities in the type so isinstance() checks keep working.
        if type(self) is RemoteVLA:
            self.__class__ = _CAPABILITY_CLASSES[(token, continuous)]
        elif (isinstance(self, TokenActionVLA) and not token) or (
            isinstance(self, ContinuousVLA) and not continuous
        ):
            self.close()
            raise VLAError(f"{self.uri} serves {served.get('name', 'a backend')!r} without "
                           f"the capabilities of {type(self).__name__}")

    # ---- connection ---------------------------------------------------------------------
    def _dial(self, retries: int = 0, delay: float = 1.0, deadline: float | None = None) -> dict:
        """Open the websocket and read the metadata frame; returns the metadata."""
        last = "no attempt"
        for attempt in range(retries + 1):
            if attempt:
                time.sleep(delay)
            budget = self.timeout if deadline is None else deadline - time.monotonic()
            if budget <= 0:
                last = "call timed out"
                break
            try:
                # ping_interval=None: our per-call deadline detects dead servers, and
                # keepalive pings would kill the link while an openpi server blocks its
                # event loop in a long infer.
                ws = connect(self.uri, open_timeout=budget, close_timeout=1.0,
                             compression=None, max_size=None, ping_interval=None, **_LEGACY)
            except InvalidURI as err:
                raise VLAError(f"bad VLA server address {self.uri!r}: {err}") from None
            except (OSError, TimeoutError, InvalidHandshake, ConnectionClosed) as err:
                # ConnectionClosed: a dying server may still accept TCP, then reset the
                # handshake
                last = _one_line(err)
                continue
            try:
                first = ws.recv(timeout=max(deadline - time.monotonic(), 0.01)
                                if deadline else self.timeout)
                meta = unpack(first) if isinstance(first, bytes) else None
            except (ConnectionClosed, OSError, TimeoutError, ValueError) as err:
                ws.close()
                last = f"no metadata ({_one_line(err)})"
                continue
            if not isinstance(meta, dict):
                ws.close()
                raise VLAError(f"{self.uri} is not a VLA policy server (bad metadata frame)")
            self._ws = ws
            return meta
        raise _DialError(last, retries + 1)

    def _addr(self) -> str:
        return self.uri.split("://", 1)[-1].rstrip("/")

    def _drop(self) -> None:
        """Forget the connection (after a timeout its reply stream is out of sync)."""
        ws, self._ws = self._ws, None
        if ws is not None:
            try:
                ws.close()
            except Exception:  # noqa: BLE001 — closing a broken socket may fail any way
                pass

    def _call(self, request: dict[str, Any]) -> dict[str, Any]:
        """Send one request and return its reply, within ``timeout`` seconds.

        A dropped connection is re-dialled once; every request is a pure query, so
        repeating it cannot double any effect.
        """
        payload = pack(request)
        what = request.get("method", "infer")
        with self._lock:
            deadline = time.monotonic() + self.timeout
            lost = ""
            for attempt in range(2):
                if self._ws is None:
                    try:
                        meta = self._dial(deadline=deadline)
                    except _DialError as err:
                        why = f"connection lost ({lost}), reconnect failed" if lost else "no connection"
                        raise VLAError(f"VLA server at {self._addr()} is gone: {why}: "
                                       f"{err.reason}") from None
                    if not self.openpi and meta.get("describe") != self._served:
                        self._drop()
                        raise VLAError(f"VLA server at {self._addr()} restarted with a "
                                       f"different backend ({meta.get('vla')!r})")
                ws = self._ws
                assert ws is not None
                try:
                    ws.send(payload)
                    reply = ws.recv(timeout=max(deadline - time.monotonic(), 0.0))
                except TimeoutError:
                    self._drop()
                    raise VLAError(f"VLA server at {self._addr()} did not answer {what!r} "
                                   f"within {self.timeout:g}s") from None
                except (ConnectionClosed, OSError) as err:
                    self._drop()
                    lost = _one_line(err)
                    if attempt == 0:
                        continue
                    raise VLAError(f"VLA server at {self._addr()} dropped the connection "
                                   f"during {what!r}: {lost}") from None
                break
        if isinstance(reply, str):
            # openpi servers send a traceback as a text frame, then close the connection
            self._drop()
            lines = [ln for ln in reply.strip().splitlines() if ln.strip()]
            raise VLAError(f"VLA server at {self._addr()} failed on {what!r}: "
                           f"{lines[-1] if lines else 'error'}")
        try:
            out = unpack(reply)
        except ValueError as err:
            raise VLAError(f"VLA server at {self._addr()} sent an undecodable reply: "
                           f"{_one_line(err)}") from None
        if not isinstance(out, dict):
            raise VLAError(f"VLA server at {self._addr()} sent a non-map reply to {what!r}")
        if "error" in out:
            raise VLAError(f"VLA server at {self._addr()}: {out['error']}")
        return out

    def _method(self, method: str, **fields: Any) -> Any:
        """Call one of our server's batched protocol methods; returns its ``result``."""
        if self.openpi:
            raise VLAError(f"{method} is not available from the openpi server at "
                           f"{self._addr()} (it only serves infer)")
        out = self._call({"method": method, **fields})
        if "result" not in out:
            raise VLAError(f"VLA server at {self._addr()} sent no result for {method!r}")
        return out["result"]

    def close(self) -> None:
        """Close the connection (a later call re-dials)."""
        with self._lock:
            self._drop()

    def __getstate__(self) -> dict[str, Any]:
        # picklable for worker processes (multiprocessing, ray): each copy re-dials lazily
        state = self.__dict__.copy()
        state["_ws"], state["_lock"] = None, None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def __enter__(self) -> RemoteVLA:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        served = "openpi" if self.openpi else self._served.get("name", "?")
        return f"{type(self).__name__}({self.uri!r}, serving {served!r})"

    # ---- protocol -----------------------------------------------------------------------
    def describe(self) -> dict[str, Any]:
        """Our capabilities plus the address and the served backend's own description."""
        return {**super().describe(), "address": self.uri,
                "server": dict(self._served) if not self.openpi else dict(self.metadata)}

    def act(self, images: np.ndarray, commands: Sequence[str], *,
            states: np.ndarray | None = None, temperature: float = 0.0,
            seed: int | None = None) -> np.ndarray:
        """Actions from the server: see :meth:`grounder.vla.base.VLA.act`."""
        images = check_images(images)
        commands = check_batch(images, commands)
        if states is not None:
            states = np.asarray(states)
            if len(states) != len(images):
                raise VLAError(f"{len(images)} images but {len(states)} states")
        if self.openpi:
            return self._act_openpi(images, commands, states, temperature, seed)
        out = self._method("act", images=images, commands=commands, states=states,
                           temperature=float(temperature),
                           seed=None if seed is None else int(seed))
        return np.asarray(out, dtype=np.float32)

    def _act_openpi(self, images: np.ndarray, commands: list[str], states: np.ndarray | None,
                    temperature: float, seed: int | None) -> np.ndarray:
        """One openpi ``infer`` per row (openpi observations are unbatched)."""
        if (temperature or seed is not None) and not self._warned_sampling:
            warnings.warn("openpi servers draw their own noise: temperature/seed are ignored",
                          stacklevel=3)
            self._warned_sampling = True
        rows = []
        for b in range(len(images)):
            obs = {**self.extra_obs, self.image_key: images[b], self.prompt_key: commands[b]}
            if states is not None:
                obs[self.state_key] = states[b]
            reply = self._call(obs)
            if "actions" not in reply:
                raise VLAError(f"openpi server at {self._addr()} replied without 'actions'")
            acts = np.asarray(reply["actions"], dtype=np.float32)
            rows.append(acts.reshape(-1, acts.shape[-1]) if acts.ndim else acts.reshape(1, 1))
        chunk = np.stack(rows) if rows else np.zeros(
            (0, self.chunk_size or 1, self.action_dim or 0), np.float32)
        if rows:
            self.chunk_size = self.chunk_size or chunk.shape[1]
            self.action_dim = self.action_dim or chunk.shape[2]
        return chunk[:, 0] if self.chunk_size == 1 else chunk


class RemoteTokenActionVLA(RemoteVLA, TokenActionVLA):
    """A remote :class:`TokenActionVLA` (the server's backend emits action tokens)."""

    def action_distributions(self, images: np.ndarray, commands: Sequence[str],
                             prefix_tokens: np.ndarray | None = None) -> np.ndarray:
        """See :meth:`grounder.vla.base.TokenActionVLA.action_distributions`."""
        images = check_images(images)
        commands = check_batch(images, commands)
        prefix = None if prefix_tokens is None else np.asarray(prefix_tokens)
        return np.asarray(self._method("action_distributions", images=images,
                                       commands=commands, prefix_tokens=prefix))

    def greedy_prefix(self, images: np.ndarray, commands: Sequence[str]) -> np.ndarray:
        """See :meth:`grounder.vla.base.TokenActionVLA.greedy_prefix` (served)."""
        images = check_images(images)
        commands = check_batch(images, commands)
        return np.asarray(self._method("greedy_prefix", images=images, commands=commands))

    def bin_centers(self) -> np.ndarray:
        """See :meth:`grounder.vla.base.TokenActionVLA.bin_centers` (fetched once)."""
        if "bin_centers" not in self._cache:
            self._cache["bin_centers"] = np.asarray(self._method("bin_centers"))
        return self._cache["bin_centers"].copy()


class RemoteContinuousVLA(RemoteVLA, ContinuousVLA):
    """A remote :class:`ContinuousVLA` (the server's backend samples from given noise)."""

    def noise_shape(self, batch: int) -> tuple[int, ...]:
        """See :meth:`grounder.vla.base.ContinuousVLA.noise_shape` (cached per batch)."""
        key = ("noise_shape", int(batch))
        if key not in self._cache:
            self._cache[key] = tuple(int(n) for n in self._method("noise_shape", batch=int(batch)))
        return self._cache[key]

    def sample_actions(self, images: np.ndarray, commands: Sequence[str], noise: np.ndarray,
                       *, states: np.ndarray | None = None) -> np.ndarray:
        """See :meth:`grounder.vla.base.ContinuousVLA.sample_actions`."""
        images = check_images(images)
        commands = check_batch(images, commands)
        return np.asarray(self._method("sample_actions", images=images, commands=commands,
                                       noise=np.asarray(noise), states=states),
                          dtype=np.float32)


class RemoteTokenContinuousVLA(RemoteTokenActionVLA, RemoteContinuousVLA):
    """A remote backend with both token distributions and noise-driven sampling."""


_CAPABILITY_CLASSES: dict[tuple[bool, bool], type[RemoteVLA]] = {
    (False, False): RemoteVLA,
    (True, False): RemoteTokenActionVLA,
    (False, True): RemoteContinuousVLA,
    (True, True): RemoteTokenContinuousVLA,
}


class _DialError(Exception):
    """Internal: every connection attempt failed (callers word the :class:`VLAError`)."""

    def __init__(self, reason: str, attempts: int) -> None:
        super().__init__(reason)
        self.reason, self.attempts = reason, attempts


def _one_line(err: BaseException) -> str:
    """An exception as one short line (``Type: first line``)."""
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0]}" if text and text[0] else type(err).__name__
