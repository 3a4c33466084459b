"""``python -m grounder.baselines.optimize``: TextGrad / GEPA commands under an episode budget.

    python -m grounder.baselines.optimize --method gepa --tasks vl_think \\
        --budget-episodes 1024 --granularity template --reflection-lm embedded \\
        --out runs/baselines

Optimises the command text of every key (``--granularity``: ``template`` = one command
template per task, its ``{target}`` / ``{object}`` filled from the episode's instruction;
``instruction`` = one command per distinct instruction; ``episode`` = one command per
episode, i.e. per-instance optimisation) with the language-space method ``--method``,
scored by rollouts of the frozen VLA on ``--split`` episodes (train by default; the
evaluator's test split stays unseen). ``--budget-episodes`` counts every rollout
requested from the rollout engine, cache hits included (as GRPO's budget does); it is
shared over the keys (each key gets an equal share of what is left when it starts) and
the run stops when it is spent — ``used <= budget`` always.

Writes under ``--out`` (``M`` = the method): ``M_commands.json`` (the optimised text per
key, its measured success on the key's validation episodes, proposals and garbage
counts, episodes used, config — what ``python -m grounder.evaluate --policies M
--baselines-dir DIR`` reads), ``M_history.csv`` (one row per metric call or proposal
event), ``M_history.png`` (best validation success vs episodes used), ``M_rollouts.jsonl``
(the rollout engine's log) and the method's own logs (``M_logs/``).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from grounder.args import ArgsError, EpisodeArgs, VLAArgs, WorkerArgs, arg, check_out_dir

PROG = "python -m grounder.baselines.optimize"
METHODS = {"textgrad": "grounder.baselines.textgrad_adapter:optimize_key",
           "gepa": "grounder.baselines.gepa_adapter:optimize_key"}


@dataclass
class SearchArgs:
    """One language-space search: its tasks, rollout budget, granularity, reflection LM,
    episodes per key and seed (what ``benchmarks/language_baselines.py`` gives each
    method)."""

    tasks: str = arg("vl_think", "comma-separated task names and/or groups (vl_think, rl4vla)")
    budget_episodes: int = arg(1024, "rollouts one method's run may request (cache hits "
                               "count, as in GRPO's budget)")
    granularity: str = arg("template", "what one optimised text covers: template (per task), "
                           "instruction, or episode")
    reflection_lm: str = arg("embedded", "reflection LM: embedded (the shipped tiny "
                             "grounder), tiny (random-init), a local model folder / cached hub "
                             "name, or openai:URL:MODEL")
    episodes: int = arg(8, "training episodes per key (episode granularity: episodes = keys "
                        "per task)")
    val_episodes: int = arg(4, "validation episodes per key (same split, other seeds; "
                            "ignored for episode)")
    minibatch: int = arg(3, "episodes per optimisation step (TextGrad's batch, GEPA's "
                         "reflection minibatch)")
    seed: int = arg(0, "seed of the methods (minibatch order, GEPA's RNG) and of the "
                    "reflection LM")


@dataclass
class OptimizeConfig(SearchArgs, VLAArgs, WorkerArgs):
    """Arguments of ``grounder.baselines.optimize``: the VLA and the workers (shared groups,
    :mod:`grounder.args`), the search (:class:`SearchArgs`) plus the method, its episodes'
    split and start, and the reflection LM's sampling."""

    method: str = arg("gepa", "language-space optimiser: textgrad or gepa",
                      choices=tuple(METHODS))
    out: str = arg("runs/baselines", "output folder")
    split: str = arg("train", "split of the optimisation episodes (test only with "
                     "--granularity episode)")
    first_seed: int = arg(0, "first episode seed of the optimisation episodes")
    start: str = arg("auto", "auto (grasped for VL-Think, pick for RL4VLA), pick, grasped, "
                     "or family=start pairs (vl_think=pick,rl4vla=pick)")
    metric: str = arg("final", "final (final-step success) or any_step")
    rollouts_per_episode: int = arg(1, "rollouts per (episode, command); > 1 needs "
                                    "--vla-temperature > 0")
    vla_temperature: float = arg(0.0, "VLA action sampling temperature (0 = greedy)")
    max_iterations: int | None = arg(None, "optional cap on optimisation steps per key (the "
                                     "budget is the real limit)")
    lm_max_new_tokens: int = arg(96, "reflection LM: tokens per reply")
    lm_temperature: float = arg(0.7, "reflection LM: sampling temperature (0 = greedy)")
    lm_max_prompt_tokens: int = arg(3072, "reflection LM: prompts are cut to their last N "
                                    "tokens")


Config = OptimizeConfig


class OptimizeInputError(ArgsError):
    """Bad optimiser input (one line, exit 2)."""


def check_config(cfg: OptimizeConfig) -> dict[str, Any]:
    """Validate everything checkable before heavy work; returns the resolved pieces
    (tasks, starts, keys, workers, reflection LM kind).

    Raises:
        OptimizeInputError: one line.
    """
    from grounder.baselines.common import GRANULARITIES, build_keys, val_minimum
    from grounder.baselines.lm import ReflectionLMError, parse_reflection_lm
    from grounder.envs.tasks import SPLITS
    from grounder.evaluate import METRICS

    if cfg.method not in METHODS:
        raise OptimizeInputError(f"unknown method {cfg.method!r}; choose {', '.join(METHODS)}")
    episodes = EpisodeArgs(tasks=cfg.tasks, start=cfg.start)
    try:
        tasks = episodes.task_names()
        starts = episodes.starts()
        cfg.check_vla()
        backend, workers = cfg.worker_backend()
    except ArgsError as err:
        raise OptimizeInputError(str(err)) from None
    if cfg.granularity not in GRANULARITIES:
        raise OptimizeInputError(f"unknown granularity {cfg.granularity!r}; choose "
                                 f"{', '.join(GRANULARITIES)}")
    for name in ("budget_episodes", "episodes", "val_episodes", "minibatch",
                 "rollouts_per_episode", "lm_max_new_tokens", "lm_max_prompt_tokens"):
        if getattr(cfg, name) < 1:
            raise OptimizeInputError(f"--{name.replace('_', '-')} must be >= 1")
    if cfg.first_seed < 0 or cfg.seed < 0:
        raise OptimizeInputError("--first-seed and --seed must be >= 0")
    if cfg.max_iterations is not None and cfg.max_iterations < 1:
        raise OptimizeInputError("--max-iterations must be >= 1")
    if cfg.split not in SPLITS:
        raise OptimizeInputError(f"unknown split {cfg.split!r}; choose {', '.join(SPLITS)}")
    if cfg.split != "train" and cfg.granularity != "episode":
        raise OptimizeInputError("only --granularity episode may optimise on --split test "
                                 "(the evaluation split must stay unseen)")
    if cfg.metric not in METRICS:
        raise OptimizeInputError(f"unknown metric {cfg.metric!r}; choose final or any_step")
    if cfg.vla_temperature < 0 or cfg.lm_temperature < 0:
        raise OptimizeInputError("temperatures must be >= 0")
    if cfg.rollouts_per_episode > 1 and cfg.vla_temperature == 0:
        raise OptimizeInputError("--rollouts-per-episode > 1 repeats identical greedy "
                                 "rollouts; set --vla-temperature > 0")
    try:
        lm_kind = parse_reflection_lm(cfg.reflection_lm)
    except ReflectionLMError as err:
        raise OptimizeInputError(str(err)) from None
    if lm_kind[0] == "embedded":
        from grounder.policy.vlm import EMBEDDED_DIR

        # Without the shipped grounder the LM would be random weights: asked for by name only.
        if not (EMBEDDED_DIR / "model.safetensors").is_file():
            raise OptimizeInputError(f"no embedded grounder at {EMBEDDED_DIR}; pass "
                                     "--reflection-lm tiny (random weights) or a model")
    try:
        check_out_dir(cfg.out)
    except ArgsError as err:
        raise OptimizeInputError(str(err)) from None
    keys = build_keys(tasks, cfg.granularity, starts, split=cfg.split, episodes=cfg.episodes,
                      val_episodes=cfg.val_episodes, first_seed=cfg.first_seed)
    need = val_minimum(keys, cfg.rollouts_per_episode)
    if cfg.budget_episodes < need:
        raise OptimizeInputError(
            f"--budget-episodes {cfg.budget_episodes} cannot even score the starting command "
            f"of the {len(keys)} keys on their validation episodes ({need} rollouts); raise it "
            "or lower --val-episodes")
    return {"tasks": tasks, "starts": starts, "keys": keys, "backend": backend,
            "workers": workers, "lm_kind": lm_kind}


def parse_args(argv: Sequence[str] | None = None) -> tuple[OptimizeConfig, dict[str, Any]]:
    """Parse and check arguments (exit 2 with one line on bad input, nothing written)."""
    from grounder.args import parse_resolved

    return parse_resolved(OptimizeConfig, argv, PROG, __doc__, check_config,
                          (OptimizeInputError,))


# ---- running -------------------------------------------------------------------------------
def _import(path: str) -> Any:
    import importlib

    module, attr = path.split(":")
    return getattr(importlib.import_module(module), attr)


def run_optimization(cfg: OptimizeConfig, resolved: dict[str, Any] | None = None, *,
                     lm: Any = None, run: Any = None, vla: Any = None,
                     write: bool = True) -> dict[str, Any]:
    """Optimise every key and (with ``write``) write the outputs under ``cfg.out``.

    Args:
        cfg / resolved: the config and :func:`check_config`'s output.
        lm: a reflection LM callable (default: built from ``cfg.reflection_lm``).
        run: a rollout function ``(specs, commands, sampling_seeds) -> results``
            (default: a :class:`grounder.rollout.RolloutEngine` over ``vla``).
        vla: the frozen VLA (default: ``cfg.build_vla()``).

    Returns:
        ``{"results": [KeyResult], "history": [row], "doc": commands-file dict}``.
    """
    import torch

    from grounder.baselines.common import EpisodeBudget, EpisodeScorer, KeyOptimizer, val_minimum
    from grounder.baselines.lm import describe_lm, make_reflection_lm

    torch.set_num_threads(1)
    resolved = resolved or check_config(cfg)
    out = Path(cfg.out)
    method = cfg.method
    t0 = time.perf_counter()
    notes: list[str] = []
    if lm is None:
        lm = make_reflection_lm(cfg.reflection_lm, max_new_tokens=cfg.lm_max_new_tokens,
                                temperature=cfg.lm_temperature,
                                max_prompt_tokens=cfg.lm_max_prompt_tokens, seed=cfg.seed,
                                notes=notes)
    engine = None
    counter = None
    vla_desc: dict[str, Any] = {}
    if run is None:
        vla = vla if vla is not None else cfg.build_vla()
        vla_desc = vla.describe()
    # Created only now: a model that does not load leaves nothing behind.
    if write:
        out.mkdir(parents=True, exist_ok=True)
    if run is None:
        from grounder.rollout import RolloutConfig, RolloutEngine

        engine = RolloutEngine(vla, RolloutConfig(
            workers=resolved["workers"], backend=resolved["backend"],
            temperature=cfg.vla_temperature, max_steps=cfg.max_steps,
            log_path=str(out / f"{method}_rollouts.jsonl") if write else None,
            progress=False))
        run = engine.run
        counter = lambda: engine.stats.misses  # noqa: E731 — simulated episodes so far
    optimize_key: KeyOptimizer = _import(METHODS[method])
    keys = resolved["keys"]
    budget = EpisodeBudget(cfg.budget_episodes)
    history: list[dict[str, Any]] = []
    results = []
    sampling_seed = cfg.seed if cfg.vla_temperature > 0 else None
    log_dir = out / f"{method}_logs" if write else None
    try:
        for i, data in enumerate(keys):
            # Equal shares of what is left, after reserving every later key's seed scoring.
            later = val_minimum(keys[i + 1:], cfg.rollouts_per_episode)
            own = val_minimum([data], cfg.rollouts_per_episode)
            spare = max(0, budget.remaining - later - own)
            share = own + spare // (len(keys) - i)
            scorer = EpisodeScorer(run, budget.share(share), metric=cfg.metric,
                                   rollouts_per_episode=cfg.rollouts_per_episode,
                                   sampling_seed=sampling_seed, history=history,
                                   method=method, key=data.key, val=data.val, counter=counter)
            res = optimize_key(data, scorer, lm, minibatch=cfg.minibatch, seed=cfg.seed,
                               max_iterations=cfg.max_iterations, log_dir=log_dir)
            res.extra["share"] = share
            results.append(res)
            print(f"[{method}] {data.key}: {res.seed_success:.2f} -> {res.success:.2f} "
                  f"({res.episodes_used}/{share} episodes, {res.proposals} proposals, "
                  f"{res.garbage_total} unusable) {res.text!r}", file=sys.stderr)
    finally:
        if engine is not None:
            engine_stats = engine.stats.as_dict()
            engine.close()
        else:
            engine_stats = None
    doc = {
        "format": "vla-grounder/baseline-commands/v1", "method": method,
        "granularity": cfg.granularity, "tasks": list(resolved["tasks"]),
        "starts": resolved["starts"], "split": cfg.split, "metric": cfg.metric,
        "budget_episodes": cfg.budget_episodes, "episodes_used": budget.used,
        "simulated_episodes": None if engine_stats is None else engine_stats["misses"],
        "vla": vla_desc, "reflection_lm": {"requested": cfg.reflection_lm, **describe_lm(lm)},
        "notes": notes, "engine": engine_stats, "config": asdict(cfg),
        "seconds": time.perf_counter() - t0,
        "summary": _summary(results),
        "commands": {r.key: r.to_dict() for r in results},
    }
    if write:
        from grounder.baselines.policy import commands_path

        commands_path(out, method).write_text(json.dumps(doc, indent=2, default=str) + "\n")
        write_history(history, out, method, cfg.budget_episodes)
    return {"results": results, "history": history, "doc": doc}


def _summary(results: list[Any]) -> dict[str, Any]:
    import math

    def mean(xs: list[float]) -> float | None:
        xs = [x for x in xs if not math.isnan(x)]
        return sum(xs) / len(xs) if xs else None

    return {"keys": len(results), "seed_success": mean([r.seed_success for r in results]),
            "success": mean([r.success for r in results]),
            "proposals": sum(r.proposals for r in results),
            "unusable_proposals": sum(r.garbage_total for r in results),
            "accepted": sum(r.accepted for r in results)}


def mean_curve(history: Any) -> Any:
    """Mean over keys of the best validation success so far, against the episodes each
    key has used (a step function on the union of their x values; keys enter the mean
    once their seed text is scored)."""
    import pandas as pd

    # Every row carries the best validation score so far, so each key's curve runs flat
    # to the last episode it used, not just to its last validation.
    rows = history[history.best_val_so_far.notna()]
    grid = sorted(set(rows.key_episodes_used))
    curves = [rows[rows.key == k].groupby("key_episodes_used").best_val_so_far.max()
              .reindex(grid).ffill() for k in dict.fromkeys(rows.key)]
    if not curves:
        return pd.Series(dtype=float)
    return pd.concat(curves, axis=1).mean(axis=1, skipna=True)


def write_history(history: list[dict[str, Any]], out: Path, method: str, budget: int) -> None:
    """``M_history.csv`` and ``M_history.png`` (best validation success vs episodes used)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd
    import seaborn as sns

    df = pd.DataFrame(history)
    df.to_csv(out / f"{method}_history.csv", index=False)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    rows = df[df.best_val_so_far.notna()] if not df.empty else df
    if not rows.empty:
        keys = list(dict.fromkeys(rows.key))
        # Per key: best validation success so far against that key's own episodes.
        if 1 < len(keys) <= 12:
            sns.lineplot(data=rows, x="key_episodes_used", y="best_val_so_far", hue="key",
                         drawstyle="steps-post", ax=ax, alpha=0.5, errorbar=None)
        mean = mean_curve(df)
        ax.step(mean.index, mean.values, where="post", color="black", lw=2.2, marker=".",
                label="mean over keys")
        ax.legend(fontsize=7, loc="best")
    ax.set(xlabel="episodes used by the key (rollouts requested)",
           ylabel="best validation success", ylim=(-0.02, 1.02),
           title=f"{method}: budget {budget} episodes over "
                 f"{df.key.nunique() if not df.empty else 0} keys")
    fig.tight_layout()
    fig.savefig(out / f"{method}_history.png", dpi=120)
    plt.close(fig)


def run(cfg: OptimizeConfig) -> dict[str, Any]:
    """Check ``cfg`` and optimise (see :func:`run_optimization`).

    Raises:
        OptimizeInputError: bad config (one line), before any work.
    """
    return run_optimization(cfg, check_config(cfg))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2, nothing written)."""
    cfg, resolved = parse_args(argv)
    from grounder.baselines.lm import ReflectionLMError
    from grounder.vla.base import VLAError

    try:
        result = run_optimization(cfg, resolved)
    except (VLAError, ReflectionLMError, OSError) as err:
        print(f"{PROG}: error: {str(err).splitlines()[0]}", file=sys.stderr)
        return 2
    doc = result["doc"]
    s = doc["summary"]
    print(f"{cfg.method}: {s['keys']} keys, validation success "
          f"{s['seed_success']} -> {s['success']}; episodes used {doc['episodes_used']} of "
          f"{cfg.budget_episodes} (simulated {doc['simulated_episodes']}); proposals "
          f"{s['proposals']} ({s['unusable_proposals']} unusable, {s['accepted']} accepted); "
          f"outputs in {cfg.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
