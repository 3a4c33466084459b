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

import argparse
import platform
from pathlib import Path

import pandas as pd


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--episodes", type=int, default=6)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default="benchmarks/results")
    a = p.parse_args()
    from grounder.vla.check import Config, blank_images_inside, format_table, load_backend, run

    out = Path(a.out)
    rows = []
    for rep in range(a.repeats):
        for model in ("minivla", "minivla, image blanked in the forward"):
            last_shipped = model == "minivla" and rep == a.repeats - 1
            cfg = Config(episodes=a.episodes, threads=a.threads,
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
