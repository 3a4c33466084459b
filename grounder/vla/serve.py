"""Serve any registered VLA backend over a websocket, in openpi's wire format.

    python -m grounder.vla.serve --vla minivla --port 8000
    python -m grounder.vla.serve --vla pi0 --port 8000 --arg checkpoint=pi0_folder --arg device=cuda
    python -m grounder.vla.serve --import my_plugin.py --vla my_backend --port 0

Clients: :class:`grounder.vla.remote.RemoteVLA` (``--vla remote --arg host=...`` in the
CLIs), or openpi's ``WebsocketClientPolicy(host, port).infer(obs)``.

Protocol (binary msgpack frames, numpy arrays as in :mod:`grounder.vla.remote`):

- on connect the server sends metadata: ``{"server": "grounder.vla.serve", "protocol": 1,
  "vla": name, "describe": backend.describe(), "methods": [...], "action_dim",
  "chunk_size", "n_bins" (token backends), "image_key", "state_key", "prompt_key"}``;
- ``{"method": "act", "images", "commands", "states"?, "temperature"?, "seed"?}``,
  ``{"method": "action_distributions", "images", "commands", "prefix_tokens"?}``,
  ``{"method": "greedy_prefix", "images", "commands"}``, ``{"method": "bin_centers"}``, ``{"method": "noise_shape", "batch"}``,
  ``{"method": "sample_actions", "images", "commands", "noise", "states"?}``,
  ``{"method": "describe"}`` -> ``{"result": value}`` (1:1 with the VLA protocol);
- any map without ``"method"`` is an openpi observation: ``{image_key: (H, W, 3) uint8,
  prompt_key: str, state_key?: array}`` -> ``{"actions": (chunk_size, action_dim)}``
  (a batched (B, H, W, 3) image gives (B, chunk_size, action_dim));
- openpi ``{"__ctrl__": ...}`` frames are acknowledged with ``{"__ack__": ...}``;
- any failure -> ``{"error": "one line"}``; the connection stays open.

``GET /healthz`` answers 200 for load balancers. SIGTERM / ctrl-c stop it cleanly: requests
in flight are answered first (up to 30 s; a second signal stops at once).
"""

from __future__ import annotations

import asyncio
import contextlib
import http
import importlib
import importlib.util
import json
import logging
import signal
import socket
import sys
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
from websockets.asyncio.server import ServerConnection
from websockets.asyncio.server import serve as ws_serve
from websockets.exceptions import ConnectionClosed

from grounder.args import ArgsError, arg, exit_with_error, parse_config
from grounder.vla.base import (
    VLA,
    ContinuousVLA,
    TokenActionVLA,
    VLAError,
    available_backends,
    check_batch,
    check_images,
    make_vla,
)
from grounder.vla.remote import PROTOCOL, SERVER_TAG, pack, unpack

log = logging.getLogger("grounder.vla.serve")
PROG = "python -m grounder.vla.serve"
DRAIN_S = 30.0  # seconds a stopping server waits for requests in flight


class RequestError(ValueError):
    """A request the backend cannot serve; its message is sent back as ``error``."""


# ---- request handling (pure, no network: unit-testable) -----------------------------------
def _images(req: dict[str, Any]) -> tuple[np.ndarray, list[str]]:
    if "images" not in req or "commands" not in req:
        raise RequestError("request needs 'images' and 'commands'")
    if not isinstance(req["images"], np.ndarray):
        raise RequestError("'images' must be a numpy array")
    images = check_images(req["images"])
    return images, check_batch(images, req["commands"])


def _optional_array(req: dict[str, Any], key: str, rows: int | None = None) -> np.ndarray | None:
    value = req.get(key)
    if value is None:
        return None
    if not isinstance(value, np.ndarray):
        raise RequestError(f"'{key}' must be a numpy array or nil")
    if rows is not None and len(value) != rows:
        raise RequestError(f"{rows} images but {len(value)} rows of '{key}'")
    return value


def _seed(req: dict[str, Any]) -> int | None:
    seed = req.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)):
        raise RequestError(f"'seed' must be an integer or nil, got {type(seed).__name__}")
    return None if seed is None else int(seed)


def _act(vla: VLA, req: dict[str, Any]) -> Any:
    images, commands = _images(req)
    temperature = req.get("temperature", 0.0)
    if isinstance(temperature, bool) or not isinstance(temperature, int | float | np.floating):
        raise RequestError("'temperature' must be a number")
    return vla.act(images, commands, states=_optional_array(req, "states", len(images)),
                   temperature=float(temperature), seed=_seed(req))


def _distributions(vla: Any, req: dict[str, Any]) -> Any:
    images, commands = _images(req)
    return vla.action_distributions(images, commands,
                                    _optional_array(req, "prefix_tokens", len(images)))


def _greedy_prefix(vla: Any, req: dict[str, Any]) -> Any:
    images, commands = _images(req)
    return vla.greedy_prefix(images, commands)


def _sample(vla: Any, req: dict[str, Any]) -> Any:
    images, commands = _images(req)
    noise = _optional_array(req, "noise", len(images))
    if noise is None:
        raise RequestError("sample_actions needs 'noise' (see noise_shape)")
    return vla.sample_actions(images, commands, noise,
                              states=_optional_array(req, "states", len(images)))


def _noise_shape(vla: Any, req: dict[str, Any]) -> Any:
    batch = req.get("batch")
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 0:
        raise RequestError("noise_shape needs an integer 'batch' >= 0")
    return [int(n) for n in vla.noise_shape(batch)]


# method -> (capability the backend needs, handler, accepted fields)
METHODS: dict[str, tuple[type, Callable[[Any, dict[str, Any]], Any], frozenset[str]]] = {
    "act": (VLA, _act, frozenset({"images", "commands", "states", "temperature", "seed"})),
    "action_distributions": (TokenActionVLA, _distributions,
                             frozenset({"images", "commands", "prefix_tokens"})),
    "greedy_prefix": (TokenActionVLA, _greedy_prefix, frozenset({"images", "commands"})),
    "bin_centers": (TokenActionVLA, lambda vla, req: vla.bin_centers(), frozenset()),
    "sample_actions": (ContinuousVLA, _sample,
                       frozenset({"images", "commands", "noise", "states"})),
    "noise_shape": (ContinuousVLA, _noise_shape, frozenset({"batch"})),
    "describe": (VLA, lambda vla, req: _plain(vla.describe()), frozenset()),
}


def _plain(obj: Any) -> Any:
    """A backend's describe() made msgpack-safe (paths, enums... become strings)."""
    return json.loads(json.dumps(obj, default=str))


class VLAServer:
    """Answers wire requests for one backend; the websocket layer lives in :func:`serve`.

    Args:
        vla: the backend to expose.
        name: its registry name (reported in metadata).
        image_key, state_key, prompt_key: observation keys of openpi ``infer`` requests.
    """

    def __init__(self, vla: VLA, name: str, *, image_key: str = "observation/image",
                 state_key: str = "observation/state", prompt_key: str = "prompt") -> None:
        self.vla, self.name = vla, name
        self.image_key, self.state_key, self.prompt_key = image_key, state_key, prompt_key
        self.methods = [m for m, (cap, _, _) in METHODS.items() if isinstance(vla, cap)]

    def metadata(self) -> dict[str, Any]:
        """The frame sent to every client on connect."""
        meta: dict[str, Any] = {
            "server": SERVER_TAG,
            "protocol": PROTOCOL,
            "vla": self.name,
            "describe": _plain(self.vla.describe()),
            "methods": self.methods,
            "action_dim": int(self.vla.action_dim),
            "chunk_size": int(self.vla.chunk_size),
            "image_key": self.image_key,
            "state_key": self.state_key,
            "prompt_key": self.prompt_key,
        }
        if isinstance(self.vla, TokenActionVLA):
            meta["n_bins"] = int(self.vla.n_bins)
        return meta

    def handle(self, frame: bytes | str) -> bytes:
        """One request frame -> one reply frame; never raises."""
        try:
            return pack(self.reply(frame))
        except Exception as err:  # noqa: BLE001 — e.g. an unpackable backend result
            return pack({"error": _one_line(err)})

    def reply(self, frame: bytes | str) -> dict[str, Any]:
        """Decode, dispatch and answer one request (errors become ``{"error": ...}``)."""
        try:
            if isinstance(frame, str):
                raise RequestError("send binary msgpack frames, not text")
            try:
                req = unpack(frame)
            except Exception as err:  # noqa: BLE001 — msgpack raises several types
                raise RequestError(f"undecodable request ({_one_line(err)})") from None
            if not isinstance(req, dict):
                raise RequestError(f"request must be a map, got {type(req).__name__}")
            if "__ctrl__" in req:  # openpi episode hooks: nothing to do for a frozen VLA
                return {"__ack__": str(req["__ctrl__"])}
            if "method" not in req:
                return {"actions": self.infer(req)}
            return {"result": self.call(req)}
        except (VLAError, RequestError, ValueError, TypeError, KeyError) as err:
            return {"error": _one_line(err, expected=True)}
        except Exception as err:  # noqa: BLE001 — a backend bug must not kill the server
            log.error("request failed:\n%s", traceback.format_exc())
            return {"error": _one_line(err)}

    def call(self, req: dict[str, Any]) -> Any:
        """Run a ``{"method": ...}`` request against the backend."""
        method = req["method"]
        if method not in METHODS:
            raise RequestError(f"unknown method {method!r}; this server has "
                               f"{', '.join(self.methods)}, infer")
        capability, handler, fields = METHODS[method]
        if not isinstance(self.vla, capability):
            raise RequestError(f"{method} needs a {capability.__name__}, but backend "
                               f"{self.name!r} is not one; this server has "
                               f"{', '.join(self.methods)}, infer")
        unknown = sorted(set(req) - fields - {"method"})
        if unknown:
            raise RequestError(f"unknown field(s) for {method}: {', '.join(map(str, unknown))}")
        return handler(self.vla, req)

    def infer(self, obs: dict[str, Any]) -> np.ndarray:
        """An openpi observation -> its action chunk (chunk_size, action_dim)."""
        if self.image_key not in obs:
            raise RequestError(f"observation has no {self.image_key!r} image (keys: "
                               f"{', '.join(map(str, obs))}); start the server with "
                               f"--image-key to match the client")
        image = obs[self.image_key]
        if not isinstance(image, np.ndarray):
            raise RequestError(f"{self.image_key!r} must be a numpy array")
        if image.ndim in (3, 4) and image.shape[-3] == 3 and image.shape[-1] != 3:
            image = np.moveaxis(image, -3, -1)  # some openpi clients send CHW
        single = image.ndim == 3
        images = check_images(image)
        prompt = obs.get(self.prompt_key)
        prompts = [prompt] * len(images) if isinstance(prompt, str) else prompt
        if prompts is None:
            raise RequestError(f"observation has no {self.prompt_key!r} string")
        commands = check_batch(images, prompts)
        state = obs.get(self.state_key)
        if state is not None:
            state = np.asarray(state)[None] if single else np.asarray(state)
        actions = np.asarray(self.vla.act(images, commands, states=state), dtype=np.float32)
        actions = actions.reshape(len(images), -1, actions.shape[-1])  # openpi: always a chunk
        return actions[0] if single else actions


def _one_line(err: BaseException, expected: bool = False) -> str:
    """An exception as one line; unexpected ones keep their type name for debugging."""
    text = " ".join(str(err).split()) or type(err).__name__
    if isinstance(err, KeyError):
        text = f"missing field {text}"
    return text if expected and not isinstance(err, TypeError) else f"{type(err).__name__}: {text}"


# ---- websocket layer ----------------------------------------------------------------------
async def serve(server: VLAServer, host: str, port: int,
                ready: Callable[[str, int], None] | None = None,
                drain_s: float = DRAIN_S) -> None:
    """Serve ``server`` on ``ws://host:port`` until SIGINT/SIGTERM.

    Backend calls run on one worker thread: the event loop stays free for handshakes
    and closes, while the model (not thread-safe, seeded RNGs) sees one call at a time.
    On a signal the server stops accepting connections, lets requests in flight finish
    (up to ``drain_s`` seconds, or until a second signal) and then closes every connection.
    """
    loop = asyncio.get_running_loop()
    stop, force = loop.create_future(), loop.create_future()
    idle = asyncio.Event()
    idle.set()
    inflight = 0
    executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vla")
    metadata = pack(server.metadata())

    def on_signal() -> None:
        target = force if stop.done() else stop
        if not target.done():
            target.set_result(None)

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_signal)

    async def handler(ws: ServerConnection) -> None:
        nonlocal inflight
        log.info("client %s connected", ws.remote_address)
        try:
            await ws.send(metadata)
            async for frame in ws:
                if stop.done():
                    await ws.send(pack({"error": "server is shutting down"}))
                    break
                inflight += 1
                idle.clear()
                try:
                    reply = await loop.run_in_executor(executor, server.handle, frame)
                finally:
                    inflight -= 1
                    if not inflight:
                        idle.set()
                await ws.send(reply)
                if stop.done():
                    break  # answered the last request; closing tells the client we left
        except ConnectionClosed:
            pass  # the client went away mid-request; nothing to answer
        log.info("client %s left", ws.remote_address)

    def health(connection: Any, request: Any) -> Any:
        if stop.done():  # draining: refuse new clients before the handshake
            return connection.respond(http.HTTPStatus.SERVICE_UNAVAILABLE, "shutting down\n")
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        return None

    try:
        async with ws_serve(handler, host, port, compression=None, max_size=None,
                            ping_interval=None, process_request=health) as ws_server:
            bound = next(iter(ws_server.sockets)).getsockname()[1]
            if ready is not None:
                ready(host, bound)
            await stop
            # (not ws_server.close(close_connections=False): a later close() is a no-op then)
            drained = asyncio.ensure_future(idle.wait())
            await asyncio.wait({drained, force}, timeout=drain_s,
                               return_when=asyncio.FIRST_COMPLETED)
            drained.cancel()
            # leaving the block closes the remaining (idle) connections with 1001
    finally:
        executor.shutdown(wait=False, cancel_futures=True)


# ---- CLI ----------------------------------------------------------------------------------
class ServeInputError(ArgsError):
    """Bad input of the server command line (one line, exit status 2)."""


def _fail(message: str) -> NoReturn:
    exit_with_error(PROG, message)


def _parse_value(text: str) -> Any:
    """``--arg`` values: JSON (numbers, true/false/null, lists, quoted strings), else str."""
    aliases = {"True": True, "False": False, "None": None}
    if text in aliases:
        return aliases[text]
    try:
        return json.loads(text)
    except ValueError:
        return text


def parse_kwargs(pairs: Sequence[str]) -> dict[str, Any]:
    """``["key=value", ...]`` -> backend kwargs; raises ValueError on a malformed pair."""
    kwargs: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise ValueError(f"--arg expects key=value with a Python identifier key, got {pair!r}")
        if key in kwargs:
            raise ValueError(f"--arg {key} given twice")
        kwargs[key] = _parse_value(value)
    return kwargs


def import_plugin(spec: str) -> None:
    """Import a module (``pkg.mod``) or a ``.py`` file that registers backends."""
    path = Path(spec)
    if spec.endswith(".py") or path.is_file():
        if not path.is_file():
            raise ImportError(f"no such file {spec!r}")
        module_spec = importlib.util.spec_from_file_location(path.stem, path)
        if module_spec is None or module_spec.loader is None:
            raise ImportError(f"cannot import {spec!r}")
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[path.stem] = module
        module_spec.loader.exec_module(module)
    else:
        importlib.import_module(spec)


def _check_port(host: str, port: int) -> None:
    """Fail fast on a busy port, before a (possibly minutes-long) model load."""
    infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as probe:
        # same option asyncio's server sets, so TIME_WAIT leftovers do not count as busy
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind(address)


@dataclass
class BackendArgs:
    """Which registered backend: its name, the plugin modules that register it and its
    ``make_vla`` kwargs (``--import`` and ``--arg`` repeat)."""

    vla: str = field(metadata={"help": "registered backend name (plugin backends: --import "
                                       "their module first)"})
    imports: list[str] = arg([], "module or .py file to import first (plugin backends; "
                             "repeatable)", aliases=["--import"], action="extend",
                             metavar="MODULE")
    # (last: the field's name shadows grounder.args.arg in the class body)
    arg: list[str] = field(default_factory=list, metadata={
        "help": "backend kwarg for make_vla (repeatable; values parsed as JSON)",
        "action": "extend", "metavar": "KEY=VALUE"})

    def kwargs(self) -> dict[str, Any]:
        """The backend kwargs of ``--arg`` (raises :class:`ServeInputError`)."""
        try:
            return parse_kwargs(self.arg)
        except ValueError as err:
            raise ServeInputError(str(err)) from None


@dataclass
class Config(BackendArgs):
    """Arguments of ``python -m grounder.vla.serve`` (each field is a flag): the backend
    (:class:`BackendArgs`) and the server."""

    port: int = arg(8000, "TCP port (0: pick a free one)")
    host: str = arg("127.0.0.1", "bind address (0.0.0.0 exposes it to the network)")
    image_key: str = arg("observation/image", "image key of openpi infer observations")
    state_key: str = arg("observation/state", "state key of openpi infer observations")
    prompt_key: str = arg("prompt", "prompt key of openpi observations")
    log_level: str = arg("WARNING", "logging level", choices=("DEBUG", "INFO", "WARNING",
                                                              "ERROR"))

    def check(self) -> None:
        """What needs no import or socket (raises :class:`ServeInputError`, one line)."""
        if not 0 <= self.port <= 65535:
            raise ServeInputError(f"--port must be in [0, 65535], got {self.port}")
        self.kwargs()


def run(cfg: Config, ready: Callable[[str, int], None] | None = None) -> dict[str, Any]:
    """Import the plugins, build the backend and serve it until SIGTERM / ctrl-c;
    ``ready(host, port)`` is called once the socket listens.

    Returns:
        ``{"vla", "host", "port"}`` of the server that ran.

    Raises:
        ServeInputError: bad input (one line): a plugin that does not import, an unknown
            backend, a busy port, a backend that cannot be built.
    """
    cfg.check()
    for spec in cfg.imports:
        try:
            import_plugin(spec)
        except Exception as err:  # noqa: BLE001 — any import failure is bad input here
            raise ServeInputError(f"--import {spec}: {_one_line(err)}") from None
    if cfg.vla not in available_backends():
        raise ServeInputError(f"unknown VLA backend {cfg.vla!r}; choose one of "
                              f"{', '.join(available_backends())} (plugin backends need "
                              "--import)")
    kwargs = cfg.kwargs()
    try:
        _check_port(cfg.host, cfg.port)
    except OSError as err:
        raise ServeInputError(f"cannot listen on {cfg.host}:{cfg.port}: "
                              f"{err.strerror or err}") from None
    try:
        vla = make_vla(cfg.vla, **kwargs)
    except (VLAError, TypeError, ValueError, OSError, ImportError) as err:
        # bad kwargs, missing checkpoint files or optional dependencies: all fixable input
        raise ServeInputError(f"cannot build backend {cfg.vla!r}: "
                              f"{_one_line(err, expected=True)}") from None

    server = VLAServer(vla, cfg.vla, image_key=cfg.image_key, state_key=cfg.state_key,
                       prompt_key=cfg.prompt_key)
    bound: dict[str, Any] = {"vla": cfg.vla, "host": cfg.host, "port": cfg.port}

    def on_ready(host: str, port: int) -> None:
        bound.update(host=host, port=port)
        if ready is not None:
            ready(host, port)

    try:
        asyncio.run(serve(server, cfg.host, cfg.port, on_ready))
    except OSError as err:  # lost a race for the port between the check and the bind
        raise ServeInputError(f"cannot listen on {cfg.host}:{cfg.port}: "
                              f"{err.strerror or err}") from None
    finally:
        with contextlib.suppress(Exception):
            vla.close()
    return bound


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns 0 once stopped (bad input: one line, exit 2)."""
    cfg = parse_config(Config, argv, PROG, __doc__)
    logging.basicConfig(level=cfg.log_level, format="%(name)s: %(message)s")

    def ready(host: str, port: int) -> None:
        print(f"serving {cfg.vla} on ws://{host}:{port}", flush=True)

    try:
        run(cfg, ready)
    except ServeInputError as err:
        _fail(str(err))
    print(f"stopped serving {cfg.vla}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
