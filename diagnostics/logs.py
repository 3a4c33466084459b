"""Read rollout logs into one DataFrame (one row per rollout), whatever wrote them.

Three record shapes are accepted, line by line (JSONL) or row by row (CSV):

- the GRPO trainer's ``rollouts.jsonl`` (``step``, ``group``, ``candidate``, ``role``,
  ``spec``, ``instruction``, ``command``, ``success``, the failure flags, ``reward`` ...);
- the rollout engine's own log (``RolloutResult.to_record``: ``spec``, ``command``,
  ``success``, flags; no step): ``step`` is 0, ``role`` is ``candidate``, the group is the
  episode and the candidate index the order of first appearance of a command in it;
- the evaluator's ``episodes.csv`` records (``task``, ``episode``, ``start``, ``policy``,
  ``command``, ``success``, ``wrong_target``, ``wrong_object`` ...; no spec): the spec is
  decoded from ``(task, episode, split, start)``, the split read from the run's
  ``eval.json`` beside the CSV (else ``test``, the evaluator's default), and the ``raw``
  policy's rows are the baseline (a raw command that is not the decoded episode's
  instruction means a wrong split: the row is skipped with that reason).

A line that is not a JSON object, or a record without a command, a success flag or an
episode, is skipped and counted (a crash mid-write leaves a truncated last line; see
:class:`grounder.rollout.RolloutLog`). A missing file, an empty one, or one without a
single usable record raises :class:`LogError` with a one-line message.
"""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# Columns of the normalised frame, in order.
COLUMNS: tuple[str, ...] = (
    "step", "group", "candidate", "role", "task", "family", "episode_seed", "split", "start",
    "episode_id", "spec", "instruction", "completion", "command", "fallback", "rollout",
    "sampling_seed", "success", "success_any", "grasped_any", "consecutive_grasp",
    "on_wrong_target_any", "grasped_wrong_object", "steps", "value", "reward",
    "shared_with", "time", "policy", "is_rewrite", "format",
)
FLAGS: tuple[str, ...] = ("success_any", "grasped_any", "consecutive_grasp",
                          "on_wrong_target_any", "grasped_wrong_object")
# The evaluator's column names for the rollout flags.
EVALUATOR_FLAGS = {"wrong_target": "on_wrong_target_any", "wrong_object": "grasped_wrong_object"}
EVALUATOR_DEFAULT_SPLIT = "test"
ROLES = ("candidate", "baseline")


class LogError(ValueError):
    """A log that cannot be analysed (missing, empty, nothing usable); one-line message."""


class BadRecord(ValueError):
    """One record that cannot be used (the reason is counted)."""


@dataclass
class LoadedLog:
    """A normalised log.

    Attributes:
        frame: one row per rollout, columns :data:`COLUMNS`.
        path: the file read.
        lines: records (non-blank lines / CSV rows) seen.
        skipped: records skipped as malformed.
        reasons: skipped records by reason.
        first_bad: up to five ``(line number, reason)`` of skipped records.
        formats: records by source format (``trainer``, ``engine``, ``evaluator``).
    """

    frame: Any
    path: Path
    lines: int
    skipped: int = 0
    reasons: Counter = field(default_factory=Counter)
    first_bad: list[tuple[int, str]] = field(default_factory=list)
    formats: Counter = field(default_factory=Counter)

    def skipped_line(self) -> str:
        """One line about skipped records ('' when none)."""
        if not self.skipped:
            return ""
        where = ", ".join(f"line {n}: {r}" for n, r in self.first_bad[:3])
        return (f"skipped {self.skipped} malformed record(s) of {self.lines} in {self.path} "
                f"({where})")

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready facts about the read."""
        return {"path": str(self.path), "lines": self.lines, "records": len(self.frame),
                "skipped": self.skipped, "skipped_reasons": dict(self.reasons),
                "first_bad": [list(x) for x in self.first_bad],
                "formats": dict(self.formats)}


# ---- value coercion ------------------------------------------------------------------------
def _is_missing(v: Any) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v)) or v == ""


def _bool(v: Any, key: str, default: bool | None = None) -> bool:
    if _is_missing(v):
        if default is None:
            raise BadRecord(f"no {key}")
        return default
    if isinstance(v, bool):
        return v
    if isinstance(v, (int, float)) and v in (0, 1):
        return bool(v)
    if isinstance(v, str) and v.strip().lower() in ("true", "false", "1", "0"):
        return v.strip().lower() in ("true", "1")
    raise BadRecord(f"{key} is not a boolean")


def _int(v: Any, key: str, default: int | None = None) -> int | None:
    if _is_missing(v):
        return default
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise BadRecord(f"{key} is not an integer") from None
    if not f.is_integer():
        raise BadRecord(f"{key} is not an integer")
    return int(f)


def _float(v: Any, key: str) -> float | None:
    if _is_missing(v):
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        raise BadRecord(f"{key} is not a number") from None


def _str(v: Any) -> str | None:
    return None if _is_missing(v) else str(v)


def _same_text(a: str | None, b: str | None) -> bool:
    return (a or "").strip().lower().rstrip(".") == (b or "").strip().lower().rstrip(".")


# ---- one record ----------------------------------------------------------------------------
class _SpecDecoder:
    """Decodes and caches specs of evaluator records (no spec of their own)."""

    def __init__(self, split: str = EVALUATOR_DEFAULT_SPLIT) -> None:
        self.split = split
        self.cache: dict[tuple, dict] = {}

    def __call__(self, task: str, seed: int, split: str, start: str) -> dict:
        key = (task, seed, split, start)
        if key not in self.cache:
            from grounder.envs import sample_spec

            try:
                self.cache[key] = sample_spec(task, seed, split, start).to_dict()
            except ValueError as err:  # unknown task / split / start
                raise BadRecord(str(err).splitlines()[0]) from None
        return self.cache[key]


def _check_spec(spec: Any) -> dict:
    if not isinstance(spec, dict):
        raise BadRecord("spec is not an object")
    for key in ("source", "target"):
        if not isinstance(spec.get(key), dict) or not spec[key].get("name"):
            raise BadRecord(f"spec has no {key} name")
    if not spec.get("task"):
        raise BadRecord("spec has no task")
    return spec


def normalise_record(rec: Any, decode: _SpecDecoder | None = None) -> dict[str, Any]:
    """One record of any accepted shape -> one row of :data:`COLUMNS` (``group``,
    ``candidate`` and ``rollout`` may be None: :func:`finish_frame` fills them)."""
    if not isinstance(rec, dict):
        raise BadRecord("not a JSON object")
    command = rec.get("command")
    if not isinstance(command, str) or not command.strip():
        raise BadRecord("no command")
    if "spec" in rec and not _is_missing(rec.get("spec")):
        spec = rec["spec"]
        if isinstance(spec, str):  # a CSV cell holding JSON
            try:
                spec = json.loads(spec)
            except json.JSONDecodeError:
                raise BadRecord("spec is not JSON") from None
        spec = _check_spec(spec)
        fmt = "trainer" if "step" in rec or "role" in rec else "engine"
        task = _str(rec.get("task")) or spec["task"]
        seed = _int(rec.get("episode_seed"), "episode_seed", _int(spec.get("seed"), "seed"))
        split = _str(rec.get("split")) or spec.get("split")
        start = _str(rec.get("start")) or spec.get("start")
    elif not _is_missing(rec.get("task")) and not _is_missing(
            rec.get("episode", rec.get("episode_seed"))):
        fmt = "evaluator"
        task = str(rec["task"])
        seed = _int(rec.get("episode", rec.get("episode_seed")), "episode")
        decode = decode or _SpecDecoder()
        split = _str(rec.get("split")) or decode.split
        start = _str(rec.get("start"))
        if start is None:
            raise BadRecord("no start (needed to decode the episode)")
        spec = decode(task, seed, split, start)
        if rec.get("policy") == "raw" and not _same_text(command, spec["instruction"]):
            raise BadRecord(f"raw command is not the instruction of {task}/{split}/{start}/"
                            f"{seed} (wrong split?)")
    else:
        raise BadRecord("no spec and no task/episode")
    flags = {}
    for key in FLAGS:
        src = next((k for k, v in EVALUATOR_FLAGS.items() if v == key and k in rec), key)
        flags[key] = _bool(rec.get(src), key, default=False)
    success = _bool(rec.get("success"), "success")
    policy = _str(rec.get("policy"))
    role = _str(rec.get("role")) or ("baseline" if policy == "raw" else "candidate")
    if role not in ROLES:
        raise BadRecord(f"unknown role {role!r}")
    instruction = _str(rec.get("instruction")) or spec.get("instruction") or ""
    candidate = _int(rec.get("candidate"), "candidate")
    if role == "baseline":
        candidate = -1
    row = {
        "step": _int(rec.get("step"), "step", 0), "group": _int(rec.get("group"), "group"),
        "candidate": candidate, "role": role, "task": task,
        "family": _str(rec.get("family")) or spec.get("family") or "",
        "episode_seed": seed, "split": split, "start": start,
        "episode_id": f"{task}/{split}/{start}/{seed}", "spec": spec,
        "instruction": instruction, "completion": _str(rec.get("completion")),
        "command": command.strip(), "fallback": _str(rec.get("fallback")),
        "rollout": _int(rec.get("rollout"), "rollout"),
        "sampling_seed": _int(rec.get("sampling_seed"), "sampling_seed"),
        "success": success, **flags, "steps": _int(rec.get("steps"), "steps", -1),
        "value": _float(rec.get("value"), "value"), "reward": _float(rec.get("reward"),
                                                                     "reward"),
        "shared_with": _int(rec.get("shared_with"), "shared_with"),
        "time": _float(rec.get("time"), "time"), "policy": policy,
        "is_rewrite": role == "candidate" and not _same_text(command, instruction),
        "format": fmt,
    }
    if row["value"] is None:
        row["value"] = float(success)
    if row["step"] < 0:
        raise BadRecord("negative step")
    return row


# ---- files ---------------------------------------------------------------------------------
def _records(path: Path):
    """(line number, record or BadRecord) pairs of a JSONL or CSV file (or its ``.gz``)."""
    from grounder.results import open_text

    with open_text(path) as fh:
        head = fh.read(4096)
        fh.seek(0)
        name = path.name.lower().removesuffix(".gz")
        is_csv = name.endswith(".csv") or (head.lstrip()[:1] not in ("{", "["))
        if is_csv and head.strip():
            reader = csv.DictReader(fh)
            for n, row in enumerate(reader, start=2):
                if None in row:  # more cells than the header: a broken row
                    yield n, BadRecord("more cells than columns")
                    continue
                yield n, row
            return
        for n, line in enumerate(fh, start=1):
            line = line.strip()
            if not line:
                continue
            try:
                yield n, json.loads(line)
            except json.JSONDecodeError:
                yield n, BadRecord("truncated or invalid JSON")


def _evaluator_split(path: Path) -> str:
    """The split of an evaluator run (its ``eval.json`` beside the CSV), else the default."""
    meta = path.parent / "eval.json"
    try:
        split = json.loads(meta.read_text())["config"]["split"]
    except (OSError, ValueError, KeyError, TypeError):
        return EVALUATOR_DEFAULT_SPLIT
    return split if isinstance(split, str) else EVALUATOR_DEFAULT_SPLIT


def load_log(path: str | Path, *, strict: bool = False, progress: bool = False) -> LoadedLog:
    """Read and normalise a log (see the module docstring).

    Args:
        path: a ``.jsonl`` (trainer / engine) or ``.csv`` (evaluator) file, or either
            gzip-compressed (``.jsonl.gz``).
        strict: raise :class:`LogError` on the first malformed record instead of skipping.
        progress: a tqdm bar over the records.

    Raises:
        LogError: missing or empty file, no usable record, or (strict) a malformed one.
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"no such log: {path}")
    if path.is_dir():
        raise LogError(f"{path} is a folder; pass the rollouts.jsonl file in it")
    if path.stat().st_size == 0:
        raise LogError(f"log is empty: {path}")
    decode = _SpecDecoder(_evaluator_split(path))
    rows: list[dict[str, Any]] = []
    loaded = LoadedLog(frame=None, path=path, lines=0)
    items = _records(path)
    if progress:
        from tqdm.auto import tqdm

        items = tqdm(items, desc="reading log", unit=" records")
    for n, rec in items:
        loaded.lines += 1
        try:
            if isinstance(rec, BadRecord):
                raise rec
            row = normalise_record(rec, decode)
        except BadRecord as err:
            if strict:
                raise LogError(f"malformed record at line {n} of {path}: {err}") from None
            loaded.skipped += 1
            loaded.reasons[str(err)] += 1
            if len(loaded.first_bad) < 5:
                loaded.first_bad.append((n, str(err)))
            continue
        loaded.formats[row["format"]] += 1
        rows.append(row)
    if loaded.lines == 0:  # only blank lines
        raise LogError(f"log is empty: {path}")
    if not rows:
        why = f"; {loaded.skipped_line()}" if loaded.skipped else ""
        raise LogError(f"no usable rollout record in {path}{why}")
    loaded.frame = finish_frame(rows)
    return loaded


def finish_frame(rows: list[dict[str, Any]]):
    """Rows -> the normalised DataFrame; fills missing group / candidate / rollout ids."""
    import pandas as pd

    df = pd.DataFrame(rows, columns=list(COLUMNS))
    if df["group"].isna().any():
        # One group = one episode at one step (an engine / evaluator log has no groups).
        keys = df["step"].astype(str) + "|" + df["episode_id"]
        codes = pd.Series(pd.factorize(keys)[0], index=df.index)
        offset = int(df["group"].max()) + 1 if df["group"].notna().any() else 0
        df["group"] = df["group"].where(df["group"].notna(), codes + offset)
    missing = df["candidate"].isna()
    if missing.any():
        # Candidate = the order of first appearance of a command within its group.
        sub = df[missing]
        idx = sub.groupby("group")["command"].transform(lambda s: pd.factorize(s)[0])
        df.loc[missing, "candidate"] = idx
    if df["rollout"].isna().any():
        count = df.groupby(["group", "candidate", "role"]).cumcount()
        df["rollout"] = df["rollout"].where(df["rollout"].notna(), count)
    for col in ("group", "candidate", "rollout"):
        df[col] = df[col].astype(int)
    return df.reset_index(drop=True)


def candidates(frame):
    """One row per (group, candidate, role): the command, its episode and its rollouts'
    outcome (``success`` = mean over rollouts, ``rollouts`` = their number, ``successes``),
    ``reward`` (the logged candidate reward, else the mean value)."""
    import pandas as pd

    keys = ["group", "candidate", "role"]
    first = frame.groupby(keys, sort=True).first()
    agg = frame.groupby(keys, sort=True).agg(
        success=("success", "mean"), successes=("success", "sum"),
        rollouts=("success", "size"), value=("value", "mean"),
        wrong_target=("on_wrong_target_any", "mean"),
        wrong_object=("grasped_wrong_object", "mean"))
    out = first[["step", "task", "family", "episode_id", "spec", "instruction", "command",
                 "completion", "fallback", "reward", "shared_with", "policy",
                 "is_rewrite"]].join(agg)
    out["reward"] = out["reward"].where(out["reward"].notna(), out["value"])
    out = out.reset_index()
    out["successes"] = out["successes"].astype(int)
    return pd.DataFrame(out)
