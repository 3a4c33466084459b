"""``python -m grounder.evaluate``: success tables of the frozen VLA under each command policy.

    python -m grounder.evaluate --tasks vl_think --policies raw,prior,simple,oracle \\
        --seeds 0,1,2 --episodes 64 --out runs/eval

For every task, evaluation seed ``s`` and policy, ``--episodes`` episodes (episode seeds
``10000*s + i`` of ``--split``) are rolled out by the rollout engine, each under the one
command the policy wrote for it. Policies (``--policies``, comma-separated; the registry
grows with later issues — ``grounder``, ``textgrad``, ``gepa``):

- ``raw``: the benchmark's instruction (the paper's "orig");
- ``prior``: the command policy with the guided prompt, untrained ("w/o GRPO");
- ``simple``: the command policy with the generic prompt ("no reasoning");
- ``oracle``: a command built from the ground truth (the ceiling of language-space
  optimisation);
- ``grounder``: the GRPO-trained command policy (``--policy-adapter`` or the shipped
  adapter; its base model and prompt come from the adapter's ``grounder_policy.json``);
- ``truth:<dims>``: the language-following profile of the VLA. Commands built from the
  ground truth that name the target (and in RL4VLA the source object) by ``<dims>`` only:
  ``colour``, ``shape``, ``place``, ``colour+shape``, ``colour+place``, ``description``,
  ``name`` or ``concept`` (:func:`grounder.envs.language.truth_command`). An episode whose
  scene those dimensions cannot single the target out of is not run: the table's notes
  count it (``truth:shape n/a 12/30``) and its cell averages the episodes that ran.

Writes under ``--out``, per family (``vl_think``, ``rl4vla``): ``table_{family}.csv`` /
``.md`` (rows = tasks + average, columns = policies, cells = success % mean ± std over
seeds, plus a ``notes`` column with each policy's ``<answer>`` fallback counts) and
``table_{family}.png`` (bars) and ``heatmap_{family}.png`` (policy x task); and ``episodes.csv`` (one row per rollout), ``rollouts.jsonl``
(the engine's log), ``eval.json`` (config, engine stats, timings). Final-step success by
default; ``--metric any_step`` counts success at any step. VL-Think tasks start from
``grasped`` and RL4VLA from ``pick`` by default (as the shipped MiniVLA is trained);
``--start`` overrides (``pick``, ``grasped`` or ``vl_think=pick,rl4vla=pick``).

``--phrasing heldout`` words every episode's instruction (what ``raw`` sends and what the
command policies read) with phrasings and synonyms never used in training
(:mod:`grounder.envs.phrasing`), drawn from the episode's seed; the scenes and the ground
truth (``oracle``, ``truth:*``) are those of the default ``--phrasing suite``, the
benchmark's own instructions. ``episodes.csv`` has a ``phrasing`` column, the markdown
tables and ``eval.json`` name it, and ``benchmarks/merge_evals.py`` refuses to merge
folders of different phrasings.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from grounder.args import (
    ArgsError,
    EpisodeArgs,
    VLAArgs,
    WorkerArgs,
    arg,
    check_out_dir,
    check_prior_rules,
)
from grounder.policy.sources import CommandSource  # its home (baselines subclass it too)

PROG = "python -m grounder.evaluate"
METRICS = {"final": "success", "any_step": "success_any"}


@dataclass
class EvalConfig(VLAArgs, EpisodeArgs, WorkerArgs):
    """Arguments of ``grounder.evaluate``: the VLA, the episodes and the workers (shared
    groups, :mod:`grounder.args`) plus the policies and their models."""

    policies: str = arg("raw,prior,simple,oracle", "comma-separated command policies: raw, "
                        "prior, simple, oracle, grounder, textgrad, gepa, truth:<dims> "
                        "(dims: colour, shape, place, colour+shape, colour+place, "
                        "description, name, concept)")
    metric: str = arg("final", "final (final-step success) or any_step")
    policy_model: str = arg("embedded", "command-policy VLM: embedded (the shipped tiny "
                            "grounder; embedded-v2, embedded-v1 earlier ones), tiny (random-init tiny "
                            "Qwen2-VL), tiny-qwen2_5_vl, "
                            "or a model name / path (Qwen/Qwen3.5-9B for real use)")
    policy_adapter: str | None = arg(None, "LoRA adapter of the grounder policy (a folder "
                                     "written by grounder.train) used on every task; "
                                     "default: each task family's shipped adapter; prior "
                                     "and simple never use it")
    prior_rules: str | None = arg(None, "prior rules in the guided prompt: derived, "
                                  "derived_v3, reference, none, or a rules file (default: "
                                  "the policy model's own, those its warm start used; "
                                  "else derived)")
    thinking: bool | None = arg(None, "let the command policy reason in <think> before "
                                "answering (default: the policy model's own; on for the "
                                "shipped embedded grounder)")
    policy_temperature: float = arg(0.6, "command-policy sampling temperature (paper: 0.6, "
                                    "top_p 0.95, top_k 20)")
    policy_batch: int = arg(8, "instructions per command-policy generate call")
    tag_grammar: bool = arg(True, "decode the command policy with its tags kept in order "
                            "(<think>, </think>, <answer>, </answer>); false: as it "
                            "writes them freely")
    baselines_dir: str | None = arg(None, "folder of the optimised commands of the textgrad "
                                    "/ gepa policies (python -m grounder.baselines.optimize "
                                    "--out DIR)")
    out: str = arg("runs/eval", "output folder")


Config = EvalConfig


class EvalInputError(ArgsError):
    """Bad evaluator input (one line, exit 2)."""


# ---- policies ----------------------------------------------------------------------------
class RawPolicy(CommandSource):
    """The benchmark's instruction, unchanged."""

    name = "raw"

    def commands(self, specs: Sequence[Any], frames: Any, seed: int) -> list[str]:
        return [s.instruction for s in specs]


class OraclePolicy(CommandSource):
    """Colour + position of the target (and source) from the ground truth."""

    name = "oracle"

    def commands(self, specs: Sequence[Any], frames: Any, seed: int) -> list[str]:
        from grounder.envs.language import oracle_command

        return [oracle_command(s) for s in specs]


class TruthPolicy(CommandSource):
    """Ground-truth commands that use only some grounding dimensions (the profile)."""

    def __init__(self, dims: str) -> None:
        from grounder.envs.language import parse_dimensions

        self.dims = parse_dimensions(dims)
        self.name = f"truth:{dims}"

    def commands(self, specs: Sequence[Any], frames: Any, seed: int) -> list[str | None]:
        from grounder.envs.language import truth_command

        return [truth_command(s, self.dims) for s in specs]

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "dimensions": list(self.dims)}


TRUTH_PREFIX = "truth:"


class VLMPolicy(CommandSource):
    """The command policy (``grounder.policy``) with one prompt set.

    Each episode's command depends on the evaluation seed and the episode (its
    instruction and first frame) only: every ``--policy-batch`` chunk is generated with
    the same ``seed`` and :meth:`~grounder.policy.vlm.CommandPolicy.generate` samples each
    row with its own generator, so neither the batch size nor the episodes batched
    together change a command.
    """

    needs_frames = True

    def __init__(self, cfg: EvalConfig, prompt_set: str, name: str,
                 adapter: str | None = None) -> None:
        from grounder.policy import PolicyConfig, load_policy
        from grounder.policy.vlm import model_fields

        self.name = name
        # With an adapter, load_policy takes its base model and prompt from the adapter.
        self.policy = load_policy(PolicyConfig(
            **model_fields(cfg.policy_model), adapter=adapter, prompt_set=prompt_set,
            thinking=cfg.thinking, prior_rules=cfg.prior_rules, vla_name=cfg.vla,
            temperature=cfg.policy_temperature, tag_grammar=cfg.tag_grammar))
        self.batch = cfg.policy_batch
        self._last: list[str | None] = []

    def commands(self, specs: Sequence[Any], frames: Any, seed: int) -> list[str]:
        out, kinds = [], []
        for lo in range(0, len(specs), self.batch):
            chunk = specs[lo: lo + self.batch]
            gen = self.policy.generate(frames[lo: lo + self.batch],
                                       [s.instruction for s in chunk], seed=seed)
            out += [g.command for g in gen]
            kinds += [g.parsed.fallback for g in gen]
        self._last = kinds
        return out

    def fallbacks(self) -> list[str | None] | None:
        return self._last

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, **self.policy.describe(),
                "fallbacks": self.policy.counter.as_dict()}


_POLICIES: dict[str, str | Callable[[EvalConfig], CommandSource]] = {
    "raw": lambda cfg: RawPolicy(),
    "oracle": lambda cfg: OraclePolicy(),
    "prior": lambda cfg: VLMPolicy(cfg, "guided", "prior"),
    "simple": lambda cfg: VLMPolicy(cfg, "simple", "simple"),
    # The GRPO-trained grounder: --policy-adapter on every task, else each task family's
    # shipped adapter.
    "grounder": lambda cfg: (VLMPolicy(cfg, "guided", "grounder", adapter=cfg.policy_adapter)
                             if cfg.policy_adapter else ShippedGrounderPolicy(cfg)),
    "textgrad": "grounder.baselines.textgrad_adapter:eval_policy",
    "gepa": "grounder.baselines.gepa_adapter:eval_policy",
}


class ShippedGrounderPolicy(CommandSource):
    """The ``grounder`` policy without ``--policy-adapter``: each episode gets the adapter
    GRPO trained on its task family (:func:`shipped_adapter`), loaded when that family's
    first episodes come."""

    name = "grounder"
    needs_frames = True

    def __init__(self, cfg: EvalConfig) -> None:
        self.cfg = cfg
        self.by_family: dict[str, VLMPolicy] = {}
        self._last: list[str | None] | None = None

    def commands(self, specs: Sequence[Any], frames: Any, seed: int) -> list[str]:
        from grounder.envs import task_info

        families = {task_info(s.task).family for s in specs}
        if len(families) != 1:  # the evaluator asks one task at a time
            raise ValueError(f"one family per call, got {sorted(families)}")
        family = families.pop()
        if family not in self.by_family:
            self.by_family[family] = VLMPolicy(self.cfg, "guided", self.name,
                                               adapter=str(shipped_adapter(family)))
        policy = self.by_family[family]
        out = policy.commands(specs, frames, seed)
        self._last = policy.fallbacks()
        return out

    def fallbacks(self) -> list[str | None] | None:
        return self._last

    def describe(self) -> dict[str, Any]:
        return {"name": self.name,
                "by_family": {f: p.describe() for f, p in self.by_family.items()}}


def shipped_adapter(family: str = "vl_think") -> Path:
    """The LoRA adapter GRPO trained on ``family``'s tasks in the embedded world (MiniVLA),
    shipped in the package (:data:`grounder.policy.vlm.SHIPPED_ADAPTERS`)."""
    from grounder.policy.vlm import SHIPPED_ADAPTERS

    return SHIPPED_ADAPTERS[family]


def register_policy(name: str, factory: str | Callable[[EvalConfig], CommandSource]) -> None:
    """Add a policy (a factory of the config, or a lazy ``"module:attr"`` path)."""
    _POLICIES[name] = factory


def available_policies() -> tuple[str, ...]:
    """Names ``--policies`` accepts (plus ``truth:<dims>``)."""
    return tuple(_POLICIES)


def check_policy_name(name: str) -> None:
    """Raise :class:`EvalInputError` (one line) unless ``name`` is a known policy."""
    if name.startswith(TRUTH_PREFIX):
        from grounder.envs.language import UnknownDimensionError, parse_dimensions

        try:
            parse_dimensions(name[len(TRUTH_PREFIX):])
        except UnknownDimensionError as err:
            raise EvalInputError(str(err)) from None
    elif name not in _POLICIES:
        raise EvalInputError(f"unknown policy {name!r}; choose from "
                             f"{', '.join(available_policies())}, truth:<dims>")


def make_policy(name: str, cfg: EvalConfig) -> CommandSource:
    """Build a registered policy (raises :class:`EvalInputError` on an unknown name)."""
    check_policy_name(name)
    if name.startswith(TRUTH_PREFIX):
        return TruthPolicy(name[len(TRUTH_PREFIX):])
    factory = _POLICIES[name]
    if isinstance(factory, str):
        import importlib

        module, attr = factory.split(":")
        factory = getattr(importlib.import_module(module), attr)
    return factory(cfg)


# ---- input checks ------------------------------------------------------------------------
def resolve_starts(text: str) -> dict[str, str]:
    """``--start`` -> {family: start} (raises :class:`EvalInputError`)."""
    try:
        return EpisodeArgs(start=text).starts()
    except ArgsError as err:
        raise EvalInputError(str(err)) from None


def check_policy_model(policy_model: str) -> None:
    """Raise :class:`EvalInputError` (one line) when ``--policy_model`` names an embedded
    grounder that is not there or a local folder that does not exist."""
    from grounder.policy.vlm import EMBEDDED_MODELS

    if policy_model in EMBEDDED_MODELS:
        folder = EMBEDDED_MODELS[policy_model]
        if not (folder / "model.safetensors").is_file():
            raise EvalInputError(f"no embedded grounder at {folder}; train it with "
                                 "python -m grounder.recipes.warm_start, or pass --policy-model")
    elif not policy_model.startswith("tiny"):
        if policy_model.startswith((".", "/")) and not Path(policy_model).exists():
            raise EvalInputError(f"no policy model at {policy_model}")


def check_config(cfg: EvalConfig) -> dict[str, Any]:
    """Validate everything checkable before heavy work; returns the resolved pieces.

    Raises:
        EvalInputError: one line.
    """
    try:
        cfg.check_episodes()
        cfg.check_vla()
        backend, workers = cfg.worker_backend()
        check_out_dir(cfg.out)
    except ArgsError as err:
        raise EvalInputError(str(err)) from None
    tasks, seeds = cfg.task_names(), cfg.seed_list()
    policies = [p.strip() for p in cfg.policies.split(",") if p.strip()]
    if not policies:
        raise EvalInputError("no policy given")
    for p in policies:
        check_policy_name(p)
    if cfg.metric not in METRICS:
        raise EvalInputError(f"unknown metric {cfg.metric!r}; choose final or any_step")
    needs_vlm = any(p in ("prior", "simple") for p in policies)
    if needs_vlm:
        check_policy_model(cfg.policy_model)
    if cfg.policy_adapter is not None and not Path(cfg.policy_adapter).is_dir():
        raise EvalInputError(f"no policy adapter at {cfg.policy_adapter}")
    if "grounder" in policies and cfg.policy_adapter is None:
        from grounder.envs import task_info

        for family in dict.fromkeys(task_info(t).family for t in tasks):
            folder = shipped_adapter(family)
            if not (folder / "adapter_config.json").is_file():
                raise EvalInputError(f"no trained grounder adapter at {folder}; pass "
                                     "--policy-adapter DIR (written by python -m "
                                     "grounder.train)")
    if cfg.prior_rules is None:
        from grounder.policy.vlm import default_prior_rules

        cfg.prior_rules = default_prior_rules(cfg.policy_model)
    if needs_vlm or cfg.prior_rules:
        check_prior_rules(cfg.prior_rules, EvalInputError)
    baselines = [p for p in policies if p in ("textgrad", "gepa")]
    if baselines:
        from grounder.baselines.policy import BaselineFileError, check_baseline_commands

        specs = [spec for t in tasks for s in seeds for spec in cfg.episode_specs(t, s)]
        try:
            for p in baselines:
                check_baseline_commands(cfg.baselines_dir, p, specs)
        except BaselineFileError as err:
            raise EvalInputError(str(err)) from None
    return {"tasks": tasks, "policies": policies, "seeds": seeds,
            "starts": resolve_starts(cfg.start), "backend": backend, "workers": workers}


def parse_args(argv: list[str] | None = None) -> tuple[EvalConfig, dict[str, Any]]:
    """Parse and check arguments (exit 2 with one line on bad input)."""
    from grounder.args import parse_resolved

    return parse_resolved(EvalConfig, argv, PROG, __doc__, check_config, (EvalInputError,))


# ---- tables ------------------------------------------------------------------------------
EPISODE_KEY = ["family", "task", "eval_seed", "episode"]
"""The ``episodes.csv`` columns that name one episode, the same for every policy on it."""


def policy_rows(episodes: Any, policy: str, source: Path) -> Any:
    """``policy``'s rows of an ``episodes.csv`` frame read from ``source``; ValueError (one
    line) when it has none."""
    rows = episodes[episodes.policy == policy]
    if rows.empty:
        raise ValueError(f"no {policy!r} rows in {source}")
    return rows


def episode_set(rows: Any) -> set[tuple]:
    """The episodes (:data:`EPISODE_KEY` tuples) that ``rows`` of ``episodes.csv`` cover:
    columns of one table must cover the same set."""
    return set(map(tuple, rows[EPISODE_KEY].values))


def summarize(df: Any, metric: str = "final") -> dict[str, Any]:
    """Per family: a table (rows tasks + ``average``, columns policies, cells
    ``mean ± std`` of success % over seeds, plus ``notes``), the numeric frame,
    ``per_seed`` (success % per task x policy x seed) and ``seed_average`` (per policy x
    seed, the mean over tasks: what the ``average`` row's spread is over).

    ``df`` has one row per rollout: family, task, policy, eval_seed, success,
    success_any, fallback.
    """
    import pandas as pd

    col = METRICS[metric]
    out: dict[str, Any] = {}
    for family, fam in df.groupby("family", sort=False):
        policies = list(dict.fromkeys(fam.policy))
        tasks = list(dict.fromkeys(fam.task))
        ran = fam[fam.command.notna()] if "command" in fam else fam
        per_seed = ran.groupby(["task", "policy", "eval_seed"])[col].mean().mul(100)
        avg = per_seed.groupby(["policy", "eval_seed"]).mean()
        stats = per_seed.groupby(["task", "policy"]).agg(["mean", "std"])
        avg_stats = avg.groupby("policy").agg(["mean", "std"])
        rows, numeric = [], []
        for task in [*tasks, "average"]:
            row: dict[str, Any] = {"task": task}
            for pol in policies:
                key = pol if task == "average" else (task, pol)
                src = avg_stats if task == "average" else stats
                m, s = src.loc[key] if key in src.index else (float("nan"), float("nan"))
                n_seeds = int(fam[fam.policy == pol].eval_seed.nunique())
                row[pol] = _cell(m, s, n_seeds)
                numeric.append({"task": task, "policy": pol, "mean": m, "std": s})
            sub = fam if task == "average" else fam[fam.task == task]
            row["notes"] = _notes(sub)
            rows.append(row)
        out[family] = {"table": pd.DataFrame(rows).set_index("task"),
                       "numeric": pd.DataFrame(numeric), "per_seed": per_seed.reset_index(),
                       "seed_average": avg.reset_index()}
    return out


def _cell(mean: float, std: float, n_seeds: int) -> str:
    """``mean ± std`` over seeds; the mean alone for one seed; ``n/a`` when nothing ran."""
    import math

    if math.isnan(mean):
        return "n/a"
    if n_seeds < 2 or math.isnan(std):
        return f"{mean:.1f}"
    return f"{mean:.1f} ± {std:.1f}"


def _notes(sub: Any) -> str:
    """Fallback counts of the policies that have an ``<answer>`` contract, and the
    episodes a ``truth:`` policy could not name the target in."""
    parts = []
    if "command" in sub:
        for pol, g in sub.groupby("policy", sort=False):
            n_missing = int(g.command.isna().sum())
            if n_missing:
                parts.append(f"{pol} n/a {n_missing}/{len(g)}")
    for pol, g in sub.groupby("policy", sort=False):
        contract = g[g.contract.astype(bool)] if "contract" in g else g.iloc[:0]
        if contract.empty:
            continue
        kinds = contract.fallback.dropna().value_counts()
        detail = ", ".join(f"{k} {v}" for k, v in kinds.items())
        parts.append(f"{pol}: fallbacks {int(kinds.sum())}/{len(contract)}"
                     + (f" ({detail})" if detail else ""))
    return "; ".join(parts)


def write_tables(summary: dict[str, Any], out: Path, metric: str,
                 phrasing: str = "suite") -> None:
    """CSV + markdown + a seaborn figure per family; the markdown's title and the
    figures name the instruction ``phrasing`` (:mod:`grounder.envs.phrasing`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import seaborn as sns

    for family, s in summary.items():
        table = s["table"]
        table.to_csv(out / f"table_{family}.csv")
        (out / f"table_{family}.md").write_text(
            f"Success % ({metric}-step, mean ± std over seeds), {family}, "
            f"{phrasing} phrasing\n\n"
            + table.to_markdown() + "\n")
        per_seed = s["per_seed"]
        col = per_seed.columns[-1]
        fig, ax = plt.subplots(figsize=(1.2 + 1.1 * per_seed.task.nunique(), 4))
        sns.barplot(data=per_seed, x="task", y=col, hue="policy", errorbar="sd", ax=ax,
                    hue_order=list(dict.fromkeys(s["numeric"].policy)))
        ax.set(ylabel=f"success % ({metric})", ylim=(0, 100),
               title=family if phrasing == "suite" else f"{family} ({phrasing} phrasing)")
        ax.tick_params(axis="x", rotation=30)
        fig.tight_layout()
        fig.savefig(out / f"table_{family}.png", dpi=120)
        plt.close(fig)
        grid = (s["numeric"][s["numeric"].task != "average"]
                .pivot(index="policy", columns="task", values="mean")
                .reindex(index=list(dict.fromkeys(s["numeric"].policy))))
        fig, ax = plt.subplots(figsize=(1.6 + 0.9 * grid.shape[1], 1.2 + 0.45 * grid.shape[0]))
        sns.heatmap(grid, annot=True, fmt=".0f", vmin=0, vmax=100, cmap="viridis",
                    cbar_kws={"label": f"success % ({metric})"}, ax=ax)
        ax.set(title=f"{family}: success by command policy"
               + ("" if phrasing == "suite" else f" ({phrasing} phrasing)"),
               xlabel="", ylabel="")
        fig.tight_layout()
        fig.savefig(out / f"heatmap_{family}.png", dpi=120)
        plt.close(fig)


# ---- main --------------------------------------------------------------------------------
def evaluate(cfg: EvalConfig, resolved: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run the evaluation; returns ``{"episodes": DataFrame, "summary": ..., "stats": ...}``
    and writes the outputs under ``cfg.out``."""
    import pandas as pd
    import torch

    from grounder.envs import task_info
    from grounder.rollout import RolloutConfig, RolloutEngine
    torch.set_num_threads(1)
    resolved = resolved or check_config(cfg)
    t0 = time.perf_counter()
    vla = cfg.build_vla()
    sources = {p: make_policy(p, cfg) for p in resolved["policies"]}
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    engine_cfg = RolloutConfig(workers=resolved["workers"], backend=resolved["backend"],
                               max_steps=cfg.max_steps, log_path=str(out / "rollouts.jsonl"),
                               progress=True)
    rows: list[dict[str, Any]] = []
    jobs: list[tuple[dict[str, Any], Any, str]] = []
    skipped: list[dict[str, Any]] = []
    with RolloutEngine(vla, engine_cfg) as engine:
        needs_frames = any(s.needs_frames for s in sources.values())
        for task in resolved["tasks"]:
            family = task_info(task).family
            start = resolved["starts"][family]
            for seed in resolved["seeds"]:
                specs = cfg.episode_specs(task, seed)
                frames = engine.first_frames(specs) if needs_frames else None
                for name, source in sources.items():
                    commands = source.commands(specs, frames, seed)
                    kinds = source.fallbacks()
                    for i, (spec, command) in enumerate(zip(specs, commands)):
                        row = {"family": family, "task": task, "start": start,
                               "phrasing": cfg.phrasing, "eval_seed": seed,
                               "episode": spec.seed, "policy": name,
                               "command": command, "contract": kinds is not None,
                               "fallback": None if kinds is None else kinds[i]}
                        row["order"] = len(jobs) + len(skipped)  # keeps policy order
                        if command is None:  # the policy cannot name the target here
                            skipped.append(row)
                        else:
                            jobs.append((row, spec, command))
        # One engine call over everything: the VLA batches across tasks and policies,
        # and identical (episode, command) pairs (e.g. raw == simple) run once.
        results = engine.run([j[1] for j in jobs], [j[2] for j in jobs])
        stats = engine.stats.as_dict()
    for (row, _, _), r in zip(jobs, results):
        rows.append({**row, "success": r.success, "success_any": r.success_any,
                     "grasped_any": r.grasped_any, "wrong_target": r.on_wrong_target_any,
                     "wrong_object": r.grasped_wrong_object, "steps": r.steps})
    rows += [{**row, "command": None} for row in skipped]  # success etc. stay NaN
    df = pd.DataFrame(rows).sort_values("order", kind="stable").drop(columns="order")
    df = df.reset_index(drop=True)
    df.to_csv(out / "episodes.csv", index=False)
    summary = summarize(df, cfg.metric)
    write_tables(summary, out, cfg.metric, cfg.phrasing)
    meta = {"config": asdict(cfg), "resolved": {k: list(v) if isinstance(v, tuple) else v
                                                for k, v in resolved.items()},
            "engine": stats, "vla": vla.describe(),
            "policies": {k: s.describe() for k, s in sources.items()},
            "seconds": time.perf_counter() - t0}
    (out / "eval.json").write_text(json.dumps(meta, indent=2, default=str))
    return {"episodes": df, "summary": summary, "stats": stats}


def run(cfg: EvalConfig) -> dict[str, Any]:
    """Check ``cfg`` and evaluate (see :func:`evaluate`)."""
    return evaluate(cfg)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    cfg, resolved = parse_args(argv)
    from grounder.vla.base import VLAError

    try:
        result = evaluate(cfg, resolved)
    except (VLAError, OSError) as err:
        print(f"{PROG}: error: {str(err).splitlines()[0]}", file=sys.stderr)
        return 2
    for family, s in result["summary"].items():
        print(f"\n== {family} (success %, {cfg.metric}-step, mean ± std over seeds, "
              f"{cfg.phrasing} phrasing) ==")
        print(s["table"].to_string())
    st = result["stats"]
    print(f"\nrollouts {st['requested']}: cache hits {st['hits']}, misses {st['misses']}, "
          f"worker restarts {st['restarts']}; outputs in {cfg.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
