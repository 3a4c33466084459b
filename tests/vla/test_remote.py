"""``python -m grounder.vla.serve`` + :class:`RemoteVLA` against tiny real torch backends.

Servers run as real subprocesses on free localhost ports (``--port 0``; the port is read
from the ``serving ... on ws://host:port`` line), with the test backends loaded through
``--import tests/vla/tiny_backends.py``.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator

import msgpack_numpy
import numpy as np
import pytest
from serving import HELPER, ROOT, SEED, Server, _cmd, served
from websockets.sync.client import connect

from grounder.vla.base import ContinuousVLA, TokenActionVLA, VLAError, make_vla
from grounder.vla.remote import RemoteVLA, pack, unpack
from grounder.vla.serve import import_plugin, parse_kwargs

import_plugin(str(HELPER))  # registers test_token / test_continuous in this process too

RNG = np.random.default_rng(7)
IMAGES = RNG.integers(0, 256, (5, 32, 32, 3), dtype=np.uint8)
COMMANDS = ["pick up the red cube", "push the blue block left", "open the drawer",
            "pick up the red cube", "place it on the plate"]


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread() -> Iterator[None]:
    """This process computes with one torch thread, as the servers do (``served``), so the
    exact comparisons do not depend on which tests ran before and set another count."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def token_server() -> Iterator[Server]:
    with served("test_token") as server:
        yield server


@pytest.fixture(scope="module")
def continuous_server() -> Iterator[Server]:
    with served("test_continuous") as server:
        yield server


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---- wire codec ---------------------------------------------------------------------------
def test_codec_round_trips_exactly_and_reads_msgpack_numpy_layout():
    values = {"f32": RNG.standard_normal((2, 3)).astype(np.float32), "u8": IMAGES[:1],
              "f64": np.linspace(0, 1, 5), "i64": np.arange(6).reshape(3, 2)[:, ::-1],
              "empty": np.zeros((0, 7), np.float32), "scalar": np.float32(1.5),
              "text": ["a", "b"], "none": None}
    back = unpack(pack(values))
    for key in ("f32", "u8", "f64", "i64", "empty"):
        assert back[key].dtype == values[key].dtype and np.array_equal(back[key], values[key])
        assert back[key].flags.writeable
    assert back["scalar"] == np.float32(1.5) and back["text"] == ["a", "b"] and back["none"] is None
    # clients that use lebedov's msgpack-numpy package directly
    lebedov = unpack(msgpack_numpy.packb({"x": values["f32"]}))
    assert np.array_equal(lebedov["x"], values["f32"])
    with pytest.raises(TypeError):
        pack({"x": np.array([object()])})


def test_parse_kwargs():
    assert parse_kwargs(["seed=3", "device=cuda", "dt=0.5", "flag=true", "x=None", "s="]) == {
        "seed": 3, "device": "cuda", "dt": 0.5, "flag": True, "x": None, "s": ""}
    for bad in (["seed"], ["=3"], ["a b=1"], ["a=1", "a=2"]):
        with pytest.raises(ValueError):
            parse_kwargs(bad)


# ---- round trips equal in-process results ---------------------------------------------------
def test_token_backend_round_trip_is_exact(token_server):
    local = make_vla("test_token", seed=SEED)
    with token_server.client() as remote:
        assert isinstance(remote, TokenActionVLA) and not isinstance(remote, ContinuousVLA)
        assert remote.n_bins == 256 and remote.chunk_size == 1 and remote.action_dim == 7
        assert np.array_equal(remote.act(IMAGES, COMMANDS), local.act(IMAGES, COMMANDS))
        assert np.array_equal(remote.act(IMAGES, COMMANDS, temperature=1.0, seed=5),
                              local.act(IMAGES, COMMANDS, temperature=1.0, seed=5))
        probs = remote.action_distributions(IMAGES, COMMANDS)
        assert probs.dtype == np.float64
        assert np.array_equal(probs, local.action_distributions(IMAGES, COMMANDS))
        prefix = RNG.integers(0, 256, (len(IMAGES), 7))
        assert np.array_equal(remote.action_distributions(IMAGES, COMMANDS, prefix),
                              local.action_distributions(IMAGES, COMMANDS, prefix))
        assert np.array_equal(remote.bin_centers(), local.bin_centers())
        info = remote.describe()
        assert info["token_actions"] and info["server"]["name"] == "test_token"
        assert info["address"] == f"ws://{token_server.address}"


def test_registry_factory_builds_a_remote(token_server):
    remote = make_vla("remote", host="127.0.0.1", port=token_server.port, timeout=10.0)
    try:
        assert isinstance(remote, RemoteVLA) and isinstance(remote, TokenActionVLA)
        assert remote.act(IMAGES[:1], COMMANDS[:1]).shape == (1, 7)
    finally:
        remote.close()


def test_continuous_backend_round_trip_is_exact(continuous_server):
    local = make_vla("test_continuous", seed=SEED)
    with continuous_server.client() as remote:
        assert isinstance(remote, ContinuousVLA) and not isinstance(remote, TokenActionVLA)
        assert remote.chunk_size == 4
        assert remote.noise_shape(5) == local.noise_shape(5) == (5, 4, 7)
        noise = RNG.standard_normal((5, 4, 7)).astype(np.float32)
        states = RNG.standard_normal((5, 8)).astype(np.float32)
        out = remote.sample_actions(IMAGES, COMMANDS, noise, states=states)
        assert out.shape == (5, 4, 7) and out.dtype == np.float32
        assert np.array_equal(out, local.sample_actions(IMAGES, COMMANDS, noise, states=states))
        assert np.array_equal(remote.act(IMAGES, COMMANDS, seed=3),
                              local.act(IMAGES, COMMANDS, seed=3))


# ---- errors keep the connection usable ------------------------------------------------------
def test_error_replies_keep_the_connection(token_server, continuous_server):
    with token_server.client() as remote:
        ws = remote._ws
        with pytest.raises(VLAError, match=r"prefix_tokens must be in \[0, 256\)"):
            remote.action_distributions(IMAGES, COMMANDS, np.full((5, 7), 999))
        with pytest.raises(VLAError, match="images but"):
            remote._method("act", images=IMAGES, commands=COMMANDS[:2])
        assert remote.act(IMAGES[:2], COMMANDS[:2]).shape == (2, 7)
        assert remote._ws is ws, "an error reply must not cost the connection"

    # raw frames: garbage, text, unknown / unsupported methods, then a good request
    with connect(f"ws://{continuous_server.address}", max_size=None) as ws:
        meta = unpack(ws.recv(timeout=10))
        assert meta["methods"] == ["act", "sample_actions", "noise_shape", "describe"]
        for frame, needle in [(b"\xc1", "undecodable"), ("hello", "binary"),
                              (pack([1, 2]), "must be a map"),
                              (pack({"method": "fly"}), "unknown method 'fly'"),
                              (pack({"method": "action_distributions", "images": IMAGES,
                                     "commands": COMMANDS}), "needs a TokenActionVLA"),
                              (pack({"method": "noise_shape", "batch": -1}), "batch")]:
            ws.send(frame)
            reply = unpack(ws.recv(timeout=10))
            assert set(reply) == {"error"} and needle in reply["error"], reply
            assert "\n" not in reply["error"]
        ws.send(pack({"method": "noise_shape", "batch": 2}))
        assert unpack(ws.recv(timeout=10)) == {"result": [2, 4, 7]}


def test_remote_checks_inputs_locally(token_server):
    with token_server.client() as remote:
        with pytest.raises(VLAError, match="uint8"):
            remote.act(IMAGES.astype(np.float32), COMMANDS)
        with pytest.raises(VLAError, match="5 images but 1 commands"):
            remote.act(IMAGES, COMMANDS[:1])


# ---- openpi compatibility -------------------------------------------------------------------
def test_openpi_style_infer(token_server, continuous_server):
    token = make_vla("test_token", seed=SEED)
    with connect(f"ws://{token_server.address}", max_size=None) as ws:
        unpack(ws.recv(timeout=10))
        ws.send(pack({"observation/image": IMAGES[0], "prompt": COMMANDS[0]}))
        actions = unpack(ws.recv(timeout=10))["actions"]
        assert actions.shape == (1, 7)  # openpi convention: always a chunk
        np.testing.assert_allclose(actions[0], token.act(IMAGES[:1], COMMANDS[:1])[0],
                                   atol=1e-6)
        ws.send(pack({"__ctrl__": "episode_start"}))
        assert unpack(ws.recv(timeout=10)) == {"__ack__": "episode_start"}
        ws.send(pack({"image": IMAGES[0], "prompt": "x"}))
        assert "--image-key" in unpack(ws.recv(timeout=10))["error"]

    # RemoteVLA's openpi mode (one infer per row) against our server's infer
    with token_server.client(openpi=True) as remote:
        assert not isinstance(remote, TokenActionVLA)
        out = remote.act(IMAGES, COMMANDS)
        assert out.shape == (5, 7) and remote.chunk_size == 1
        # per-row vs batched forwards may differ in the last float bits
        np.testing.assert_allclose(out, token.act(IMAGES, COMMANDS), atol=1e-6)
        with pytest.raises(VLAError, match="only serves infer"):
            remote._method("describe")
    with continuous_server.client(openpi=True) as remote:
        states = RNG.standard_normal((3, 8)).astype(np.float32)
        out = remote.act(IMAGES[:3], COMMANDS[:3], states=states)  # infer draws fresh noise
        assert out.shape == (3, 4, 7) and remote.chunk_size == 4 and np.isfinite(out).all()


def test_real_openpi_client_talks_to_our_server(token_server):
    wcp = pytest.importorskip("openpi_client.websocket_client_policy")
    policy = wcp.WebsocketClientPolicy("127.0.0.1", token_server.port)
    assert policy.get_server_metadata()["vla"] == "test_token"
    out = policy.infer({"observation/image": IMAGES[1], "prompt": COMMANDS[1]})
    local = make_vla("test_token", seed=SEED).act(IMAGES[1:2], COMMANDS[1:2])
    np.testing.assert_allclose(out["actions"], local, atol=1e-6)


def test_remote_detects_an_openpi_server():
    """A stand-in with openpi's server behaviour: metadata without our tag, text
    tracebacks followed by a close on failure."""
    from websockets.sync.server import serve

    def handler(ws):
        ws.send(pack({"policy": "pi0_libero"}))
        for frame in ws:
            obs = unpack(frame)
            if "observation/image" not in obs:
                ws.send("Traceback (most recent call last):\n  ...\nKeyError: 'observation/image'")
                ws.close()
                return
            chunk = np.full((10, 7), float(obs["observation/image"][0, 0, 0]), np.float32)
            ws.send(pack({"actions": chunk, "server_timing": {"infer_ms": 1.0}}))

    with serve(handler, "127.0.0.1", 0) as server:
        threading.Thread(target=server.serve_forever, daemon=True).start()
        port = server.socket.getsockname()[1]
        with RemoteVLA(port=port, timeout=5.0, extra_obs={"observation/wrist_image": IMAGES[0]}) as remote:
            assert remote.openpi and type(remote) is RemoteVLA
            out = remote.act(IMAGES[:3], COMMANDS[:3])
            assert out.shape == (3, 10, 7) and remote.chunk_size == 10
            assert np.array_equal(out[:, 0, 0], IMAGES[:3, 0, 0, 0].astype(np.float32))
            remote.image_key = "wrong"
            with pytest.raises(VLAError, match=f"127.0.0.1:{port} failed on 'infer': KeyError"):
                remote.act(IMAGES[:1], COMMANDS[:1])
            remote.image_key = "observation/image"
            assert remote.act(IMAGES[:1], COMMANDS[:1]).shape == (1, 10, 7)  # re-dialled
        server.shutdown()


# ---- dead, dying and hung servers -----------------------------------------------------------
def test_nothing_listening_is_a_clear_error():
    port = _free_port()
    t0 = time.monotonic()
    with pytest.raises(VLAError, match=f"cannot reach VLA server at 127.0.0.1:{port}"):
        RemoteVLA(port=port, timeout=3.0, connect_retries=1, retry_delay=0.1)
    assert time.monotonic() - t0 < 5


def test_peer_that_drops_the_handshake_is_a_clear_error():
    # what a dying server can look like: TCP accepted, then closed before the handshake
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        port = listener.getsockname()[1]

        def drop_all() -> None:
            for _ in range(2):
                conn, _ = listener.accept()
                conn.close()

        threading.Thread(target=drop_all, daemon=True).start()
        with pytest.raises(VLAError, match=f"cannot reach VLA server at 127.0.0.1:{port} "
                                           "after 2 attempt"):
            RemoteVLA(port=port, timeout=3.0, connect_retries=1, retry_delay=0.05)


def test_server_killed_before_and_during_calls():
    with served("test_token", "--arg", "delay=3") as server:
        remote = server.client(timeout=10.0)
        assert remote.bin_centers().shape == (256,)  # connected and working (no delay)

        # dies mid-call: the 3 s act is still running when SIGKILL lands
        threading.Timer(0.7, server.proc.kill).start()
        t0 = time.monotonic()
        with pytest.raises(VLAError, match=f"{server.address}.*gone") as err:
            remote.act(IMAGES[:1], COMMANDS[:1])
        assert time.monotonic() - t0 < 3, "must fail as soon as the connection drops"
        assert "\n" not in str(err.value)

        # already dead before the next call
        server.proc.wait()
        t0 = time.monotonic()
        with pytest.raises(VLAError, match=f"VLA server at {server.address} is gone"):
            remote.act(IMAGES[:1], COMMANDS[:1])
        assert time.monotonic() - t0 < 10


def test_hung_server_times_out_then_recovers():
    with served("test_token") as server:
        remote = server.client(timeout=1.5)
        expected = remote.act(IMAGES[:2], COMMANDS[:2])
        server.proc.send_signal(signal.SIGSTOP)
        try:
            t0 = time.monotonic()
            with pytest.raises(VLAError, match=f"{server.address} did not answer 'act' within"):
                remote.act(IMAGES[:2], COMMANDS[:2])
            assert 1.4 < time.monotonic() - t0 < 3
        finally:
            server.proc.send_signal(signal.SIGCONT)
        # the stale reply must not leak into the next call: the client re-dialled
        assert np.array_equal(remote.act(IMAGES[:2], COMMANDS[:2]), expected)
        remote.close()


def test_sigterm_answers_the_call_in_flight_then_exits_0():
    with served("test_token", "--arg", "delay=1.5") as server:
        remote = server.client(timeout=10.0)
        idle = server.client(timeout=10.0)  # an idle client must not hold the server up
        threading.Timer(0.4, server.proc.send_signal, [signal.SIGTERM]).start()
        assert remote.act(IMAGES[:1], COMMANDS[:1]).shape == (1, 7)
        # Wait for the first SIGTERM's clean exit: a second signal (server.stop) would
        # force an immediate stop, which a loaded machine can race into.
        code = server.proc.wait(timeout=60)
        err = server.proc.stderr.read()
        assert code == 0 and err.strip() == "stopped serving test_token"
        with pytest.raises(VLAError, match=f"{server.address} is gone"):
            idle.act(IMAGES[:1], COMMANDS[:1])


# ---- CLI bad input --------------------------------------------------------------------------
@pytest.fixture
def busy_port() -> Iterator[int]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


@pytest.mark.parametrize(("args", "needle"), [
    (["--vla", "nope"], "unknown VLA backend 'nope'"),
    (["--vla", "test_token", "--arg", "seed"], "--arg expects key=value"),
    (["--vla", "test_token", "--arg", "colour=red"], "cannot build backend 'test_token'"),
    (["--vla", "test_token", "--port", "70000"], "--port must be in"),
    (["--vla", "test_token", "--port", "BUSY"], "cannot listen on 127.0.0.1:"),
    (["--vla", "test_token", "--import", "no_such_plugin_xyz"], "--import no_such_plugin_xyz"),
    (["--port", "1"], "--vla"),
])
def test_cli_bad_input_exits_2_with_one_line(args, needle, busy_port):
    args = [str(busy_port) if a == "BUSY" else a for a in args]
    proc = subprocess.run(_cmd(*args), cwd=ROOT, capture_output=True, text=True, timeout=90,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert proc.stdout == ""


def test_a_served_vla_that_reads_states_gets_them_over_the_wire():
    """A served MiniVLA with a state input says so, and a state sent over the wire acts
    exactly as in process (the rollout engine then sends states to it)."""
    from grounder.vla.minivla import load_minivla

    local = load_minivla(tiny=True, tiny_state_dim=4)
    images = RNG.integers(0, 256, (2, 96, 96, 3), dtype=np.uint8)
    states = RNG.uniform(0, 0.3, (2, 4)).astype(np.float32)
    with served("minivla", "--arg", "tiny=true", "--arg", "tiny_state_dim=4") as server:
        with server.client() as remote:
            assert remote.reads_states
            np.testing.assert_array_equal(remote.act(images, COMMANDS[:2], states=states),
                                          local.act(images, COMMANDS[:2], states=states))
    with served("minivla", "--arg", "tiny=true") as server, server.client() as remote:
        assert not remote.reads_states
