"""Round-trip latency of ``act`` through ``grounder.vla.serve`` vs the same backend in-process.

    python benchmarks/server_overhead.py                        # tiny torch test backend
    python benchmarks/server_overhead.py --vla minivla --arg checkpoint=...   # a real one

Starts the server as a subprocess on a free localhost port, builds an identical backend
in this process, and times ``act`` for each batch size both ways, interleaving the two
per repeat so machine noise hits them alike. Prints a DataFrame (median / p90 ms, the
server's extra milliseconds) and writes ``server_overhead.png`` (+ ``.csv``) to ``--out``.
The overhead is encode + localhost websocket + decode; the backend's own compute is the
same on both sides.
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import arg, parse_config, with_default
from grounder.vla.serve import BackendArgs

PROG = "python benchmarks/server_overhead.py"
ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "vla" / "tiny_backends.py"


@dataclass
class Config(BackendArgs):
    """Arguments of ``python benchmarks/server_overhead.py`` (each field is a flag): the
    backend as for ``grounder.vla.serve`` (:class:`grounder.vla.serve.BackendArgs`;
    ``--arg`` and ``--import`` repeat; without ``--import`` the ``test_*`` backends load
    the tiny ones of tests/vla/tiny_backends.py) and the timing."""

    vla: str = with_default(BackendArgs, "vla", "test_token")
    batches: str = arg("1,8", "comma-separated batch sizes")
    image_size: int = arg(128, "square image side in pixels")
    repeats: int = arg(50, "timed calls per (batch, mode)")
    warmup: int = arg(5, "untimed calls first")
    threads: int = arg(1, "torch CPU threads on both sides (equal, so only the transport "
                       "differs)")
    out: str = arg(str(ROOT / "benchmarks" / "results"), "folder of server_overhead.csv "
                   "and .png")

    def check(self) -> None:
        """Bad input -> :class:`grounder.args.ArgsError`."""
        self.kwargs()


def _start_server(vla: str, imports: list[str], pairs: list[str],
                  threads: int) -> tuple[subprocess.Popen, int]:
    cmd = [sys.executable, "-m", "grounder.vla.serve", "--vla", vla, "--port", "0"]
    for spec in imports:
        cmd += ["--import", spec]
    for pair in pairs:
        cmd += ["--arg", pair]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": str(threads),
                                 "MKL_NUM_THREADS": str(threads)})
    ready, _, _ = select.select([proc.stdout], [], [], 600)  # real models load slowly
    line = proc.stdout.readline() if ready else ""
    if not line.startswith("serving "):
        proc.kill()
        raise SystemExit(f"server did not start (got {line!r})")
    return proc, int(line.strip().rsplit(":", 1)[1])


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the exit code."""
    a = parse_config(Config, argv, PROG, __doc__)

    from grounder.vla.base import make_vla
    from grounder.vla.remote import RemoteVLA
    from grounder.vla.serve import import_plugin

    imports = list(a.imports) or ([str(TINY)] if a.vla.startswith("test_") else [])
    for spec in imports:
        import_plugin(spec)
    kwargs = a.kwargs()
    batches = [int(b) for b in a.batches.split(",")]

    import torch

    # Same thread count on both sides; with spare cores scarce, idle-spinning OpenMP
    # workers of one process otherwise slow the other down and skew the comparison.
    torch.set_num_threads(a.threads)
    local = make_vla(a.vla, **kwargs)
    proc, port = _start_server(a.vla, imports, a.arg, a.threads)
    rows = []
    try:
        remote = RemoteVLA(port=port, timeout=600.0)
        rng = np.random.default_rng(0)
        for batch in batches:
            images = rng.integers(0, 256, (batch, a.image_size, a.image_size, 3), dtype=np.uint8)
            commands = ["pick up the red cube and put it on the plate"] * batch
            for _ in range(a.warmup):
                local.act(images, commands)
                remote.act(images, commands)
            for _ in range(a.repeats):
                for mode, vla in (("in-process", local), ("server", remote)):
                    t0 = time.perf_counter()
                    vla.act(images, commands)
                    rows.append({"batch": batch, "mode": mode,
                                 "ms": (time.perf_counter() - t0) * 1e3})
        remote.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)

    raw = pd.DataFrame(rows)
    table = (raw.groupby(["batch", "mode"])["ms"]
             .agg(median_ms="median", p90_ms=lambda s: s.quantile(0.9), mean_ms="mean")
             .unstack("mode"))
    summary = pd.DataFrame({
        "in_process_ms": table[("median_ms", "in-process")],
        "server_ms": table[("median_ms", "server")],
        "server_p90_ms": table[("p90_ms", "server")],
    })
    summary["overhead_ms"] = summary["server_ms"] - summary["in_process_ms"]
    summary["image_kib"] = [b * a.image_size**2 * 3 / 1024 for b in summary.index]
    pd.set_option("display.precision", 3)
    print(f"backend {a.vla}, {a.image_size}px images, {a.threads} torch thread(s), "
          f"{a.repeats} calls each (median ms)")
    print(summary.to_string())

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    summary.to_csv(out / "server_overhead.csv")
    fig, ax = plt.subplots(figsize=(5, 3.5))
    sns.barplot(raw, x="batch", y="ms", hue="mode", estimator="median", errorbar=("pi", 80),
                ax=ax)
    ax.set(title=f"act round trip: {a.vla}, {a.image_size}px", ylabel="latency (ms, median)")
    fig.tight_layout()
    fig.savefig(out / "server_overhead.png", dpi=120)
    print(f"wrote {out / 'server_overhead.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
