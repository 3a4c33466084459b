"""Aliasing rate of shallow paraphrases vs grounding rewrites over several episodes.

    python benchmarks/aliasing_rates.py --tasks shape,color --episodes 5 --frames 2

For each task and held-out episode (test split, ``grasped`` start for VL-Think as the
MiniVLA was trained), the command set of :func:`aliasing.commands.build_command_set` is
compared with the oracle command on the first frame plus ``--frames`` expert frames
(:func:`aliasing.measure.divergence_table`, exact JS with the N-sample floor). Writes
``aliasing_rates.csv`` (per episode, family and edit kind) and ``aliasing_rates.png`` under
``--out``, and prints the share of each family aliased with the oracle command.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from aliasing.run import MiniVLAWeightsArgs
from grounder.args import arg, parse_benchmark

PROG = "python benchmarks/aliasing_rates.py"


@dataclass
class Config(MiniVLAWeightsArgs):
    """Arguments of ``python benchmarks/aliasing_rates.py`` (each field is a flag)."""

    tasks: str = arg("shape,color", "comma-separated tasks and/or groups")
    episodes: int = arg(5, "held-out (test split) episodes per task")
    frames: int = arg(2, "expert frames compared besides the first")
    samples: str = arg("64,256", "N values of the floor (comma-separated)")
    out: str = arg("benchmarks/results", "folder of aliasing_rates.csv and .png")


def main(argv: Sequence[str] | None = None) -> None:
    a = parse_benchmark(Config, argv, PROG, __doc__)

    import pandas as pd
    import seaborn as sns
    from tqdm import tqdm

    from aliasing import measure as M
    from aliasing.commands import build_command_set
    from grounder.envs import make_env, resolve_tasks, sample_spec, task_info

    vla = a.load_minivla()
    ckpt = str(vla.describe().get("checkpoint"))
    rows = []
    for task in resolve_tasks(a.tasks):
        start = task_info(task).default_start
        env = make_env(task, split="test", start=start)
        for seed in tqdm(range(a.episodes), desc=task):
            spec = sample_spec(task, seed, "test", start)
            obs = M.reference_observations(spec, a.frames, env=env)
            cmds = build_command_set(spec)
            for n in [int(x) for x in a.samples.split(",")]:
                pairs = M.pair_summary(M.divergence_table(vla, obs, cmds, n=n, spec=spec))
                rates = M.aliasing_rates(pairs, cmds)
                rows += [{**r, "task": task, "seed": seed, "N": n, "checkpoint": ckpt,
                          "classes": len(M.aliasing_classes(pairs, len(cmds))),
                          "commands": len(cmds)} for r in rates.to_dict("records")]
        env.close()
    df = pd.DataFrame(rows)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "aliasing_rates.csv", index=False)
    fam = df[df.level == "family"]
    g = sns.catplot(data=fam, x="family", y="rate_vs_base", hue="N", col="task", kind="bar",
                    height=3.4, aspect=1.0, errorbar=("ci", 95))
    g.set_axis_labels("", "aliased with the oracle command")
    g.figure.suptitle(f"aliasing rate per family ({a.episodes} episodes/task; {ckpt})", y=1.03,
                      fontsize=9)
    g.figure.savefig(out / "aliasing_rates.png", dpi=110, bbox_inches="tight")
    summary = fam.groupby(["N", "task", "family"]).rate_vs_base.agg(["mean", "count"])
    print(summary.to_string(float_format=lambda v: f"{v:.2f}"))
    kinds = df[df.level == "kind"].groupby(["N", "family", "kind"]).rate_vs_base.mean()
    print(kinds.unstack("N").to_string(float_format=lambda v: f"{v:.2f}"))
    print(f"checkpoint: {ckpt}")


if __name__ == "__main__":
    main()
