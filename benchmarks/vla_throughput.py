"""VLA inference throughput: batch 1 / 8 / 32, batched vs one row at a time, side by side.

    python benchmarks/vla_throughput.py --vla minivla --repeats 5

For each batch size B the same B observations are served once as one batched ``act``
call and once as B single-row calls, interleaved over ``--repeats`` rounds; also the
exact token distributions (one teacher-forced forward) vs greedy decoding. Writes
``vla_throughput.csv`` and ``vla_throughput.png`` under ``--out``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import ThreadArgs, arg, parse_config

PROG = "python benchmarks/vla_throughput.py"


@dataclass
class Config(ThreadArgs):
    """Arguments of ``python benchmarks/vla_throughput.py`` (each field is a flag)."""

    vla: str = arg("minivla", "registered VLA backend to time (grounder.vla.base.make_vla)")
    tiny: bool = arg(False, "random-init model (no weights)")
    batches: str = arg("1,8,32", "comma-separated batch sizes B")
    repeats: int = arg(5, "interleaved timing rounds per batch size")
    out: str = arg("benchmarks/results", "folder of vla_throughput.csv and .png")


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_config(Config, argv, PROG, __doc__)
    a.set_threads()
    from grounder.vla.base import TokenActionVLA, make_vla

    vla = make_vla(a.vla, **({"tiny": True} if a.tiny else {}))
    rng = np.random.default_rng(0)
    rows = []
    for b in [int(x) for x in a.batches.split(",")]:
        images = rng.integers(0, 256, (b, 128, 128, 3), dtype=np.uint8)
        commands = [f"put the carrot on the {c} board on the left"
                    for c in rng.choice(["red", "blue", "green", "yellow"], b)]
        vla.act(images[:1], commands[:1])  # warm-up
        for rep in range(a.repeats):
            t = time.perf_counter()
            vla.act(images, commands)
            batched = time.perf_counter() - t
            t = time.perf_counter()
            for i in range(b):
                vla.act(images[i:i + 1], commands[i:i + 1])
            single = time.perf_counter() - t
            row = {"batch": b, "repeat": rep, "batched_rows_per_s": b / batched,
                   "single_rows_per_s": b / single}
            if isinstance(vla, TokenActionVLA):
                t = time.perf_counter()
                vla.action_distributions(images, commands, prefix_tokens=np.full(
                    (b, vla.action_dim), vla.bins_to_tokens(np.array([127]))[0]))
                row["distribution_rows_per_s"] = b / (time.perf_counter() - t)
            rows.append(row)
    df = pd.DataFrame(rows)
    summary = df.groupby("batch").median(numeric_only=True).drop(columns="repeat")
    summary["speedup_vs_single"] = summary.batched_rows_per_s / summary.single_rows_per_s
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "vla_throughput.csv", index=False)
    print(summary.round(2).to_string())
    import matplotlib

    matplotlib.use("Agg")
    import seaborn as sns

    long = df.melt(id_vars=["batch", "repeat"], var_name="mode", value_name="rows_per_s")
    ax = sns.barplot(data=long, x="batch", y="rows_per_s", hue="mode")
    ax.set(ylabel="observations / s", title=f"{a.vla} inference throughput ({a.threads} thread)")
    ax.figure.tight_layout()
    ax.figure.savefig(out / "vla_throughput.png", dpi=120)


if __name__ == "__main__":
    main()
