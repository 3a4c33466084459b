"""The optimised commands on disk, and the evaluator policies that read them.

``python -m grounder.baselines.optimize --method M --out DIR`` writes
``DIR/M_commands.json`` (:func:`commands_path`); ``python -m grounder.evaluate --policies
textgrad,gepa --baselines-dir DIR`` reads it through :class:`BaselinePolicy`, which gives
every evaluation episode the command of its key: the task's template filled with the
instruction's names (``template``), the command of its instruction (``instruction``) or
of the episode itself (``episode``). :func:`check_baseline_commands` (called by the
evaluator's input check) fails with one line when the file is missing or does not cover
the evaluation episodes.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from grounder.baselines.common import GRANULARITIES, key_of, render
from grounder.policy.sources import CommandSource

FORMAT = "vla-grounder/baseline-commands/v1"
METHODS = ("textgrad", "gepa")


class BaselineFileError(ValueError):
    """A missing or unusable commands file (one line)."""


def commands_path(folder: str | Path, method: str) -> Path:
    """Where the optimiser writes ``method``'s commands in ``folder``."""
    return Path(folder) / f"{method}_commands.json"


def _hint(method: str) -> str:
    return f"python -m grounder.baselines.optimize --method {method} --out DIR"


def load_commands(folder: str | Path | None, method: str) -> dict[str, Any]:
    """Read and check ``method``'s commands file in ``folder``.

    Raises:
        BaselineFileError: no folder, no file, or not a commands file of ``method``.
    """
    if folder is None:
        raise BaselineFileError(f"policy {method!r} needs --baselines-dir (the folder written "
                                f"by {_hint(method)})")
    path = commands_path(folder, method)
    if not path.is_file():
        raise BaselineFileError(f"no {method} commands at {path}; write them with "
                                f"{_hint(method)}")
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise BaselineFileError(f"cannot read {path}: {err}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or doc.get("method") != method \
            or doc.get("granularity") not in GRANULARITIES or not isinstance(
                doc.get("commands"), dict):
        raise BaselineFileError(f"{path} is not a {method} commands file of this toolkit")
    return doc


def missing_keys(doc: dict[str, Any], specs: Sequence[Any]) -> list[str]:
    """Keys of ``specs`` that the commands file has no command for (first occurrence order)."""
    g = doc["granularity"]
    return list(dict.fromkeys(key_of(s, g) for s in specs if key_of(s, g) not in doc["commands"]))


def check_baseline_commands(folder: str | Path | None, method: str, specs: Sequence[Any]
                            ) -> dict[str, Any]:
    """Load ``method``'s commands and check they cover every episode in ``specs``.

    Raises:
        BaselineFileError: one line naming what is missing.
    """
    doc = load_commands(folder, method)
    missing = missing_keys(doc, specs)
    if missing:
        g = doc["granularity"]
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise BaselineFileError(
            f"{commands_path(folder, method)} ({g} granularity) has no command for "
            f"{', '.join(repr(k) for k in missing[:3])}{more}; optimise those "
            + ("tasks" if g == "template" else "instructions (use --granularity template for "
               "unseen phrasings)" if g == "instruction" else
               "episodes (--granularity episode optimises the evaluation episodes themselves: "
               "--split/--first-seed/--episodes must match)"))
    return doc


class BaselinePolicy(CommandSource):
    """An evaluator policy (``textgrad`` / ``gepa``): the optimised command of each
    episode's key, read from ``cfg.baselines_dir``."""

    def __init__(self, cfg: Any, method: str) -> None:
        self.name = method
        self.folder = getattr(cfg, "baselines_dir", None)
        try:
            self.doc = load_commands(self.folder, method)
        except BaselineFileError as err:
            # The evaluator reports OSErrors as one line (exit 2).
            raise FileNotFoundError(str(err)) from None
        self.granularity = self.doc["granularity"]

    def commands(self, specs: Sequence[Any], frames: Any, seed: int) -> list[str]:
        missing = missing_keys(self.doc, specs)
        if missing:
            raise FileNotFoundError(f"{commands_path(self.folder, self.name)} has no command "
                                    f"for {missing[0]!r}")
        table = self.doc["commands"]
        return [render(table[key_of(s, self.granularity)]["text"], s, self.granularity)
                for s in specs]

    def describe(self) -> dict[str, Any]:
        d = self.doc
        return {"name": self.name, "file": str(commands_path(self.folder, self.name)),
                "granularity": self.granularity, "budget_episodes": d.get("budget_episodes"),
                "episodes_used": d.get("episodes_used"), "reflection_lm": d.get("reflection_lm"),
                "vla": d.get("vla"), "keys": len(d["commands"])}
