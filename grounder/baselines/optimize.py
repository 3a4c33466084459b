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

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

PROG = "python -m grounder.baselines.optimize"
METHODS = {"textgrad": "grounder.baselines.textgrad_adapter:optimize_key",
           "gepa": "grounder.baselines.gepa_adapter:optimize_key"}


@dataclass
class OptimizeConfig:
    """Arguments of ``grounder.baselines.optimize``."""

    method: str = "gepa"
    """Language-space optimiser: textgrad or gepa."""
    tasks: str = "vl_think"
    """Comma-separated task names and/or groups (vl_think, rl4vla)."""
    budget_episodes: int = 1024
    """Rollouts the whole run may request (cache hits count, as in GRPO's budget)."""
    granularity: str = "template"
    """What one optimised text covers: template (per task), instruction, or episode."""
    reflection_lm: str = "embedded"
    """Reflection LM: embedded (shipped tiny grounder; falls back to tiny until it ships),
    tiny (random-init), a local model folder / cached hub name, or openai:URL:MODEL."""
    out: str = "runs/baselines"
    """Output folder."""
    episodes: int = 8
    """Training episodes per key (episode granularity: episodes = keys per task)."""
    val_episodes: int = 4
    """Validation episodes per key (same split, other seeds; ignored for episode)."""
    minibatch: int = 3
    """Episodes per optimisation step (TextGrad's batch, GEPA's reflection minibatch)."""
    split: str = "train"
    """Split of the optimisation episodes (test only with --granularity episode)."""
    first_seed: int = 0
    """First episode seed of the optimisation episodes."""
    start: str = "auto"
    """auto (grasped for VL-Think, pick for RL4VLA), pick, grasped, or family=start pairs."""
    metric: str = "final"
    """final (final-step success) or any_step."""
    rollouts_per_episode: int = 1
    """Rollouts per (episode, command); > 1 needs --vla-temperature > 0."""
    vla: str = "minivla"
    """Frozen VLA backend."""
    checkpoint: str | None = None
    """VLA checkpoint (default: the shipped MiniVLA; tiny = random-init tiny MiniVLA)."""
    vla_temperature: float = 0.0
    """VLA action sampling temperature (0 = greedy)."""
    workers: str = "2"
    """Simulator workers: N processes, ray, ray:N, or inline."""
    max_steps: int | None = None
    """Cap on control steps per episode (default: the task's limit)."""
    max_iterations: int | None = None
    """Optional cap on optimisation steps per key (the budget is the real limit)."""
    lm_max_new_tokens: int = 96
    """Reflection LM: tokens per reply."""
    lm_temperature: float = 0.7
    """Reflection LM: sampling temperature (0 = greedy)."""
    lm_max_prompt_tokens: int = 3072
    """Reflection LM: prompts are cut to their last N tokens."""
    seed: int = 0
    """Seed of the methods (minibatch order, GEPA's RNG) and of the reflection LM."""


class OptimizeInputError(ValueError):
    """Bad optimiser input (one line, exit 2)."""


def check_config(cfg: OptimizeConfig) -> dict[str, Any]:
    """Validate everything checkable before heavy work; returns the resolved pieces
    (tasks, starts, keys, workers, reflection LM kind).

    Raises:
        OptimizeInputError: one line.
    """
    from grounder.baselines.common import GRANULARITIES, build_keys, val_minimum
    from grounder.baselines.lm import ReflectionLMError, parse_reflection_lm
    from grounder.envs.tasks import SPLITS, UnknownTaskError, resolve_tasks
    from grounder.evaluate import METRICS, EvalInputError, resolve_starts
    from grounder.rollout import parse_workers
    from grounder.vla.base import available_backends

    if cfg.method not in METHODS:
        raise OptimizeInputError(f"unknown method {cfg.method!r}; choose {', '.join(METHODS)}")
    try:
        tasks = resolve_tasks(cfg.tasks)
    except UnknownTaskError as err:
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
    if cfg.max_steps is not None and cfg.max_steps < 1:
        raise OptimizeInputError("--max-steps must be >= 1")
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
    if cfg.vla not in available_backends():
        raise OptimizeInputError(f"unknown VLA backend {cfg.vla!r}; choose one of "
                                 f"{', '.join(available_backends())}")
    if cfg.vla != "remote" and cfg.checkpoint not in (None, "tiny") and not Path(
            cfg.checkpoint).exists():
        raise OptimizeInputError(f"no VLA checkpoint at {cfg.checkpoint}")
    if cfg.vla == "minivla" and cfg.checkpoint is None:
        from grounder.vla.minivla import WEIGHTS_DIR

        if not (WEIGHTS_DIR / "config.json").is_file():
            raise OptimizeInputError(f"no shipped MiniVLA weights at {WEIGHTS_DIR}; pass "
                                     "--checkpoint DIR (or tiny)")
    try:
        starts = resolve_starts(cfg.start)
    except EvalInputError as err:
        raise OptimizeInputError(str(err)) from None
    try:
        backend, workers = parse_workers(cfg.workers)
    except ValueError as err:
        raise OptimizeInputError(str(err)) from None
    try:
        lm_kind = parse_reflection_lm(cfg.reflection_lm)
    except ReflectionLMError as err:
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


def parse_args(argv: list[str] | None = None) -> tuple[OptimizeConfig, dict[str, Any]]:
    """Parse and check arguments (exit 2 with one line on bad input, nothing written)."""
    p = argparse.ArgumentParser(prog=PROG, description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    types = {"budget_episodes": int, "episodes": int, "val_episodes": int, "minibatch": int,
             "first_seed": int, "rollouts_per_episode": int, "max_steps": int,
             "max_iterations": int, "lm_max_new_tokens": int, "lm_max_prompt_tokens": int,
             "seed": int, "vla_temperature": float, "lm_temperature": float}
    docs = _field_docs()
    for f in fields(OptimizeConfig):
        kwargs: dict[str, Any] = {"default": f.default, "help": docs.get(f.name, "")}
        if f.name in types:
            kwargs["type"] = types[f.name]
        if f.name == "method":
            kwargs["choices"] = list(METHODS)
        p.add_argument("--" + f.name.replace("_", "-"), **kwargs)
    cfg = OptimizeConfig(**vars(p.parse_args(argv)))
    try:
        resolved = check_config(cfg)
    except OptimizeInputError as err:
        p.error(str(err))
    return cfg, resolved


def _field_docs() -> dict[str, str]:
    """The docstrings under the fields of :class:`OptimizeConfig` (for --help)."""
    import ast
    import inspect

    body = ast.parse(inspect.getsource(OptimizeConfig)).body[0].body  # type: ignore[attr-defined]
    out = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(
                nxt.value, ast.Constant):
            out[node.target.id] = " ".join(str(nxt.value.value).split()).replace("%", "%%")
    return out


# ---- running -------------------------------------------------------------------------------
def load_vla(cfg: OptimizeConfig) -> Any:
    """The frozen VLA of the config (same conventions as the evaluator's ``--checkpoint``)."""
    from grounder.vla.base import make_vla

    if cfg.vla == "minivla":
        return make_vla("minivla", checkpoint=None if cfg.checkpoint == "tiny" else
                        cfg.checkpoint, tiny=cfg.checkpoint == "tiny")
    if cfg.checkpoint == "tiny":
        return make_vla(cfg.vla, tiny=True)
    return make_vla(cfg.vla, **({} if cfg.checkpoint is None else {"checkpoint": cfg.checkpoint}))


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
        vla: the frozen VLA (default: :func:`load_vla`).

    Returns:
        ``{"results": [KeyResult], "history": [row], "doc": commands-file dict}``.
    """
    import torch

    from grounder.baselines.common import EpisodeBudget, EpisodeScorer, val_minimum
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
        vla = vla if vla is not None else load_vla(cfg)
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
    optimize_key = _import(METHODS[method])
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


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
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
