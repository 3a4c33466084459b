"""``python -m grounder.train``: GRPO for the command policy while the VLA stays frozen.

    python -m grounder.train --tasks vl_think --output_dir runs/train            # paper defaults
    python -m grounder.train --tasks vl_think --resume --output_dir runs/train   # continue
    accelerate launch -m grounder.train --vla remote --checkpoint ws://vla-host:8000 ...

Reads top to bottom: arguments (:class:`GrounderConfig`, TRL's ``GRPOConfig`` plus the
grounder's fields) → the frozen VLA and the rollout engine → the command policy (a VLM
with a LoRA adapter from PEFT) → the dataset (one row per training episode: prompt with
the first frame and the instruction, plus the episode spec) → TRL's ``GRPOTrainer`` with
:class:`RolloutReward` as its reward function → checkpoints, ``rollouts.jsonl``,
TensorBoard metrics and the final adapter (``<output_dir>/adapter``, loadable with
``PeftModel.from_pretrained``).

The trainer is TRL's, extended only through its arguments: the reward callable receives
each group's completions plus the dataset's ``spec`` / ``instruction`` / ``image``
columns, parses the ``<answer>`` of each completion (fallbacks counted), optionally asks
a *candidate filter* which candidates need no rollout of their own, rolls the commands
out with the rollout engine (and the raw instruction ``baseline_rollouts`` times on the
same episode), and returns the reward: by default the reference's *relative* reward,
``mean value of the command's rollouts − mean value of the baseline rollouts``, with a
rollout's value ``min(success + 0.1·grasped + 0.2·consecutive_grasp, 1)`` (the paper's reference implementation).

Every rollout is appended to ``<output_dir>/rollouts.jsonl`` (one JSON object per line,
flushed per record; the schema is :data:`LOG_FIELDS`). On ``--resume`` the run continues
from the last checkpoint and drops the log records of steps after it (they are redone),
so a crash loses at most one checkpoint interval and never leaves a torn log.
"""

from __future__ import annotations

import dataclasses
import json
import re
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

PROG = "python -m grounder.train"
RUN_FILE = "grounder_run.json"  # what a checkpoint was trained with (checked on resume)
LOG_FILE = "rollouts.jsonl"
ENGINE_LOG_FILE = "engine_rollouts.jsonl"  # the rollout engine's cache log
TIMINGS_FILE = "timings.csv"
# LoRA targets: the language model's attention and MLP projections, plus Qwen3.5's
# Gated-DeltaNet projections; never the vision tower, embeddings or lm_head.
LORA_TARGETS = (r".*language_model.*\.(q_proj|k_proj|v_proj|o_proj|gate_proj|up_proj|"
                r"down_proj|in_proj_qkv|in_proj_z|in_proj_a|in_proj_b|out_proj)")
LOG_FIELDS = (
    "step", "group", "candidate", "role", "task", "family", "episode_seed", "split", "start",
    "spec", "instruction", "completion", "command", "fallback", "rollout", "sampling_seed",
    "success", "success_any", "grasped_any", "consecutive_grasp", "on_wrong_target_any",
    "grasped_wrong_object", "steps", "value", "reward", "shared_with", "time",
)


@dataclass
class GrounderOptions:
    """The grounder's own options, and the ``GRPOConfig`` fields it gives the paper's
    values (what ``--help`` shows). Importing it needs neither TRL nor torch, so bad input
    is caught in about a second; :class:`GrounderConfig` adds the rest of TRL's fields.

    Paper defaults (the reference implementation's): lr 5e-6 cosine, warmup 0.05, weight decay 0.01,
    gradient accumulation 8 with one prompt per device step, grad clip 1.0, G = 8,
    KL beta 0.01, temperature 1.0, top_p 0.95, 1600 steps, a checkpoint every 400.
    """

    # ---- the world ----
    tasks: str = field(default="vl_think", metadata={
        "help": "Comma-separated task names and/or groups (vl_think, rl4vla)."})
    episodes: int = field(default=256, metadata={
        "help": "Training episodes per task (train split, episode seeds 0..N-1)."})
    start: str = field(default="auto", metadata={
        "help": "auto (grasped for VL-Think, pick for RL4VLA), pick or grasped."})
    vla: str = field(default="minivla", metadata={
        "help": "Frozen VLA backend: minivla, openvla, pi0, remote."})
    checkpoint: str | None = field(default=None, metadata={
        "help": "VLA checkpoint (minivla default: shipped weights; tiny = random-init); for "
                "--vla remote the server address ws://host:port."})
    vla_temperature: float = field(default=0.0, metadata={
        "help": "VLA action sampling temperature (0 = greedy: repeated rollouts of one "
                "command are identical, so keep rollouts_per_command 1)."})
    workers: str = field(default="2", metadata={
        "help": "Simulator workers: N processes, ray, ray:N or inline."})
    max_episode_steps: int | None = field(default=None, metadata={
        "help": "Cap on control steps per episode (default: the task's limit)."})
    env_factory: str = field(default="grounder.envs:make_env", metadata={
        "help": "module:callable building an env (tests use a simulator-free one)."})
    # ---- the command policy ----
    policy_model: str = field(default="embedded", metadata={
        "help": "Command-policy VLM: embedded (the shipped tiny grounder; embedded-v2, embedded-v1 "
                "earlier ones), tiny (random-init tiny Qwen2-VL), or a model name / path "
                "(Qwen/Qwen3.5-9B)."})
    prompt_set: str = field(default="guided", metadata={"help": "guided or simple."})
    thinking: bool | None = field(default=None, metadata={
        "help": "Let the policy reason in <think> first (adds the format reward); default: "
                "the policy model's own (on for the embedded grounder, trained to think)."})
    phrasing_fraction: float = field(default=0.0, metadata={
        "help": "Fraction of training episodes whose instruction (what the policy reads and "
                "the raw baseline sends) is reworded with the train phrasing split "
                "(grounder.envs.phrasing; disjoint from the evaluator's --phrasing heldout)."})
    phrasing_split: str = field(default="train", metadata={
        "help": "Phrasing split of the reworded episodes: train (12 templates, the shipped "
                "adapter's) or train_wide (train and more templates, noun phrases and "
                "synonyms; grounder.envs.phrasing.TRAIN_PHRASINGS)."})
    prior_rules: str | None = field(default=None, metadata={
        "help": "Prior rules of the guided prompt: derived, derived_v3, reference, none or "
                "a file; default: the policy model's own (those its warm start used), else "
                "derived."})
    lora_r: int = field(default=32, metadata={"help": "LoRA rank."})
    lora_alpha: int = field(default=64, metadata={"help": "LoRA alpha."})
    lora_dropout: float = field(default=0.05, metadata={"help": "LoRA dropout."})
    # ---- the reward ----
    reward: str = field(default="relative", metadata={
        "help": "relative (command minus raw-instruction baseline, the reference) or "
                "success (the command's own value)."})
    rollout_value: str = field(default="shaped", metadata={
        "help": "shaped (success + 0.1 grasped + 0.2 consecutive grasp, capped at 1; the "
                "reference) or success."})
    rollouts_per_command: int = field(default=1, metadata={
        "help": "Rollouts of each candidate command (reference VL-Think: 6 with a "
                "stochastic VLA)."})
    baseline_rollouts: int = field(default=1, metadata={
        "help": "Rollouts of the raw instruction per group (reference: 8 / 4)."})
    format_reward_weight: float = field(default=1.0, metadata={
        "help": "Weight of the format reward (used only with --thinking)."})
    candidate_filter: str | None = field(default=None, metadata={
        "help": "module:factory of a candidate filter, called as factory(vla); e.g. "
                "aliasing.filter:AliasingCandidateFilter."})
    # ---- the run ----
    resume: bool = field(default=False, metadata={
        "help": "Continue from the last checkpoint in output_dir."})
    # ---- GRPOConfig fields with the paper's defaults ----
    output_dir: str | None = field(default="runs/train", metadata={"help": "Output folder."})
    learning_rate: float = field(default=5e-6, metadata={"help": "AdamW learning rate."})
    lr_scheduler_type: str = field(default="cosine", metadata={"help": "LR schedule."})
    warmup_steps: float = field(default=0.05, metadata={
        "help": "Warm-up: steps, or a fraction of the run when < 1."})
    weight_decay: float = field(default=0.01, metadata={"help": "AdamW weight decay."})
    per_device_train_batch_size: int = field(default=1, metadata={
        "help": "Completions per device step."})
    gradient_accumulation_steps: int = field(default=8, metadata={
        "help": "Device steps per optimizer step."})
    num_generations: int | None = field(default=8, metadata={"help": "Group size G."})
    max_grad_norm: float = field(default=1.0, metadata={"help": "Gradient clip."})
    beta: float = field(default=0.01, metadata={"help": "KL coefficient."})
    temperature: float = field(default=1.0, metadata={"help": "Policy sampling temperature."})
    top_p: float = field(default=0.95, metadata={"help": "Policy nucleus sampling."})
    max_completion_length: int | None = field(default=48, metadata={
        "help": "Completion token budget (raise it with --thinking)."})
    max_steps: int = field(default=1600, metadata={"help": "Optimizer steps."})
    stop_at_step: int | None = field(default=None, metadata={
        "help": "End the run (checkpoint and adapter) at this step, keeping the learning-"
                "rate schedule of --max_steps (a run stopped at a time budget; a later "
                "--resume goes on); default: run to --max_steps."})
    save_steps: float = field(default=400, metadata={"help": "Checkpoint interval (steps)."})
    logging_steps: float = field(default=1, metadata={"help": "Log every N steps."})
    report_to: None | str | list[str] = field(default="tensorboard", metadata={
        "help": "Metric sinks (tensorboard, none, ...)."})
    # transformers 5 renamed gradient_checkpointing: setting the new name keeps the old one
    # from warning on every run; off, as small models run about 3x slower with it.
    activation_checkpointing: bool | None = field(default=False, metadata={
        "help": "Activation (gradient) checkpointing; default off: about 3x slower on "
                "small models."})
    gradient_checkpointing: bool | None = field(default=None, metadata={
        "help": "Deprecated alias of --activation_checkpointing (wins when given)."})
    bf16: bool | None = field(default=False, metadata={"help": "bf16 mixed precision."})
    dataloader_pin_memory: bool = field(default=False, metadata={
        "help": "Pin data-loader memory (the rows are small prompts and one image; off "
                "avoids the no-accelerator warning on CPU)."})


def _define_grounder_config() -> type:
    from trl import GRPOConfig

    @dataclass
    class GrounderConfig(GrounderOptions, GRPOConfig):
        """Arguments of ``grounder.train``: TRL's ``GRPOConfig`` (every field is a flag)
        with the paper's values as defaults, plus the grounder's own fields
        (:class:`GrounderOptions`)."""

        def __post_init__(self) -> None:
            if self.gradient_checkpointing is not None:  # the old name, given explicitly
                self.activation_checkpointing = self.gradient_checkpointing
            super().__post_init__()

    GrounderConfig.__module__, GrounderConfig.__qualname__ = __name__, "GrounderConfig"
    return GrounderConfig


def grounder_config_class() -> type:
    """:class:`GrounderConfig` (defined on first use: it subclasses TRL's ``GRPOConfig``,
    whose import takes seconds: transformers' trainer utilities, PEFT and torch)."""
    cls = globals().get("GrounderConfig")
    if cls is None:
        cls = globals()["GrounderConfig"] = _define_grounder_config()
    return cls


def __getattr__(name: str) -> Any:
    # ``from grounder.train import GrounderConfig`` / ``Config`` define the class lazily
    if name in ("GrounderConfig", "Config"):
        return grounder_config_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def trl_option_names() -> frozenset[str] | None:
    """The field names of TRL's ``GRPOConfig`` (with its bases), read from the installed
    sources without importing them; None when a class is not found where expected (then
    only the full parser decides). A test checks the set against ``dataclasses.fields``."""
    import ast
    import importlib.util

    names: set[str] = set()
    for module, cls_name in TRL_CONFIG_CLASSES:
        # the top package's spec only: find_spec of a submodule would import its parents
        package, *rest = module.split(".")
        spec = importlib.util.find_spec(package)
        if spec is None or not spec.submodule_search_locations:
            return None
        source = Path(spec.submodule_search_locations[0], *rest[:-1], rest[-1] + ".py")
        if not source.is_file():
            return None
        tree = ast.parse(source.read_text())
        body = next((node.body for node in tree.body
                     if isinstance(node, ast.ClassDef) and node.name == cls_name), None)
        if body is None:
            return None
        names |= {node.target.id for node in body
                  if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)}
    return frozenset(names)


# where GRPOConfig's fields are declared: the class and its dataclass bases
TRL_CONFIG_CLASSES = (("trl.trainer.grpo_config", "GRPOConfig"),
                      ("trl.trainer.base_config", "_BaseConfig"),
                      ("transformers.training_args", "TrainingArguments"))


class TrainInputError(ValueError):
    """Bad trainer input (one line, exit 2)."""


# ---- rewards -----------------------------------------------------------------------------
def rollout_value(result: Any, kind: str = "shaped") -> float:
    """The value of one rollout: ``success`` or the reference's shaped value."""
    if kind == "success":
        return float(result.success)
    return min(float(result.success) + 0.1 * result.grasped_any
               + 0.2 * result.consecutive_grasp, 1.0)


def completion_text(completion: Any) -> str:
    """The text of a TRL completion (a string, or a list of chat messages)."""
    if isinstance(completion, str):
        return completion
    if isinstance(completion, list):
        return "".join(m.get("content", "") if isinstance(m.get("content"), str) else
                       "".join(p.get("text", "") for p in m.get("content", []))
                       for m in completion if isinstance(m, dict))
    return str(completion)


class TrainLog:
    """``rollouts.jsonl``: one record per rollout, flushed per record.

    Opening with ``resume_step`` drops records of steps ``>= resume_step`` (redone by
    the resumed run) and any torn last line, rewriting the file atomically first.
    """

    def __init__(self, path: str | Path, resume_step: int | None = None) -> None:
        from grounder.rollout import RolloutLog

        self.path = Path(path)
        if resume_step is not None and self.path.exists():
            kept = [r for r in RolloutLog.read(self.path) if r.get("step", 0) < resume_step]
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text("".join(json.dumps(r, default=str) + "\n" for r in kept))
            tmp.replace(self.path)
        elif resume_step is None and self.path.exists():
            self.path.unlink()  # a fresh run starts a fresh log
        self._log = RolloutLog(self.path)
        # Groups are numbered across the run; a resumed run continues the numbering.
        self.next_group = 1 + max((r.get("group", -1) for r in RolloutLog.read(self.path)),
                                  default=-1)

    def append(self, record: dict[str, Any]) -> None:
        """Write one record."""
        self._log.append(record)

    def close(self) -> None:
        """Close the file."""
        self._log.close()


class RolloutReward:
    """TRL reward function: roll each completion's command out on its episode.

    Args:
        engine: a :class:`grounder.rollout.RolloutEngine` of the frozen VLA.
        num_generations: group size G (rows of one group share an episode).
        reward: ``relative`` (minus the raw-instruction baseline) or ``success``.
        value: per-rollout value, ``shaped`` or ``success`` (:func:`rollout_value`).
        rollouts_per_command / baseline_rollouts: rollouts per candidate / of the raw
            instruction per group.
        vla_sampling: the VLA samples (rollout r uses sampling seed ``seed + r``, the
            same for candidates and baseline: common random numbers); else greedy.
        candidate_filter: ``filter(first_frame, commands) -> [index | None]``: for each
            candidate, an earlier candidate whose rollouts it shares (no rollouts of its
            own), or None. A filter with a ``starts`` attribute (e.g. ``("pick",
            "grasped")``) gets the episode's first frame from each of those starts
            instead, stacked (F, H, W, 3).
        log: a :class:`TrainLog` (None: no log).
        thinking / max_tokens: the ``<answer>`` contract's settings (training mode).
        seed: base sampling seed of the VLA.
    """

    __name__ = "task_reward"  # TRL names the reward's metrics after this

    def __init__(self, engine: Any, *, num_generations: int, reward: str = "relative",
                 value: str = "shaped", rollouts_per_command: int = 1,
                 baseline_rollouts: int = 1, vla_sampling: bool = False,
                 candidate_filter: Callable[[Any, list[str]], list[int | None]] | None = None,
                 log: TrainLog | None = None, thinking: bool = False,
                 max_tokens: int | None = None, seed: int = 0) -> None:
        from grounder.policy.contract import FallbackCounter

        if reward not in ("relative", "success"):
            raise TrainInputError(f"unknown reward {reward!r}; choose relative or success")
        if value not in ("shaped", "success"):
            raise TrainInputError(f"unknown rollout value {value!r}; choose shaped or success")
        if rollouts_per_command < 1 or baseline_rollouts < (1 if reward == "relative" else 0):
            raise TrainInputError("rollouts_per_command must be >= 1 and baseline_rollouts "
                                  ">= 1 with the relative reward")
        self.engine, self.G = engine, num_generations
        self.reward, self.value = reward, value
        self.R, self.B = rollouts_per_command, baseline_rollouts
        self.vla_sampling, self.candidate_filter = vla_sampling, candidate_filter
        self.log, self.thinking, self.max_tokens, self.seed = log, thinking, max_tokens, seed
        self.counter = FallbackCounter()
        self.requested = 0  # rollouts the groups asked for (G·R + B each)
        self.filtered = 0  # of those, skipped because a filter shared another's rollouts
        self.simulated = 0  # of the rest, actually simulated (not cache hits)
        self.groups = 0
        self.last_call: dict[str, float] = {}
        self._filter_frames: dict[str, Any] = {}  # episode -> frames the filter asked for

    def filter_frames(self, spec: Any, frame: Any) -> Any:
        """What the candidate filter judges on: the training row's ``frame``, or, for a
        filter with ``starts``, the episode's first frame from each start (simulated once
        per episode, then cached)."""
        starts = getattr(self.candidate_filter, "starts", None)
        if not starts:
            return frame
        key = json.dumps(spec.to_dict(), sort_keys=True)
        if key not in self._filter_frames:
            self._filter_frames[key] = self.engine.first_frames(
                [dataclasses.replace(spec, start=s) for s in starts])
        return self._filter_frames[key]

    def _seeds(self, n: int) -> list[int | None]:
        return [self.seed + r if self.vla_sampling else None for r in range(n)]

    def __call__(self, prompts: Sequence[Any], completions: Sequence[Any], *,
                 spec: Sequence[str], instruction: Sequence[str],
                 image: Sequence[Any] | None = None, trainer_state: Any = None,
                 log_metric: Callable[[str, float], None] | None = None,
                 **_: Any) -> list[float]:
        """Rewards for one generation batch (``len(completions)`` = k·G)."""
        import numpy as np
        import torch

        from grounder.envs.spec import EpisodeSpec
        from grounder.policy.contract import approx_tokens, parse_completion

        t0 = time.perf_counter()
        step = int(getattr(trainer_state, "global_step", 0) or 0)
        texts = [completion_text(c) for c in completions]
        parsed = [self.counter.add(parse_completion(t, ins, mode="train", thinking=self.thinking,
                                                    max_tokens=self.max_tokens))
                  for t, ins in zip(texts, instruction)]
        commands = [p.command for p in parsed]
        groups = group_rows(spec)
        jobs: list[tuple[Any, str, int | None]] = []
        owners: list[tuple[str, int, int]] = []  # ("cand", row, r) / ("base", group, r)
        links: dict[int, int] = {}  # row -> row whose rollouts it shares
        specs = {}
        for g, idx in enumerate(groups):
            ep = specs[g] = EpisodeSpec.from_dict(json.loads(spec[idx[0]]))
            cands = [commands[i] for i in idx]
            shared = [None] * len(idx)
            if self.candidate_filter is not None:
                frame = np.asarray(image[idx[0]]) if image is not None else None
                shared = list(self.candidate_filter(self.filter_frames(ep, frame), cands))
            for k, i in enumerate(idx):
                if shared[k] is not None:
                    links[i] = idx[shared[k]]
                    continue
                for r, s in enumerate(self._seeds(self.R)):
                    jobs.append((ep, commands[i], s))
                    owners.append(("cand", i, r))
            for r, s in enumerate(self._seeds(self.B)):
                jobs.append((ep, instruction[idx[0]], s))
                owners.append(("base", g, r))
        misses0 = self.engine.stats.misses
        # An in-process VLA may draw from torch's global generator; fork it so the
        # policy's sampling and dropout do not depend on which rollouts were cache hits
        # (a resumed run replays cached ones).
        with torch.random.fork_rng():
            results = self.engine.run([j[0] for j in jobs], [j[1] for j in jobs],
                                      [j[2] for j in jobs]) if jobs else []
        simulated = self.engine.stats.misses - misses0
        per_row: dict[int, list[Any]] = {}
        per_group: dict[int, list[Any]] = {}
        for (kind, key, _), res in zip(owners, results):
            (per_row if kind == "cand" else per_group).setdefault(key, []).append(res)
        for i, j in links.items():
            per_row[i] = per_row[j]
        rewards: list[float] = []
        baseline = {g: float(np.mean([rollout_value(r, self.value) for r in rs]))
                    for g, rs in per_group.items()}
        for g, idx in enumerate(groups):
            for i in idx:
                mean = float(np.mean([rollout_value(r, self.value) for r in per_row[i]]))
                rewards.append(quantize(mean - baseline[g] if self.reward == "relative"
                                        else mean))
        # ---- accounting, log, metrics ----
        n_req = sum(len(idx) * self.R + self.B for idx in groups)
        self.requested += n_req
        self.filtered += len(links) * self.R
        self.simulated += simulated
        first_group = self.groups
        self.groups += len(groups)
        if self.log is not None:
            now = time.time()
            for g, idx in enumerate(groups):
                ep = specs[g]
                common = {"step": step, "group": first_group + g, "task": ep.task,
                          "family": ep.family, "episode_seed": ep.seed, "split": ep.split,
                          "start": ep.start, "spec": ep.to_dict(),
                          "instruction": instruction[idx[0]], "time": now}
                for k, i in enumerate(idx):
                    for r, res in enumerate(per_row[i]):
                        self.log.append({**common, "candidate": k, "role": "candidate",
                                         "completion": texts[i], "command": commands[i],
                                         "fallback": parsed[i].fallback, "rollout": r,
                                         **_outcome(res, self.value), "reward": rewards[i],
                                         "shared_with": (links[i] - idx[0]) if i in links
                                         else None})
                for r, res in enumerate(per_group.get(g, [])):
                    self.log.append({**common, "candidate": -1, "role": "baseline",
                                     "completion": None, "command": res.command,
                                     "fallback": None, "rollout": r,
                                     **_outcome(res, self.value), "reward": None,
                                     "shared_with": None})
        seconds = time.perf_counter() - t0
        cand_success = [float(r.success) for i in range(len(texts)) for r in per_row[i]]
        metrics = {
            "grounder/success": float(np.mean(cand_success)) if cand_success else 0.0,
            "grounder/baseline_success": float(np.mean([r.success for rs in per_group.values()
                                                        for r in rs])) if per_group else 0.0,
            "grounder/fallback_rate": float(np.mean([p.fallback is not None for p in parsed])),
            "grounder/command_words": float(np.mean([len(c.split()) for c in commands])),
            "grounder/command_tokens": float(np.mean([len(approx_tokens(c)) for c in commands])),
            "rollouts/requested": float(n_req),
            "rollouts/filtered": float(len(links) * self.R),
            "rollouts/simulated": float(simulated),
            "time/rollouts": seconds,
        }
        self.last_call = {**metrics, "step": step, "end": time.perf_counter()}
        if log_metric is not None:
            for name, v in metrics.items():
                log_metric(name, v)
        return rewards


def quantize(reward: float) -> float:
    """Round to a multiple of 2**-10 (error <= 5e-4).

    TRL computes group means and stds in float32; 0.3 - 1.0 is not exact there, so a group
    of equal rewards would get a std of ~1e-7 and advantages of ~1e-3 instead of 0. On a
    dyadic grid the sums are exact: equal rewards give exactly zero std and advantage.
    """
    return round(reward * 1024) / 1024


def group_rows(spec: Sequence[str]) -> list[list[int]]:
    """Row indices of each group: runs of consecutive rows with the same episode.

    TRL's sampler puts a group's G rows next to each other; under several processes a
    group may be split between them, so groups are found by episode, not by counting G.
    """
    groups: list[list[int]] = []
    for i, s in enumerate(spec):
        if groups and spec[groups[-1][0]] == s:
            groups[-1].append(i)
        else:
            groups.append([i])
    return groups


def _outcome(res: Any, value: str) -> dict[str, Any]:
    return {"sampling_seed": res.sampling_seed, "success": bool(res.success),
            "success_any": bool(res.success_any), "grasped_any": bool(res.grasped_any),
            "consecutive_grasp": bool(res.consecutive_grasp),
            "on_wrong_target_any": bool(res.on_wrong_target_any),
            "grasped_wrong_object": bool(res.grasped_wrong_object), "steps": int(res.steps),
            "value": rollout_value(res, value)}


def format_reward(completions: Sequence[Any], **_: Any) -> list[float]:
    """1 for ``<think>…</think>\\n\\n<answer>…</answer>``, else 0 (thinking on)."""
    from grounder.policy.contract import is_well_formed

    return [float(is_well_formed(completion_text(c), thinking=True)) for c in completions]


# ---- pieces ------------------------------------------------------------------------------
def lora_config(cfg: GrounderOptions) -> Any:
    """PEFT LoRA on the language model's projections (:data:`LORA_TARGETS`)."""
    from peft import LoraConfig

    return LoraConfig(r=cfg.lora_r, lora_alpha=cfg.lora_alpha, lora_dropout=cfg.lora_dropout,
                      target_modules=LORA_TARGETS, task_type="CAUSAL_LM")


def load_candidate_filter(path: str | None, vla: Any) -> Callable | None:
    """``module:factory`` -> ``factory(vla)`` (None stays None)."""
    if not path:
        return None
    import importlib

    module, _, attr = path.partition(":")
    try:
        factory = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError):
        raise TrainInputError(f"cannot import candidate filter {path!r}; use module:factory"
                              ) from None
    return factory(vla)


def episode_schedule(n: int, total: int, seed: int) -> list[int]:
    """The order episodes are trained in: ``total`` indices, a fresh permutation of
    ``range(n)`` per epoch, seeded.

    The schedule is fixed up front (and TRL's own shuffling is turned off) so that a run
    resumed from a checkpoint sees exactly the episodes the uninterrupted run would have:
    a sampler's random state is not restored across a resume.
    """
    import numpy as np

    out: list[int] = []
    epoch = 0
    while len(out) < total:
        out += np.random.default_rng([seed, epoch]).permutation(n).tolist()
        epoch += 1
    return out[:total]


def build_dataset(cfg: GrounderOptions, engine: Any, policy: Any) -> Any:
    """The training rows in schedule order (:func:`episode_schedule`), one per prompt:
    ``prompt`` (chat messages), ``image`` (first frame), ``spec`` (JSON),
    ``instruction``, ``task``."""
    import numpy as np
    from datasets import Dataset
    from PIL import Image

    from grounder.args import EpisodeArgs
    from grounder.envs import sample_spec, task_info
    from grounder.envs.phrasing import phrase_spec

    starts = EpisodeArgs(start=cfg.start).starts()
    specs = [sample_spec(t, i, "train", starts[task_info(t).family])
             for t in _tasks(cfg) for i in range(cfg.episodes)]
    if cfg.phrasing_fraction > 0:  # which episodes are reworded: fixed by the seed
        reword = np.random.default_rng([cfg.seed, 1]).random(len(specs)) < cfg.phrasing_fraction
        specs = [phrase_spec(s, cfg.phrasing_split) if r else s
                 for s, r in zip(specs, reword)]
    frames = engine.first_frames(specs)
    rows = [{"prompt": policy.messages(s.instruction), "image": Image.fromarray(f),
             "spec": json.dumps(s.to_dict()), "instruction": s.instruction, "task": s.task}
            for s, f in zip(specs, frames)]
    prompts_per_step = (cfg.per_device_train_batch_size * cfg.gradient_accumulation_steps
                        * max(cfg.world_size, 1) // cfg.num_generations)
    order = episode_schedule(len(rows), cfg.max_steps * prompts_per_step, cfg.seed)
    return Dataset.from_list([rows[i] for i in order])


def _tasks(cfg: GrounderOptions) -> tuple[str, ...]:
    from grounder.args import check_tasks

    return check_tasks(cfg.tasks, error=TrainInputError)


def name_base_model(adapter: Path, policy_model: str) -> None:
    """Record the base model in a saved LoRA adapter by its ``--policy_model`` name, not by
    the folder it was loaded from (PEFT writes that path, a machine's absolute one for the
    embedded grounder, into ``adapter_config.json`` and a generated model card). The
    adapter loads onto the base the grounder builds itself, so the name is what a clone
    on another machine can use; the model card, which only repeats the path, is dropped."""
    config_path = adapter / "adapter_config.json"
    config = json.loads(config_path.read_text())
    config["base_model_name_or_path"] = policy_model
    config_path.write_text(json.dumps(config, indent=2) + "\n")
    (adapter / "README.md").unlink(missing_ok=True)


def run_identity(cfg: GrounderOptions) -> dict[str, Any]:
    """What a checkpoint depends on; a resume with a different identity is refused (keys
    a run from before they were recorded lacks are not checked)."""
    return {"policy_model": cfg.policy_model, "vla": cfg.vla, "checkpoint": cfg.checkpoint,
            "tasks": cfg.tasks, "prompt_set": cfg.prompt_set, "thinking": cfg.thinking,
            "lora_r": cfg.lora_r, "prior_rules": cfg.prior_rules, "episodes": cfg.episodes,
            "phrasing_fraction": cfg.phrasing_fraction,
            "phrasing_split": cfg.phrasing_split, "seed": cfg.seed}


def check_config(cfg: GrounderOptions) -> str | None:
    """Validate before heavy work; returns the checkpoint to resume from (or None).

    Raises:
        TrainInputError: one line.
    """
    from grounder.args import (
        ArgsError,
        EpisodeArgs,
        VLAArgs,
        WorkerArgs,
        check_out_dir,
        check_prior_rules,
    )
    from grounder.policy.prompts import PROMPT_SETS
    from grounder.policy.vlm import default_prior_rules, default_thinking

    if cfg.thinking is None:
        cfg.thinking = default_thinking(cfg.policy_model)
    if cfg.prior_rules is None:
        cfg.prior_rules = default_prior_rules(cfg.policy_model)

    _tasks(cfg)
    if cfg.episodes < 1:
        raise TrainInputError("the dataset has no episodes: --episodes must be >= 1")
    if cfg.max_steps < 1:
        raise TrainInputError(f"--max_steps must be >= 1, got {cfg.max_steps}")
    if cfg.stop_at_step is not None and not 1 <= cfg.stop_at_step <= cfg.max_steps:
        raise TrainInputError(f"--stop_at_step must be in [1, --max_steps], got "
                              f"{cfg.stop_at_step}")
    if not 0.0 <= cfg.phrasing_fraction <= 1.0:
        raise TrainInputError(f"--phrasing_fraction must be in [0, 1], got "
                              f"{cfg.phrasing_fraction}")
    from grounder.envs.phrasing import TRAIN_PHRASINGS

    if cfg.phrasing_split not in TRAIN_PHRASINGS:
        raise TrainInputError(f"--phrasing_split must be one of {', '.join(TRAIN_PHRASINGS)}, "
                              f"got {cfg.phrasing_split!r}")
    try:
        EpisodeArgs(start=cfg.start).starts()
        WorkerArgs(workers=cfg.workers).worker_backend()
        VLAArgs(vla=cfg.vla, checkpoint=cfg.checkpoint).check_vla()
        check_out_dir(cfg.output_dir, "--output_dir")
    except ArgsError as err:
        raise TrainInputError(str(err)) from None
    if cfg.prompt_set not in PROMPT_SETS:
        raise TrainInputError(f"unknown prompt set {cfg.prompt_set!r}; choose "
                              f"{', '.join(PROMPT_SETS)}")
    check_prior_rules(cfg.prior_rules, TrainInputError)
    if cfg.policy_model not in ("embedded", "tiny") and cfg.policy_model.startswith(
            (".", "/")) and not Path(cfg.policy_model).exists():
        raise TrainInputError(f"no policy model at {cfg.policy_model}")
    G = cfg.num_generations or 8
    batch = cfg.per_device_train_batch_size * cfg.gradient_accumulation_steps
    if G < 2 or batch % G:
        raise TrainInputError(f"per_device_train_batch_size x gradient_accumulation_steps "
                              f"({batch}) must be a multiple of num_generations ({G}) >= 2")
    # Build the reward's settings once, so bad values fail here and not mid-run.
    RolloutReward(None, num_generations=G, reward=cfg.reward, value=cfg.rollout_value,
                  rollouts_per_command=cfg.rollouts_per_command,
                  baseline_rollouts=cfg.baseline_rollouts)
    out = Path(cfg.output_dir)
    if not cfg.resume:
        return None
    last = last_complete_checkpoint(out)
    if last is None:
        raise TrainInputError(f"--resume: no checkpoint to resume in {out} (a complete "
                              "checkpoint-* folder, with trainer_state.json)")
    run_file = out / RUN_FILE
    if run_file.is_file():
        saved = json.loads(run_file.read_text()).get("identity", {})
        diff = {k: (saved[k], v) for k, v in run_identity(cfg).items()
                if k in saved and saved[k] != v}
        if diff:
            k, (a, b) = next(iter(diff.items()))
            raise TrainInputError(f"--resume: {last} was trained with {k}={a!r}, not {b!r} "
                                  "(a checkpoint from another model or setup)")
    return last


def last_complete_checkpoint(output_dir: str | Path) -> str | None:
    """The newest ``checkpoint-N`` folder that holds its ``trainer_state.json`` (a folder
    without one was torn by an interrupted save and cannot be resumed from), or None."""
    out = Path(output_dir)
    if not out.is_dir():
        return None
    steps = []
    for folder in out.glob("checkpoint-*"):
        tail = folder.name.rsplit("-", 1)[-1]
        if tail.isdigit() and (folder / "trainer_state.json").is_file():
            steps.append((int(tail), folder))
    return str(max(steps)[1]) if steps else None


ACCOUNTING_FILE = "rollout_accounting.json"
ACCOUNTING_KEYS = ("requested", "filtered", "simulated")


class AccountingSaver:
    """Writes the run's counters (rollouts requested / filtered / simulated, the parse
    outcomes, the rollout engine's counters) into every checkpoint, so that a resumed
    run's ``rollout_accounting.json`` counts the whole run, not only the part after the
    resume."""

    def __init__(self, reward: RolloutReward, output_dir: Path,
                 offset: dict[str, Any] | None = None,
                 engine_stats: Any | None = None) -> None:
        self.reward, self.output_dir, self.engine_stats = reward, output_dir, engine_stats
        offset = offset or {}
        self.offset = {k: int(offset.get(k, 0)) for k in ACCOUNTING_KEYS}
        self.offset_fallbacks = {k: int(v) for k, v in offset.get("fallbacks", {}).items()}
        self.offset_engine = offset.get("engine", {})  # hit_rate in it is derived: not summed

    @staticmethod
    def read_offset(checkpoint: str | None) -> dict[str, Any]:
        """The counters saved in ``checkpoint`` (empty when none were saved)."""
        path = Path(checkpoint) / ACCOUNTING_FILE if checkpoint else None
        return json.loads(path.read_text()) if path and path.is_file() else {}

    def totals(self) -> dict[str, Any]:
        """Counters of the whole run so far (a resume adds the checkpoint's)."""
        out: dict[str, Any] = {k: self.offset[k] + int(getattr(self.reward, k))
                               for k in ACCOUNTING_KEYS}
        fallbacks = Counter(self.offset_fallbacks)
        fallbacks.update(self.reward.counter.as_dict())
        out["fallbacks"] = dict(fallbacks)
        if self.engine_stats is not None:
            # summed into the stats' own class, so its derived fields (hit_rate) derive again
            now = dataclasses.asdict(self.engine_stats)
            out["engine"] = type(self.engine_stats)(
                **{k: self.offset_engine.get(k, 0) + v for k, v in now.items()}).as_dict()
        return out

    def as_callback(self) -> Any:
        """The ``TrainerCallback`` to pass to the trainer."""
        from transformers import TrainerCallback

        saver = self

        class _Callback(TrainerCallback):
            def on_save(self, args, state, control, **kw):
                folder = saver.output_dir / f"checkpoint-{state.global_step}"
                if folder.is_dir():
                    (folder / ACCOUNTING_FILE).write_text(json.dumps(saver.totals()))

        return _Callback()


def stop_at(step: int | None) -> list[Any]:
    """A trainer callback that ends training after optimizer step ``step`` (saving a
    checkpoint there), or none."""
    if step is None:
        return []
    from transformers import TrainerCallback

    class _StopAt(TrainerCallback):
        def on_step_end(self, args, state, control, **kw):
            if state.global_step >= step:
                control.should_save = control.should_training_stop = True

    return [_StopAt()]


class StepTimer:
    """A ``transformers`` callback that seeds every optimizer step and times it.

    Seeding: at the start of step ``k`` the torch / numpy / Python generators are reset
    from ``(seed, k)``, so the step's sampled commands and dropout masks depend only on
    the seed, the step and the weights — a run resumed from a checkpoint redoes the
    following steps exactly (the generators' states otherwise drift on resume).
    Timing: each step's wall time split into generation / rollouts / update, appended to
    ``timings.csv``.
    """

    def __init__(self, reward: RolloutReward, path: Path, seed: int = 0) -> None:
        self.reward, self.path, self.seed = reward, path, seed
        self._t0 = 0.0

    def as_callback(self) -> Any:
        """The ``TrainerCallback`` to pass to the trainer."""
        from transformers import TrainerCallback

        timer = self

        class _Callback(TrainerCallback):
            def on_step_begin(self, args, state, control, **kw):
                from transformers import set_seed

                set_seed(timer.seed * 100_003 + state.global_step)
                timer._t0 = time.perf_counter()

            def on_step_end(self, args, state, control, **kw):
                timer.record(state.global_step)

        return _Callback()

    def record(self, step: int) -> None:
        """Write one row (rollouts = the reward call; generation = before it)."""
        end = time.perf_counter()
        last = self.reward.last_call
        if not last or last.get("end", 0) < self._t0:
            return  # the step reused an earlier generation batch
        rollouts = last["time/rollouts"]
        reward_start = last["end"] - rollouts
        new = not self.path.exists()
        with open(self.path, "a") as fh:
            if new:
                fh.write("step,generation_s,rollouts_s,update_s,total_s\n")
            fh.write(f"{step},{reward_start - self._t0:.3f},{rollouts:.3f},"
                     f"{end - last['end']:.3f},{end - self._t0:.3f}\n")


def make_processor(policy: Any) -> Any:
    """The multimodal processor TRL needs (``processing_class``)."""
    if policy.processor is not None:
        return policy.processor
    from grounder.policy.processor import image_text_processor

    return image_text_processor(policy.tokenizer, policy.image_processor)


# ---- main --------------------------------------------------------------------------------
def train(cfg: GrounderOptions, resume_from: str | None = None,
          callbacks: Sequence[Any] = ()) -> dict[str, Any]:
    """Run GRPO; returns ``{"trainer", "reward", "adapter", ...accounting}``. Writes under
    ``output_dir``. ``callbacks``: extra ``transformers`` trainer callbacks."""
    import torch
    from trl import GRPOTrainer

    from grounder.policy import PolicyConfig, load_policy, token_limit
    from grounder.policy.vlm import PLACEHOLDERS
    from grounder.rollout import RolloutConfig, RolloutEngine, parse_workers
    from grounder.vla.base import load_vla

    torch.set_num_threads(1)
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    resume_step = int(resume_from.rstrip("/").rsplit("-", 1)[-1]) if resume_from else None

    # 1. the frozen VLA and the rollout engine
    vla = load_vla(cfg.vla, cfg.checkpoint)
    backend, workers = parse_workers(cfg.workers)
    engine = RolloutEngine(vla, RolloutConfig(
        workers=workers, backend=backend, temperature=cfg.vla_temperature,
        max_steps=cfg.max_episode_steps, env_factory=cfg.env_factory,
        log_path=str(out / ENGINE_LOG_FILE)))

    # 2. the command policy; TRL wraps it with the LoRA adapter
    tiny = cfg.policy_model == "tiny"
    policy = load_policy(PolicyConfig(model=cfg.policy_model, tiny=tiny,
                                      prompt_set=cfg.prompt_set, thinking=cfg.thinking,
                                      prior_rules=cfg.prior_rules, vla_name=cfg.vla,
                                      mode="train", seed=cfg.seed))
    vocab = policy.tokenizer.get_vocab()
    suppress = [vocab[t] for t in PLACEHOLDERS if t in vocab]
    cfg.generation_kwargs = {**(cfg.generation_kwargs or {}), "suppress_tokens": suppress}

    # 3. the dataset: one row per training episode
    dataset = build_dataset(cfg, engine, policy)

    cfg.shuffle_dataset = False  # the schedule is already shuffled, per epoch

    # 4. rewards, log, candidate filter
    log = TrainLog(out / LOG_FILE, resume_step=resume_step)
    reward = RolloutReward(
        engine, num_generations=cfg.num_generations, reward=cfg.reward,
        value=cfg.rollout_value, rollouts_per_command=cfg.rollouts_per_command,
        baseline_rollouts=cfg.baseline_rollouts, vla_sampling=cfg.vla_temperature > 0,
        candidate_filter=load_candidate_filter(cfg.candidate_filter, vla), log=log,
        thinking=cfg.thinking, max_tokens=token_limit(cfg.vla), seed=cfg.seed)
    reward.groups = log.next_group
    reward_funcs: list[Any] = [reward]
    if cfg.thinking:
        reward_funcs.append(format_reward)
        cfg.reward_weights = [1.0, cfg.format_reward_weight]
    (out / RUN_FILE).write_text(json.dumps(
        {"identity": run_identity(cfg), "policy": policy.describe(),
         "vla": vla.describe(), "episodes": len(dataset),
         "config": {k: v for k, v in dataclasses.asdict(cfg).items()
                    if isinstance(v, (str, int, float, bool, type(None)))}},
        indent=2, default=str))
    if resume_step is None and (out / TIMINGS_FILE).exists():
        (out / TIMINGS_FILE).unlink()
    timer = StepTimer(reward, out / TIMINGS_FILE, cfg.seed)
    accounting = AccountingSaver(reward, out, AccountingSaver.read_offset(resume_from),
                                 engine.stats)

    # 5. TRL's trainer, unchanged
    trainer = GRPOTrainer(model=policy.model, reward_funcs=reward_funcs, args=cfg,
                          train_dataset=dataset, processing_class=make_processor(policy),
                          peft_config=lora_config(cfg),
                          callbacks=[timer.as_callback(), accounting.as_callback(),
                                     *stop_at(cfg.stop_at_step), *callbacks])
    try:
        trainer.train(resume_from_checkpoint=resume_from)
        adapter = out / "adapter"
        trainer.save_model(str(adapter))
        name_base_model(adapter, cfg.policy_model)
        (adapter / "grounder_policy.json").write_text(json.dumps(
            {"policy_model": cfg.policy_model, "prompt_set": cfg.prompt_set,
             "thinking": cfg.thinking, "prior_rules": cfg.prior_rules, "vla": cfg.vla,
             "tasks": cfg.tasks, "steps": trainer.state.global_step}, indent=2))
    finally:
        log.close()
        engine.close()
    summary = {**accounting.totals(), "groups": reward.groups}
    (out / ACCOUNTING_FILE).write_text(json.dumps(summary, indent=2))
    return {"trainer": trainer, "reward": reward, "adapter": out / "adapter", **summary}


def _print_short_help() -> None:
    import argparse

    from grounder.args import build_parser

    parser = build_parser(GrounderOptions, PROG, __doc__)
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    trl_names = trl_option_names()
    n_rest = len(trl_names - {f.name for f in dataclasses.fields(GrounderOptions)}) \
        if trl_names else "The other"
    parser.epilog = (f"{n_rest} more options of TRL's GRPOConfig (logging, precision, "
                     f"generation, ...): {PROG} --help-all")
    parser.print_help()


def _early_check(argv: list[str]) -> None:
    """Bad input that needs no TRL (unknown flags, bad values of the grounder's options):
    one line and exit 2 in about a second, before TRL's import. The full parse decides
    everything else (and everything, when ``--config`` brings a YAML file)."""
    from grounder.args import build_parser, exit_with_error

    if any(a == "--config" or a.startswith("--config=") for a in argv):
        return
    parser = build_parser(GrounderOptions, PROG)
    options, rest = parser.parse_known_args(argv)  # argparse's own type errors exit 2 here
    known = trl_option_names()
    if known is not None:
        spelled = {n.replace("_", "-") for n in known | {"help_all"}}
        unknown, in_unknown = [], False
        for token in rest:
            if not token.startswith("-"):
                if in_unknown:  # the unknown flag's values, as argparse reports them
                    unknown.append(token)
                continue
            name = token.split("=", 1)[0].lstrip("-").replace("_", "-")
            bare = name[3:] if name.startswith("no-") else name
            # a prefix of a field's flag is accepted too (argparse's abbreviations)
            in_unknown = not any(f.startswith(name) or f.startswith(bare) for f in spelled)
            if in_unknown:
                unknown.append(token)
        if unknown:
            exit_with_error(PROG, "unrecognized arguments: " + " ".join(unknown))
    if not rest:  # only the grounder's options: their checks need no TRL either
        try:
            check_config(options)
        except TrainInputError as err:
            exit_with_error(PROG, str(err))


def parse_args(argv: list[str] | None = None) -> tuple[GrounderOptions, str | None]:
    """Parse (:func:`grounder.args.build_parser` on TRL's parser: every config field is a
    flag, ``--config`` reads a YAML file) and check; exit 2 with one line
    on bad input. ``--help`` lists the grounder's options, ``--help-all`` every field."""
    from grounder.args import build_parser, exit_with_error

    argv = list(sys.argv[1:] if argv is None else argv)
    if "--help-all" in argv:
        argv = ["--help"]
    elif "-h" in argv or "--help" in argv:
        _print_short_help()
        sys.exit(0)
    else:
        _early_check(argv)
    from trl import TrlParser

    # the one builder, on TRL's parser (its --config YAML files)
    parser = build_parser(grounder_config_class(), PROG, __doc__.split("\n\n")[0],
                          base=TrlParser)
    try:
        (cfg,) = parser.parse_args_and_config(argv)
        return cfg, check_config(cfg)
    except (TrainInputError, ValueError) as err:  # GRPOConfig validates in __post_init__
        message = str(err).strip()
        unused = re.match(r"Some specified arguments are not used by the HfArgumentParser: "
                          r"\[(.*)\]", message)
        if unused:
            message = "unrecognized arguments: " + " ".join(
                a.strip().strip("'\"") for a in unused.group(1).split(","))
        exit_with_error(PROG, message)




def run(cfg: GrounderOptions, callbacks: Sequence[Any] = ()) -> dict[str, Any]:
    """Check ``cfg`` (raises :class:`TrainInputError`) and train (see :func:`train`)."""
    return train(cfg, check_config(cfg), callbacks)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    cfg, resume_from = parse_args(argv)
    from grounder.policy import PolicyLoadError
    from grounder.vla.base import VLAError

    if resume_from:
        print(f"resuming from {resume_from}", file=sys.stderr)
    try:
        result = train(cfg, resume_from)
    except (VLAError, PolicyLoadError, TrainInputError, OSError) as err:
        print(f"{PROG}: error: {str(err).splitlines()[0]}", file=sys.stderr)
        return 2
    print(f"adapter: {result['adapter']}; rollouts requested {result['requested']}, "
          f"filtered {result['filtered']}, simulated {result['simulated']}; "
          f"{result['fallbacks'].get('total', 0)} completions, "
          f"{sum(v for k, v in result['fallbacks'].items() if k not in ('total', 'answer', 'truncated'))}"
          " fallbacks")
    return 0


if __name__ == "__main__":
    sys.exit(main())
