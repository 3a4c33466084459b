"""Live ``grounder.vla.serve`` subprocesses for tests (shared by the remote and contract tests)."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from grounder.vla.remote import RemoteVLA

ROOT = Path(__file__).resolve().parents[2]
HELPER = Path(__file__).with_name("tiny_backends.py")
SEED = 0


class Server:
    """A live ``grounder.vla.serve`` subprocess."""

    def __init__(self, proc: subprocess.Popen, port: int) -> None:
        self.proc, self.port = proc, port
        self.address = f"127.0.0.1:{port}"

    def client(self, **kwargs) -> RemoteVLA:
        kwargs.setdefault("timeout", 20.0)
        return RemoteVLA(host="127.0.0.1", port=self.port, **kwargs)

    def stop(self) -> tuple[int, str]:
        """SIGTERM, wait; returns (exit code, stderr)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            _, err = self.proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        return self.proc.returncode, err


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "grounder.vla.serve", "--import", str(HELPER), *args]


@contextmanager
def serve_process(cmd: list[str], vla: str, *, env: dict[str, str] | None = None,
                  timeout: float = 90) -> Iterator[Server]:
    """Run the server command ``cmd`` (serving ``vla``) until it prints its address; kill
    it on exit."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})
    try:
        ready, _, _ = select.select([proc.stdout], [], [], timeout)
        line = proc.stdout.readline() if ready else ""
        if not line.startswith(f"serving {vla} on ws://127.0.0.1:"):
            proc.kill()
            raise AssertionError(f"server did not start: {line!r} {proc.communicate()[1]}")
        yield Server(proc, int(line.strip().rsplit(":", 1)[1]))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@contextmanager
def served(vla: str, *args: str) -> Iterator[Server]:
    """Start a server for ``vla`` on a free port; stop it on exit."""
    # One torch thread, as the comparing test process (tests/vla/test_remote.py): float
    # sums split over another thread count may differ in the last bit, and the round
    # trips are compared exactly.
    with serve_process(_cmd("--vla", vla, "--port", "0", "--arg", f"seed={SEED}", *args),
                       vla, env={"OMP_NUM_THREADS": "1"}) as server:
        yield server
