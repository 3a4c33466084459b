"""Contact sheets of every task's board icons, to check by eye what the camera sees:
``python -m grounder.envs.icon_sheets --out OUT_DIR``."""
from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from grounder.args import ArgsError, arg, check_out_dir, cli_main
from grounder.envs.icons import contact_sheet
from grounder.envs.tasks import TASKS


@dataclass
class IconsConfig:
    """Arguments of ``python -m grounder.envs.icon_sheets``: contact sheets of every task's board
    icons, to check by eye what the camera sees."""

    out: str = arg("icons", "Folder for <task>_<size>.png.")
    sizes: str = arg("24,32", "Comma-separated icon sizes in pixels (each 8-512).")

    def check(self) -> None:
        """Bad input -> :class:`grounder.args.ArgsError` (before anything is written)."""
        try:
            sizes = [int(s) for s in self.sizes.split(",")]
        except ValueError:
            raise ArgsError(f"--sizes must be comma-separated integers, got {self.sizes!r}") from None
        if not all(8 <= s <= 512 for s in sizes):
            raise ArgsError(f"--sizes must each be in 8-512, got {self.sizes!r}")
        check_out_dir(self.out)


Config = IconsConfig


def run(cfg: IconsConfig) -> Path:
    """Write ``<task>_<size>.png`` contact sheets into ``cfg.out``; returns the folder."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    for task in TASKS:
        for size in (int(s) for s in cfg.sizes.split(",")):
            contact_sheet(task, size).save(out / f"{task}_{size}.png")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2, nothing written)."""
    return cli_main(IconsConfig, run, argv, "python -m grounder.envs.icon_sheets", __doc__,
                    report=lambda cfg, out: print(f"contact sheets -> {out}/"))


if __name__ == "__main__":
    sys.exit(main())
