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

The VLA is ``--vla`` / ``--checkpoint`` (default: the shipped MiniVLA; ``--checkpoint
tiny`` is a random-init model, only when asked for by name). Bad input (an unknown flag,
task or choice, fewer than two commands, observations from another task or unreadable, a
continuous VLA asked for exact token divergences, out-of-range numbers, an ``--out`` that
is a file) is one line on stderr and exit code 2, before any work and with nothing written.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from grounder.args import ArgsError, SceneArgs, VLAArgs, arg, check_out_dir, with_default

PROG = "python -m aliasing.run"
# Backends whose kind is known without loading them (so the check runs before heavy work).
CONTINUOUS_BACKENDS = frozenset({"pi0"})
TOKEN_BACKENDS = frozenset({"minivla", "openvla"})
# The command families --families accepts (``grounder`` is what --command strings are).
CLI_FAMILIES = ("base", "shallow", "grounding")


@dataclass
class AliasingRunConfig(SceneArgs, VLAArgs):
    """Arguments of ``aliasing.run``: the episode (:class:`grounder.args.SceneArgs`), the
    VLA (:class:`grounder.args.VLAArgs`) and the measurement."""

    task: str = with_default(SceneArgs, "task", "shape")
    frames: int = arg(4, "K frames along the expert's trajectory besides the first")
    samples: int = arg(0, "N: samples per command the floor assumes (exact, default 256) "
                       "or draws (samples, default 32); 0: the default")
    metric: str = arg("", "decision metric; default js (exact) / mmd2 (samples)")
    alpha: float = arg(0.05, "floor quantile is 1 - alpha")
    mode: str = arg("auto", "exact (token VLAs), samples (continuous VLAs) or auto",
                    choices=("auto", "exact", "samples"))
    families: str = arg("base,shallow,grounding", "comma-separated command families "
                        "(base, shallow, grounding); '' for none")
    command: list[str] = arg([], "an extra command (a grounder sample); repeatable, or "
                             "several after one --command", action="extend")
    observations: str = arg("", "observations.npz of an earlier run to reuse (same task "
                            "and episode)")
    rollouts: int = arg(1, "greedy episodes per command for the outcome relation (0: skip)")
    out: str = arg("outputs/aliasing", "output folder")

    def check(self) -> None:
        """Everything checkable before heavy work (raises :class:`ArgsError`, one line)."""
        self.check_scene()
        self.check_vla()
        if self.frames < 0:
            raise ArgsError(f"--frames must be >= 0, got {self.frames}")
        if self.samples < 2 and self.samples != 0:
            raise ArgsError(f"--samples must be >= 2 (or 0 for the default), got "
                            f"{self.samples}")
        if not 0 < self.alpha < 1:
            raise ArgsError(f"--alpha must be in (0, 1), got {self.alpha}")
        if self.rollouts < 0:
            raise ArgsError(f"--rollouts must be >= 0, got {self.rollouts}")
        if self.mode == "exact" and self.vla in CONTINUOUS_BACKENDS:
            raise ArgsError(f"--vla {self.vla} is a continuous VLA: exact token divergences "
                            "need a token-action VLA (use --mode samples or auto)")
        if self.mode == "samples" and self.vla in TOKEN_BACKENDS:
            raise ArgsError(f"--vla {self.vla} is a token-action VLA: use --mode exact or auto")
        bad = [f for f in self.family_list() if f not in CLI_FAMILIES]
        if bad:
            raise ArgsError(f"unknown command family {bad[0]!r}; choose from "
                            f"{', '.join(CLI_FAMILIES)}")
        n = len(self.commands())
        if n < 2:
            raise ArgsError(f"aliasing needs at least two commands, got {n} (add --command "
                            "or --families)")
        if self.observations:
            self.load_observations()
        check_out_dir(self.out)

    def family_list(self) -> list[str]:
        """``--families`` as a list."""
        return [f for f in self.families.split(",") if f]

    def commands(self) -> list[Any]:
        """The command set of the episode (:func:`aliasing.commands.build_command_set`)."""
        from aliasing.commands import build_command_set

        families = self.family_list()
        if not families and not self.command:
            return []
        return build_command_set(self.scene_spec(), families or ("grounder",),
                                 samples=self.command)

    def load_observations(self) -> Any:
        """``--observations``, checked against the episode (raises :class:`ArgsError`)."""
        import zipfile

        from aliasing.measure import AliasingInputError, Observations, check_observations

        try:
            obs = Observations.load(self.observations)
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as err:
            raise ArgsError(f"cannot read --observations {self.observations}: "
                            f"{str(err).splitlines()[0] if str(err) else type(err).__name__}"
                            ) from None
        try:
            check_observations(obs, self.scene_spec())
        except AliasingInputError as err:
            raise ArgsError(f"--observations: {err}") from None
        return obs


Config = AliasingRunConfig


def _say(message: str) -> None:
    """A progress line on stderr (a log file gets it too: the run takes minutes)."""
    print(f"[aliasing] {message}", file=sys.stderr, flush=True)


def run(cfg: AliasingRunConfig) -> dict[str, Any]:
    """Measure aliasing on ``cfg``'s episode and write the outputs under ``cfg.out``.

    Returns:
        ``{"pairs", "rates", "classes", "agreement", "summary"}`` (DataFrames, the class
        list, the outcome agreement or None, the ``summary.json`` dict).

    Raises:
        ArgsError: bad config (one line), before any work.
        grounder.vla.base.VLAError / grounder.envs.RenderBackendError: the VLA or the
            renderer cannot load (nothing written).
    """
    import matplotlib

    matplotlib.use("Agg")
    import pandas as pd
    import torch

    from aliasing import measure as M
    from aliasing import report
    from grounder.envs import make_env
    from grounder.vla.base import TokenActionVLA, VLAError

    cfg.check()
    torch.set_num_threads(1)  # tiny models are faster on one thread; the box is shared
    t0 = time.perf_counter()
    spec = cfg.scene_spec()
    commands = cfg.commands()
    _say(f"loading --vla {cfg.vla} (--checkpoint {cfg.checkpoint or 'default'})")
    vla = cfg.build_vla()
    if cfg.mode == "exact" and not isinstance(vla, TokenActionVLA):
        raise VLAError(f"{vla.name} is a continuous VLA: exact token divergences need a "
                       "token-action VLA (use --mode samples or auto)")
    env = make_env(spec.task, split=spec.split, start=spec.start)
    try:
        if cfg.observations:
            obs = cfg.load_observations()
        else:
            _say(f"recording the reference trajectory of {spec.episode_id} "
                 f"({cfg.frames} frames besides the first)")
            obs = M.reference_observations(spec, cfg.frames, env=env)
        out = Path(cfg.out)
        out.mkdir(parents=True, exist_ok=True)
        obs.save(out / "observations.npz")
        _say(f"divergences of {len(commands)} commands on {len(obs.frames)} frames")
        table = M.divergence_table(vla, obs, commands, n=cfg.samples or None,
                                   metric=cfg.metric or None, alpha=cfg.alpha, mode=cfg.mode,
                                   spec=spec)
        pairs = M.pair_summary(table)
        classes = M.aliasing_classes(pairs, len(commands))
        rates = M.aliasing_rates(pairs, commands)
        table.to_csv(out / "divergences.csv", index=False)
        pairs.to_csv(out / "pairs.csv", index=False)
        rates.to_csv(out / "rates.csv", index=False)
        pd.DataFrame([{"class": k, "i": i, "cmd": commands[i].text,
                       "family": commands[i].family}
                      for k, members in enumerate(classes) for i in members]).to_csv(
            out / "classes.csv", index=False)
        figs = {"heatmap": report.heatmaps(pairs), "floor": report.divergence_vs_floor(pairs),
                "rates": report.rates_figure(rates)}
        agreement = None
        if cfg.rollouts:
            _say(f"rolling out {len(commands)} commands x {cfg.rollouts}")
            outcomes = M.rollout_outcomes(env, vla, spec, commands, rollouts=cfg.rollouts)
            vs = M.divergence_vs_outcome(pairs, outcomes)
            agreement = M.outcome_agreement(vs)
            outcomes.to_csv(out / "outcomes.csv", index=False)
            vs.to_csv(out / "vs_outcome.csv", index=False)
            agreement.to_csv(out / "agreement.csv", index=False)
            figs["success"] = report.success_figure(vs)
    finally:
        env.close()
    for name, fig in figs.items():
        fig.savefig(out / f"{name}.png", dpi=110)
    fam = rates[rates["level"] == "family"].set_index("family")["rate_vs_base"].to_dict()
    summary = {"config": asdict(cfg), "vla": vla.describe(), "episode": spec.episode_id,
               "start": spec.start, "commands": len(commands), "frames": len(obs.frames),
               "classes": len(classes), "rate_vs_base": fam,
               "seconds": round(time.perf_counter() - t0, 1)}
    summary["vla"].pop("layers", None)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return {"pairs": pairs, "rates": rates, "classes": classes, "agreement": agreement,
            "summary": summary}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (bad input: one line, exit 2, nothing written)."""
    from grounder.args import parse_config

    cfg = parse_config(AliasingRunConfig, argv, PROG, __doc__)
    from grounder.envs import RenderBackendError
    from grounder.vla.base import VLAError

    try:
        result = run(cfg)
    except (VLAError, RenderBackendError) as err:
        print(f"{PROG}: error: {str(err).splitlines()[0]}", file=sys.stderr)
        return 2
    rates, agreement, summary = result["rates"], result["agreement"], result["summary"]
    print(rates[rates["level"] == "family"].to_string(index=False,
                                                      float_format=lambda v: f"{v:.2f}"))
    if agreement is not None:
        print(agreement.to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    print(f"{summary['commands']} commands, {summary['classes']} aliasing classes, "
          f"vla={summary['vla'].get('checkpoint')}; outputs in {cfg.out}/")
    return 0


# ---- kept for notebooks/aliasing_report.ipynb and benchmarks/aliasing_*.py ---------------
def resolve_checkpoint(checkpoint: str | None) -> str | None:
    """``auto`` (their old default) -> None, the backend's default (MiniVLA: the shipped
    weights, an error if they are missing, never random weights); others pass through."""
    return None if checkpoint in (None, "auto") else checkpoint


def load_backend(name: str, checkpoint: str | None) -> Any:
    """The VLA ``--vla name --checkpoint checkpoint`` names (:meth:`VLAArgs.build_vla`)."""
    return VLAArgs(vla=name, checkpoint=resolve_checkpoint(checkpoint)).build_vla()


@dataclass
class MiniVLAWeightsArgs:
    """The ``--checkpoint`` of ``benchmarks/aliasing_*.py``: which MiniVLA weights."""

    checkpoint: str = arg("auto", "MiniVLA weights: auto (the shipped ones) or a folder or "
                          "version name")

    def load_minivla(self) -> Any:
        """The MiniVLA of those weights (:func:`load_backend`)."""
        return load_backend("minivla", self.checkpoint)


if __name__ == "__main__":
    sys.exit(main())
