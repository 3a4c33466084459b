"""Wall time and verdicts of ``python -m grounder.vla.check`` on the shipped MiniVLA, and on
the same weights behind a wrapper that blanks the image inside the forward.

    python benchmarks/vla_check.py --repeats 2

Each repeat is a whole check as the command line runs it: load the backend, render
``--episodes`` first frames in the simulator, run every check. The wrapped model must fail
the vision checks (and only those); the shipped one must pass every check, in under 60 s
on one CPU thread. Writes ``vla_check.csv`` (one row per run: phase times and verdicts)
under ``--out``, and the last shipped run's report (``vla_check.csv`` + ``.png``) under
``--out``/``vla_check_minivla``.
"""

from __future__ import annotations

import platform
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from grounder.args import ThreadArgs, arg, parse_config

PROG = "python benchmarks/vla_check.py"


@dataclass
class Config(ThreadArgs):
    """Arguments of ``python benchmarks/vla_check.py`` (each field is a flag; ``--threads``:
    torch's CPU threads of each check)."""

    repeats: int = arg(2, "whole checks per model (shipped and image-blanked)")
    episodes: int = arg(6, "first frames rendered per check (grounder.vla.check --episodes)")
    out: str = arg("benchmarks/results", "folder of vla_check.csv and of the last shipped "
                   "run's report (vla_check_minivla/)")


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_config(Config, argv, PROG, __doc__)
    from grounder.vla.check import Config as CheckConfig
    from grounder.vla.check import blank_images_inside, format_table, load_backend, run

    out = Path(a.out)
    rows = []
    for rep in range(a.repeats):
        for model in ("minivla", "minivla, image blanked in the forward"):
            last_shipped = model == "minivla" and rep == a.repeats - 1
            cfg = CheckConfig(episodes=a.episodes, threads=a.threads,
                         out=str(out / "vla_check_minivla") if last_shipped else None)
            # the wrapped model is loaded here, so its load time is not in its row
            vla = None if model == "minivla" else blank_images_inside(load_backend(cfg))
            df = run(cfg, vla=vla)
            failed = df.loc[~df["pass"], "check"].tolist()
            rows.append({"model": model, "repeat": rep, "seconds": df.attrs["seconds"],
                         "load_s": df.attrs["load_s"] if vla is None else float("nan"),
                         "render_s": df.attrs["observations_s"],
                         "checks_s": df.attrs["checks_s"],
                         "observations": df.attrs["observations"],
                         "passed": f"{len(df) - len(failed)}/{len(df)}",
                         "failed": "; ".join(failed), "threads": a.threads,
                         "cpu": platform.processor() or platform.machine()})
            if last_shipped or (rep == a.repeats - 1 and vla is not None):
                print(f"--- {model}\n{format_table(df)}\n")
    res = pd.DataFrame(rows)
    out.mkdir(parents=True, exist_ok=True)
    res.to_csv(out / "vla_check.csv", index=False)
    print(res.drop(columns=["cpu"]).round(2).to_string(index=False))


if __name__ == "__main__":
    main()
