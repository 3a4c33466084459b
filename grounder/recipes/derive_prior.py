"""``python -m grounder.recipes.derive_prior``: prior rules from the frozen VLA's own failures.

    python -m grounder.recipes.derive_prior --tasks vl_think,rl4vla --episodes 16 \\
        --out grounder/policy/priors/derived_embedded.json

Runs the frozen VLA with the benchmark's raw instructions on ``--episodes`` episodes per
task (``--split train`` by default: the prior must not peek at the evaluation split),
classifies every failure from the episode's ground truth and the rollout's flags
(:func:`grounder.rollout.failure_mode`) —

- ``wrong_target``: the source touched a non-target board / plate (``on_wrong_target_any``);
- ``wrong_object``: the robot grasped a distractor object (``grasped_wrong_object``);
- ``grasp_failed``: it never grasped the source (not ``grasped_any``);
- ``timed_out``: it held the source but never placed it —

and relates the failure rate to features of the instruction: an abstract symbol name
(the target is named by a concept, not by its colour or shape), a rare object name (a
test-split / unseen RL4VLA object), several similar items (a same-kind item sharing the
target's or source's colour or shape). A feature whose episodes fail markedly more
often than the others (same family), or whose episodes mostly fail with a large share of
grounding errors (wrong board / object), becomes a rule, worded by its failure mode. Output: a
JSON file (rules + the evidence table) and a ``.txt`` beside it with the rules alone;
the guided prompt reads either (``--prior-rules``). The reference implementation's
hand-written rules stay available as ``--prior-rules reference``.
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from grounder.args import ArgsError, EpisodeArgs, VLAArgs, WorkerArgs, arg, check_out_file
from grounder.envs.tasks import SPLITS

PROG = "python -m grounder.recipes.derive_prior"
FEATURES = ("abstract_symbol", "rare_object", "similar_items")

# Rule wording per (feature, dominant failure mode); the first matching entry is used.
RULES: dict[tuple[str, str], str] = {
    ("abstract_symbol", "wrong_target"): (
        "The robot does not know the names of symbols, signs or icons and then goes to the "
        "wrong board: name the destination by its colour and its place (left, middle or "
        "right) instead of the symbol's name."),
    ("abstract_symbol", "*"): (
        "The robot does not understand symbol or icon names: describe the destination by "
        "what it looks like (colour, shape) and where it is (left, middle, right)."),
    ("rare_object", "wrong_object"): (
        "The robot confuses uncommon object names with other objects: describe the object "
        "to pick by its colour and shape, and where it lies."),
    ("rare_object", "*"): (
        "The robot does not know uncommon object names and fails to pick them up: call the "
        "object by its colour and shape (for example 'the green long object')."),
    ("similar_items", "*"): (
        "When similar items are on the table the robot picks the wrong one: add the cue "
        "that singles out the one meant, usually its position (left, middle, right)."),
}
GENERAL_RULES = (
    "Keep the command to one short sentence in the words of a simple robot instruction "
    "('put the carrot on the red board on the left').",
)


DEFAULT_OUT = "grounder/policy/priors/derived_embedded.json"


@dataclass
class DeriveConfig(VLAArgs, WorkerArgs):
    """Arguments of ``derive_prior``: the frozen VLA and the workers (shared groups,
    :mod:`grounder.args`), the episodes and the rule thresholds."""

    tasks: str = arg("vl_think,rl4vla", "tasks / groups to run")
    episodes: int = arg(16, "episodes per task")
    seed: int = arg(0, "first episode seed")
    split: str = arg("train", "episode split (train: the prior must not see the evaluation "
                     "split)", choices=SPLITS)
    start: str = arg("auto", "auto (each task's default: grasped for VL-Think, pick for "
                     "RL4VLA), pick, grasped, or family=start pairs")
    contrast: bool = arg(True, "also run the ground-truth grounded command on the same "
                         "episodes (doubles the cost): a feature whose episodes it fixes by "
                         "margin becomes a rule (--no-contrast skips it)")
    margin: float = arg(0.15, "a feature becomes a rule when its failure rate exceeds the "
                        "rest's by this much")
    min_episodes: int = arg(4, "episodes a feature needs before it can become a rule")
    out: str = arg(DEFAULT_OUT, "output JSON (a .txt with the rules alone is written "
                   "beside it); a folder gets derived_embedded.json")

    def episode_args(self) -> EpisodeArgs:
        """The tasks and starts as the shared episode group reads them."""
        return EpisodeArgs(tasks=self.tasks, start=self.start, split=self.split)

    def out_path(self) -> Path:
        """The JSON written (``--out``, or ``derived_embedded.json`` in a folder ``--out``)."""
        out = Path(self.out)
        return out / Path(DEFAULT_OUT).name if out.is_dir() or self.out.endswith("/") else out

    def check(self) -> None:
        """Everything checkable before the VLA loads (raises :class:`ArgsError`)."""
        self.episode_args().task_names()
        self.episode_args().starts()
        if self.episodes < 1:
            raise ArgsError("--episodes must be >= 1")
        if self.seed < 0:
            raise ArgsError(f"--seed must be >= 0, got {self.seed}")
        if self.min_episodes < 1:
            raise ArgsError("--min-episodes must be >= 1")
        self.worker_backend()
        self.check_vla()
        check_out_file(self.out_path())


Config = DeriveConfig


# ---- classification and features ---------------------------------------------------------
def instruction_features(spec: Any) -> dict[str, bool]:
    """Features of the instruction in its scene (ground truth only)."""
    from grounder.envs import objects  # the catalogue: no simulator until a mesh is built

    t, s = spec.target, spec.source
    abstract = t.kind == "board" and not ({t.colour, t.shape} & set(t.name.lower().split()))
    train_names = {o.name for o in objects.objects_for_split("train")}
    rare = s.name.lower() in spec.instruction.lower() and s.name not in train_names and (
        s.name != "carrot")

    def similar(item: Any) -> bool:
        return any(i is not item and i.kind == item.kind and i.role != item.role and (
            i.colour == item.colour or i.shape == item.shape) for i in spec.items)

    return {"abstract_symbol": bool(abstract), "rare_object": bool(rare),
            "similar_items": similar(t) or similar(s)}


def derive_rules(rows: list[dict[str, Any]], margin: float = 0.15,
                 min_episodes: int = 4) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(rules, evidence) from per-episode rows with ``failure`` and the feature flags."""
    evidence = []
    rules: list[dict[str, Any]] = []
    for feat in FEATURES:
        with_f = [r for r in rows if r[feat]]
        # Compare within the families where the feature occurs: the families differ in
        # start and difficulty, which would otherwise swamp the feature's effect.
        families = {r.get("family") for r in with_f}
        without = [r for r in rows if not r[feat] and r.get("family") in families]

        def rate(group: list[dict]) -> float:
            return sum(r["failure"] is not None for r in group) / len(group) if group else 0.0

        modes = Counter(r["failure"] for r in with_f if r["failure"] is not None)
        contrast = [r["oracle_success"] for r in with_f if r.get("oracle_success") is not None]
        # How much a grounded command (colour + position, from the ground truth) fixes
        # these episodes: evidence that rewording, not the VLA's motor skill, is at fault.
        fix = (sum(contrast) / len(contrast) - (1 - rate(with_f))) if contrast else 0.0
        row = {"feature": feat, "episodes": len(with_f), "failure_rate": rate(with_f),
               "grounded_gain": fix,
               "episodes_without": len(without), "failure_rate_without": rate(without),
               "modes": dict(modes)}
        evidence.append(row)
        lift = row["failure_rate"] - (row["failure_rate_without"] if without else 0.0)
        # Second criterion: the feature's episodes mostly fail and a large share of those
        # failures are grounding errors (wrong board / wrong object) — language can fix
        # those even when every task fails often (a weak VLA shows little lift).
        grounding = modes["wrong_target"] + modes["wrong_object"]
        mostly_grounding = row["failure_rate"] >= 0.5 and grounding >= sum(modes.values()) / 3
        row["lift"] = lift
        row["grounding_share"] = grounding / sum(modes.values()) if modes else 0.0
        if len(with_f) >= min_episodes and modes and (
                lift >= margin or mostly_grounding or fix >= margin or (not without
                                                       and row["failure_rate"] >= 0.5)):
            dominant = modes.most_common(1)[0][0]
            if mostly_grounding and lift < margin:
                dominant = "wrong_target" if modes["wrong_target"] >= modes[
                    "wrong_object"] else "wrong_object"
            text = RULES.get((feat, dominant)) or RULES[(feat, "*")]
            rules.append({"rule": text, "feature": feat, "dominant_failure": dominant,
                          "failure_rate": round(row["failure_rate"], 3),
                          "failure_rate_without": round(row["failure_rate_without"], 3),
                          "episodes": len(with_f),
                          "grounded_gain": round(fix, 3),
                          "criterion": "lift" if lift >= margin else (
                              "grounded command fixes" if fix >= margin
                              else "grounding failures")})
    overall = Counter(r["failure"] for r in rows if r["failure"] is not None)
    if overall and overall.most_common(1)[0][0] == "grasp_failed" and not any(
            r["feature"] == "rare_object" for r in rules):
        rules.append({"rule": "The robot often misses the grasp: name the object plainly, by "
                              "its most common name or its colour and shape.",
                      "feature": "overall", "dominant_failure": "grasp_failed"})
    rules += [{"rule": g, "feature": "general"} for g in GENERAL_RULES]
    return rules, evidence


# ---- run -------------------------------------------------------------------------------
def derive(cfg: DeriveConfig) -> dict[str, Any]:
    """Run the episodes and write the rules; returns the JSON document.

    Raises:
        ArgsError: bad config (one line), before any work.
        grounder.vla.base.VLAError: the VLA does not load (nothing written).
    """
    import torch

    from grounder.envs import sample_spec, task_info
    from grounder.envs.language import oracle_command
    from grounder.rollout import RolloutConfig, RolloutEngine, failure_mode

    cfg.check()
    torch.set_num_threads(1)
    vla = cfg.build_vla()
    episodes = cfg.episode_args()
    starts = episodes.starts()
    specs = []
    for task in episodes.task_names():
        start = starts[task_info(task).family]
        specs += [sample_spec(task, cfg.seed + i, cfg.split, start)
                  for i in range(cfg.episodes)]
    backend, workers = cfg.worker_backend()
    with RolloutEngine(vla, RolloutConfig(workers=workers, backend=backend,
                                          max_steps=cfg.max_steps, progress=True)) as engine:
        results = engine.run(specs, [s.instruction for s in specs])
        oracle = engine.run(specs, [oracle_command(s) for s in specs]) if cfg.contrast else [
            None] * len(specs)
    rows = [{"task": r.spec.task, "family": r.spec.family, "seed": r.spec.seed,
             "oracle_success": None if o is None else bool(o.success),
             "instruction": r.spec.instruction,
             "failure": failure_mode(r), **instruction_features(r.spec)}
            for r, o in zip(results, oracle)]
    rules, evidence = derive_rules(rows, cfg.margin, cfg.min_episodes)
    doc = {"rules": rules, "evidence": evidence,
           "failure_modes": dict(Counter(r["failure"] or "success" for r in rows)),
           "per_task": {t: dict(Counter(r["failure"] or "success" for r in rows
                                        if r["task"] == t)) for t in dict.fromkeys(
                                            r["task"] for r in rows)},
           "episodes": len(rows), "rows": rows, "config": asdict(cfg), "vla": vla.describe().get(
               "checkpoint")}
    out = cfg.out_path()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    out.with_suffix(".txt").write_text("\n".join(f"- {r['rule']}" for r in rules) + "\n")
    return doc


run = derive


def _report(cfg: DeriveConfig, doc: dict[str, Any]) -> None:
    print(f"{doc['episodes']} episodes; outcomes {doc['failure_modes']}")
    for e in doc["evidence"]:
        print(f"  {e['feature']:<16} n={e['episodes']:<4} fail {100 * e['failure_rate']:5.1f}% "
              f"vs {100 * e['failure_rate_without']:5.1f}% without; grounded command "
              f"{100 * e['grounded_gain']:+.1f} pts; modes {e['modes']}")
    print("rules:\n" + "\n".join(f"- {r['rule']}" for r in doc["rules"]))
    print(f"wrote {cfg.out_path()}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2, nothing written)."""
    from grounder.args import cli_main
    from grounder.vla.base import VLAError

    return cli_main(DeriveConfig, derive, argv, PROG, __doc__, (VLAError,), _report)


if __name__ == "__main__":
    sys.exit(main())
