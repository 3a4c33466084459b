"""Synthetic GRPO logs in the trainer's exact ``rollouts.jsonl`` format, for tests and
for the report notebook while no trained run exists.

A toy "policy" writes each candidate in one of a few rewrite styles (verbose paraphrases
that keep the symbol names; colour, position, colour + position, shape, visual
descriptions of the target; renaming the object by its looks); as training progresses
(``trend=True``) the mixture shifts from the long name-keeping styles to the short grounded
ones, so length falls and colour / position cues rise with the step. Success is drawn from
a per-style, per-family probability; failures get the flags of a failure mode drawn per
task (VL-Think baselines mostly go to the wrong board, multi-carrot ones grasp the wrong
object ...). Every record has every key of the trainer's format; ``spec`` is
``grounder.envs.sample_spec(task, seed, split, start).to_dict()``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_TASKS: tuple[str, ...] = ("public_info", "traffic", "color", "multi_carrot",
                                  "multi_plate")

# Success probability per rewrite style and family; 'raw' is the baseline instruction.
SUCCESS: dict[str, dict[str, float]] = {
    "vl_think": {"raw": 0.12, "verbose": 0.10, "paraphrase": 0.15, "colour": 0.45,
                 "position": 0.55, "colour_position": 0.75, "shape_colour": 0.50,
                 "visual": 0.40},
    "rl4vla": {"raw": 0.20, "verbose": 0.15, "paraphrase": 0.20, "colour": 0.35,
               "position": 0.45, "colour_position": 0.55, "rename_object": 0.70},
}
# Failure modes (grounder.rollout.FAILURE_MODES) drawn per task on failure.
FAILURES: dict[str, dict[str, float]] = {
    "vl_think": {"wrong_target": 0.6, "timed_out": 0.25, "grasp_failed": 0.15},
    "multi_carrot": {"wrong_object": 0.55, "grasp_failed": 0.25, "timed_out": 0.2},
    "multi_plate": {"wrong_target": 0.5, "grasp_failed": 0.3, "timed_out": 0.2},
    "pepper": {"grasp_failed": 0.6, "timed_out": 0.4},
}
EARLY_STYLES = ("verbose", "paraphrase")


def _target_phrase(spec: Any) -> str:
    # The instruction's own words for the target ('stop sign', 'arrow up sign', 'plate').
    return spec.instruction.split(" on ", 1)[1] if " on " in spec.instruction else (
        spec.target.name)


def _noun(spec: Any) -> str:
    return "board" if spec.target.kind == "board" else spec.target.name.split()[-1]


def _where(position: str) -> str:
    return "in the middle" if position == "center" else f"on the {position}"


def command_for(spec: Any, style: str) -> str:
    """The command of one rewrite style for one episode."""
    t, s = spec.target, spec.source
    src = "carrot" if spec.family == "vl_think" else s.name
    noun = _noun(spec)
    if style == "raw":
        return spec.instruction
    if style == "verbose":
        return (f"could you please pick up the {src} from the table and carefully put it "
                f"down on top of the {_target_phrase(spec)}")
    if style == "paraphrase":
        return f"please pick up the {src} and place it onto the {_target_phrase(spec)}"
    if style == "colour":
        return f"put {src} on the {t.colour} {noun}"
    if style == "position":
        pos = "middle" if t.position == "center" else t.position
        return f"put {src} on the {pos} {noun}"
    if style == "colour_position":
        return f"put {src} on the {t.colour} {noun} {_where(t.position)}"
    if style == "shape_colour":
        return f"put {src} on the {t.colour} {t.shape if t.kind == 'board' else noun}"
    if style == "visual":
        return f"put {src} on the {t.description}"
    if style == "rename_object":
        where = ""
        if sum(i.kind == "object" for i in spec.items) > 1:
            where = f" {_where(s.position)}"
        return f"put the {s.description}{where} on the {t.name}"
    raise ValueError(f"unknown style {style!r}")


def style_weights(family: str, progress: float, trend: bool = True) -> dict[str, float]:
    """Mixture weights of the styles at training progress in [0, 1]."""
    u = progress if trend else 0.5
    styles = [k for k in SUCCESS[family] if k != "raw"]
    out = {}
    for st in styles:
        if st == "verbose":
            out[st] = 3.0 * (1 - u) ** 2 + 0.05
        elif st == "paraphrase":
            out[st] = 2.0 * (1 - u) + 0.1
        else:
            out[st] = 0.2 + 1.5 * u
    total = sum(out.values())
    return {k: v / total for k, v in out.items()}


def _flags(success: bool, mode: str | None) -> dict[str, bool]:
    # Flags consistent with grounder.rollout.failure_mode's reading of them.
    if success:
        return {"success": True, "success_any": True, "grasped_any": True,
                "consecutive_grasp": True, "on_wrong_target_any": False,
                "grasped_wrong_object": False}
    return {"success": False, "success_any": False,
            "grasped_any": mode != "grasp_failed",
            "consecutive_grasp": mode in ("timed_out", "wrong_target", "wrong_object"),
            "on_wrong_target_any": mode == "wrong_target",
            "grasped_wrong_object": mode == "wrong_object"}


def make_records(*, steps: int = 10, groups_per_step: int = 5, group_size: int = 4,
                 rollouts: int = 2, baseline_rollouts: int | None = None,
                 tasks: Sequence[str] = DEFAULT_TASKS, split: str = "train", seed: int = 0,
                 trend: bool = True, start_time: float = 1.7e9) -> list[dict[str, Any]]:
    """The records of a synthetic trainer log (see the module docstring).

    Args:
        steps: optimizer steps; ``groups_per_step`` episodes (groups) per step, each with
            ``group_size`` candidates rolled out ``rollouts`` times, plus the raw
            instruction rolled out ``baseline_rollouts`` (default ``rollouts``) times.
        tasks: suite tasks, cycled over groups.
        split: episode split of the specs.
        seed: the generator's seed (the log is a pure function of the arguments).
        trend: shift the style mixture with the step (False: a stationary mixture).
    """
    from grounder.envs import sample_spec, task_info

    rng = np.random.default_rng(seed)
    baseline_rollouts = rollouts if baseline_rollouts is None else baseline_rollouts
    records: list[dict[str, Any]] = []
    group = 0
    t = start_time
    for step in range(steps):
        progress = step / max(steps - 1, 1)
        for g in range(groups_per_step):
            task = tasks[(step * groups_per_step + g) % len(tasks)]
            family = task_info(task).family
            ep_seed = step * groups_per_step + g
            spec = sample_spec(task, ep_seed, split, task_info(task).default_start)
            spec_dict = spec.to_dict()
            fails = FAILURES.get(task, FAILURES.get(family, FAILURES["vl_think"]))
            modes, probs = list(fails), np.array(list(fails.values()))
            base = {"step": step, "group": group, "task": task, "family": family,
                    "episode_seed": ep_seed, "split": split, "start": spec.start,
                    "spec": spec_dict, "instruction": spec.instruction}

            def rollout_rows(style: str, extra: dict[str, Any], n: int,
                             probs=probs, modes=modes, family=family) -> list[dict[str, Any]]:
                nonlocal t
                p = SUCCESS[family][style]
                rows = []
                for r in range(n):
                    ok = bool(rng.random() < p)
                    mode = None if ok else modes[int(rng.choice(len(modes), p=probs / probs.sum()))]
                    t += float(rng.uniform(0.5, 2.0))
                    rows.append({**extra, "rollout": r,
                                 "sampling_seed": int(rng.integers(1 << 30)), **_flags(ok, mode),
                                 "steps": int(rng.integers(40, 120)), "value": float(ok),
                                 "time": round(t, 3)})
                return rows

            weights = style_weights(family, progress, trend)
            names, w = list(weights), np.array(list(weights.values()))
            seen: dict[str, int] = {}
            shared_rows: dict[int, list[dict[str, Any]]] = {}
            for c in range(group_size):
                style = names[int(rng.choice(len(names), p=w))]
                fallback = None
                # Early on the policy sometimes breaks the <answer> contract.
                if rng.random() < 0.08 * (1 - progress):
                    style, fallback = "raw", "instruction"
                command = command_for(spec, style)
                completion = (f"<think>The robot reads words literally; describe what it "
                              f"sees.</think>\n<answer>{command}</answer>"
                              if fallback is None else "I would tell the robot to do it.")
                extra = {**base, "candidate": c, "role": "candidate",
                         "completion": completion, "command": command,
                         "fallback": fallback, "shared_with": seen.get(command)}
                if command in seen:
                    # A candidate filter reuses the earlier identical candidate's rollouts.
                    rows = [{**r, **extra, "time": r["time"]} for r in shared_rows[seen[command]]]
                else:
                    rows = rollout_rows(style, extra, rollouts)
                    seen[command] = c
                    shared_rows[c] = rows
                reward = float(np.mean([r["value"] for r in rows]))
                for r in rows:
                    r["reward"] = reward
                records += rows
            records += [{**r, "reward": None} for r in rollout_rows(
                "raw", {**base, "candidate": -1, "role": "baseline", "completion": None,
                        "command": spec.instruction, "fallback": None, "shared_with": None},
                baseline_rollouts)]
            group += 1
    return records


def make_log(path: str | Path, *, truncate_last: bool = False, **kwargs: Any) -> Path:
    """Write :func:`make_records` (``kwargs``) as JSONL to ``path``; ``truncate_last`` cuts
    the last line in half, as a crash mid-write would. Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [json.dumps(r, sort_keys=True) for r in make_records(**kwargs)]
    if truncate_last and lines:
        lines[-1] = lines[-1][: len(lines[-1]) // 2]
    path.write_text("\n".join(lines) + ("" if truncate_last else "\n"), encoding="utf-8")
    return path
