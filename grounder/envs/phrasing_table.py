"""Every task's instruction under each phrasing split for one episode seed:
``python -m grounder.envs.phrasing_table --seed 0``."""
from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass

from grounder.args import ArgsError, arg, cli_main
from grounder.envs.phrasing import PHRASINGS, phrase
from grounder.envs.spec import sample_spec
from grounder.envs.tasks import TASK_INFO, TASKS


@dataclass
class PhrasingConfig:
    """Arguments of ``python -m grounder.envs.phrasing_table``: every task's instruction under
    each phrasing split, for one episode seed."""

    seed: int = arg(0, "Episode seed (>= 0).")

    def check(self) -> None:
        """Bad input -> :class:`grounder.args.ArgsError`."""
        if self.seed < 0:
            raise ArgsError(f"--seed must be >= 0, got {self.seed}")


Config = PhrasingConfig


def run(cfg: PhrasingConfig) -> dict[str, dict[str, str]]:
    """Task -> phrasing split -> the instruction of episode ``cfg.seed`` (printed too)."""
    table: dict[str, dict[str, str]] = {}
    for task in TASKS:
        spec = sample_spec(task, cfg.seed, "test", TASK_INFO[task].default_start)
        print(f"{task} (seed {cfg.seed}, target {spec.target.name!r})")
        table[task] = {p: phrase(spec, p).instruction for p in PHRASINGS}
        for p, text in table[task].items():
            print(f"  {p:10s} {text}")
    return table


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2)."""
    return cli_main(PhrasingConfig, run, argv, "python -m grounder.envs.phrasing_table", __doc__)


if __name__ == "__main__":
    sys.exit(main())
