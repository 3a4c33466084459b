"""``python -m aliasing.run --task shape``: measure language aliasing on one episode.

For the episode ``(--task, --seed, --split)`` it records the reference trajectory (the
first frame plus ``--frames`` frames along the scripted expert's trajectory), builds the
command set (the oracle command, shallow paraphrases, dimension-controlled grounding
rewrites, and any ``--command`` strings as grounder samples), computes every pairwise
divergence with its self-divergence floor, the aliasing classes and per-family aliasing
rates, rolls every command out once (``--rollouts``) and writes under ``--out``:

- ``divergences.csv`` (per frame and pair), ``pairs.csv`` (averaged over frames),
  ``rates.csv``, ``classes.csv``, ``outcomes.csv``, ``vs_outcome.csv``, ``agreement.csv``,
  ``summary.json`` and ``observations.npz`` (reusable with ``--observations``);
- ``heatmap.png``, ``floor.png``, ``rates.png``, ``success.png`` (seaborn).

Bad input (fewer than two commands, observations from another task, a continuous VLA asked
for exact token divergences, out-of-range numbers) is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from grounder.envs.tasks import SPLITS, STARTS, TASKS, UnknownTaskError, resolve_tasks, task_info

# Backends whose kind is known without loading them (so the check runs before heavy work).
CONTINUOUS_BACKENDS = frozenset({"pi0"})
TOKEN_BACKENDS = frozenset({"minivla", "openvla"})


@dataclass
class AliasingRunConfig:
    """Arguments of ``aliasing.run`` (each field is one ``--flag``)."""

    task: str = field(default="shape", metadata={"help": f"one of: {', '.join(TASKS)}"})
    seed: int = field(default=0, metadata={"help": "episode seed"})
    split: str = field(default="test", metadata={"help": "episode split",
                                                 "choices": SPLITS})
    start: str = field(default="auto", metadata={
        "help": "pick / grasped; auto: grasped for VL-Think (as MiniVLA was trained), "
                "pick for RL4VLA", "choices": ("auto", *STARTS)})
    vla: str = field(default="minivla", metadata={"help": "backend: minivla, openvla, pi0"})
    checkpoint: str = field(default="auto", metadata={
        "help": "weights; auto: the shipped MiniVLA, else the newest runs/minivla/step_*, "
                "else the tiny random model (said in the output); 'tiny' forces it"})
    frames: int = field(default=4, metadata={"help": "K frames along the expert's "
                                                      "trajectory besides the first"})
    samples: int = field(default=0, metadata={
        "help": "N: samples per command the floor assumes (exact, default 256) or draws "
                "(samples, default 32); 0: the default"})
    metric: str = field(default="", metadata={
        "help": "decision metric; default js (exact) / mmd2 (samples)"})
    alpha: float = field(default=0.05, metadata={"help": "floor quantile is 1 - alpha"})
    mode: str = field(default="auto", metadata={"help": "exact, samples or auto",
                                                "choices": ("auto", "exact", "samples")})
    families: str = field(default="base,shallow,grounding", metadata={
        "help": "comma-separated command families (base, shallow, grounding); '' for none"})
    command: list[str] = field(default_factory=list, metadata={
        "help": "an extra command (a grounder sample); repeatable", "action": "append"})
    observations: str = field(default="", metadata={
        "help": "observations.npz of an earlier run to reuse (same task and episode)"})
    rollouts: int = field(default=1, metadata={
        "help": "greedy episodes per command for the outcome relation (0: skip)"})
    out: str = field(default="outputs/aliasing", metadata={"help": "output folder"})


def build_parser() -> argparse.ArgumentParser:
    """An argparse parser generated from :class:`AliasingRunConfig`'s fields."""
    p = argparse.ArgumentParser(prog="python -m aliasing.run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in fields(AliasingRunConfig):
        meta = dict(f.metadata)
        default = f.default if f.default is not MISSING else f.default_factory()  # type: ignore[misc]
        kwargs: dict[str, Any] = {"help": meta.pop("help", None), "default": default}
        if meta.get("action") == "append":
            kwargs.update(action="append", default=None)
        else:
            kwargs["type"] = type(default) if not isinstance(default, bool) else None
            if "choices" in meta:
                kwargs["choices"] = meta["choices"]
        p.add_argument("--" + f.name.replace("_", "-"), dest=f.name, **kwargs)
    return p


def parse_args(argv: list[str] | None = None) -> AliasingRunConfig:
    """Parse and validate (exit 2 with one line on bad input, before any heavy work)."""
    p = build_parser()
    a = p.parse_args(argv)
    cfg = AliasingRunConfig(**{**vars(a), "command": a.command or []})
    try:
        cfg.task = resolve_tasks(cfg.task)[0]
    except UnknownTaskError as err:
        p.error(str(err))
    if cfg.seed < 0:
        p.error(f"--seed must be >= 0, got {cfg.seed}")
    if cfg.frames < 0:
        p.error(f"--frames must be >= 0, got {cfg.frames}")
    if cfg.samples < 2 and cfg.samples != 0:
        p.error(f"--samples must be >= 2 (or 0 for the default), got {cfg.samples}")
    if not 0 < cfg.alpha < 1:
        p.error(f"--alpha must be in (0, 1), got {cfg.alpha}")
    if cfg.rollouts < 0:
        p.error(f"--rollouts must be >= 0, got {cfg.rollouts}")
    if cfg.start == "auto":
        cfg.start = "grasped" if task_info(cfg.task).family == "vl_think" else "pick"
    if cfg.mode == "exact" and cfg.vla in CONTINUOUS_BACKENDS:
        p.error(f"--vla {cfg.vla} is a continuous VLA: exact token divergences need a "
                "token-action VLA (use --mode samples or auto)")
    if cfg.mode == "samples" and cfg.vla in TOKEN_BACKENDS:
        p.error(f"--vla {cfg.vla} is a token-action VLA: use --mode exact or auto")
    families = [f for f in cfg.families.split(",") if f]
    bad = [f for f in families if f not in ("base", "shallow", "grounding")]
    if bad:
        p.error(f"unknown command family {bad[0]!r}; choose from base, shallow, grounding")
    commands = _commands(cfg)
    if len(commands) < 2:
        p.error(f"aliasing needs at least two commands, got {len(commands)} "
                "(add --command or --families)")
    if cfg.observations:
        from aliasing.measure import AliasingInputError, Observations, check_observations
        from grounder.envs import sample_spec

        try:
            obs = Observations.load(cfg.observations)
        except (OSError, KeyError, ValueError) as err:
            p.error(f"cannot read --observations {cfg.observations}: {err}")
        try:
            check_observations(obs, sample_spec(cfg.task, cfg.seed, cfg.split, cfg.start))
        except AliasingInputError as err:
            p.error(f"--observations: {err}")
    return cfg


def _commands(cfg: AliasingRunConfig) -> list:
    from aliasing.commands import build_command_set
    from grounder.envs import sample_spec

    spec = sample_spec(cfg.task, cfg.seed, cfg.split, cfg.start)
    families = [f for f in cfg.families.split(",") if f]
    if not families and not cfg.command:
        return []
    cmds = build_command_set(spec, families or ("grounder",), samples=cfg.command)
    return cmds


def resolve_checkpoint(checkpoint: str) -> str | None:
    """``auto`` -> the shipped MiniVLA weights, else the newest ``runs/minivla/step_*``,
    else ``tiny``; other values pass through."""
    if checkpoint != "auto":
        return checkpoint
    from grounder.vla.minivla import WEIGHTS_DIR

    if (WEIGHTS_DIR / "config.json").is_file():
        return str(WEIGHTS_DIR)
    runs = Path(__file__).resolve().parents[1] / "runs" / "minivla"
    steps = sorted(runs.glob("step_*/config.json"),
                   key=lambda p: int(p.parent.name.split("_")[-1]))
    return str(steps[-1].parent) if steps else "tiny"


def load_backend(name: str, checkpoint: str) -> Any:
    """The VLA for ``--vla``/``--checkpoint`` (``tiny`` builds a random-init model)."""
    from grounder.vla.base import load_vla

    if checkpoint == "auto":
        checkpoint = resolve_checkpoint(checkpoint) if name == "minivla" else (
            "tiny" if name == "pi0" else None)
    return load_vla(name, checkpoint)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    cfg = parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import pandas as pd
    import torch

    from aliasing import measure as M
    from aliasing import report
    from grounder.envs import RenderBackendError, make_env, sample_spec
    from grounder.vla.base import TokenActionVLA, VLAError

    torch.set_num_threads(1)  # tiny models are faster on one thread; the box is shared
    t0 = time.perf_counter()
    spec = sample_spec(cfg.task, cfg.seed, cfg.split, cfg.start)
    commands = _commands(cfg)
    try:
        vla = load_backend(cfg.vla, cfg.checkpoint)
    except VLAError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    mode = cfg.mode
    if mode == "exact" and not isinstance(vla, TokenActionVLA):
        print(f"error: {vla.name} is a continuous VLA: exact token divergences need a "
              "token-action VLA (use --mode samples or auto)", file=sys.stderr)
        return 2
    try:
        env = make_env(cfg.task, split=cfg.split, start=cfg.start)
    except RenderBackendError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    obs = (M.Observations.load(cfg.observations) if cfg.observations
           else M.reference_observations(spec, cfg.frames, env=env))
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    obs.save(out / "observations.npz")
    table = M.divergence_table(vla, obs, commands, n=cfg.samples or None, metric=cfg.metric or None,
                               alpha=cfg.alpha, mode=mode, spec=spec)
    pairs = M.pair_summary(table)
    classes = M.aliasing_classes(pairs, len(commands))
    rates = M.aliasing_rates(pairs, commands)
    table.to_csv(out / "divergences.csv", index=False)
    pairs.to_csv(out / "pairs.csv", index=False)
    rates.to_csv(out / "rates.csv", index=False)
    pd.DataFrame([{"class": k, "i": i, "cmd": commands[i].text, "family": commands[i].family}
                  for k, members in enumerate(classes) for i in members]).to_csv(
        out / "classes.csv", index=False)
    figs = {"heatmap": report.heatmaps(pairs), "floor": report.divergence_vs_floor(pairs),
            "rates": report.rates_figure(rates)}
    agreement = None
    if cfg.rollouts:
        outcomes = M.rollout_outcomes(env, vla, spec, commands, rollouts=cfg.rollouts)
        vs = M.divergence_vs_outcome(pairs, outcomes)
        agreement = M.outcome_agreement(vs)
        outcomes.to_csv(out / "outcomes.csv", index=False)
        vs.to_csv(out / "vs_outcome.csv", index=False)
        agreement.to_csv(out / "agreement.csv", index=False)
        figs["success"] = report.success_figure(vs)
    env.close()
    for name, fig in figs.items():
        fig.savefig(out / f"{name}.png", dpi=110)
    fam = rates[rates["level"] == "family"].set_index("family")["rate_vs_base"].to_dict()
    summary = {"config": asdict(cfg), "vla": vla.describe(), "episode": spec.episode_id,
               "commands": len(commands), "frames": len(obs.frames), "classes": len(classes),
               "rate_vs_base": fam, "seconds": round(time.perf_counter() - t0, 1)}
    summary["vla"].pop("layers", None)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    print(rates[rates["level"] == "family"].to_string(index=False,
                                                      float_format=lambda v: f"{v:.2f}"))
    if agreement is not None:
        print(agreement.to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    print(f"{len(commands)} commands, {len(classes)} aliasing classes, "
          f"vla={summary['vla'].get('checkpoint')}; outputs in {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
