"""Aliasing measurements for one episode and a set of commands.

Pipeline (each step returns a pandas DataFrame, so the CLI and the notebook share it)::

    obs = reference_observations(spec, k=4)              # first frame + K expert frames
    table = divergence_table(vla, obs, commands)         # per frame and command pair
    pairs = pair_summary(table)                          # averaged over frames, with CI
    classes = aliasing_classes(pairs, len(commands))     # connected components
    rates = aliasing_rates(pairs, commands)              # per command family
    outcomes = rollout_outcomes(env, vla, spec, commands)
    vs = divergence_vs_outcome(pairs, outcomes)          # does low divergence mean equal success?

Token-action VLAs are compared exactly: all (frame, command) rows go through **one batched
teacher-forced forward**, with one shared prefix per frame (the greedy action of the first,
reference command at that frame), so every pair is compared on the same prefix and the
chain rule gives the joint KL. Continuous VLAs are compared from samples generated under
common random numbers (one noise batch shared by all commands, a fresh batch for the floor).
See :mod:`aliasing.divergence` for the floor and the tests.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from aliasing import divergence as dv
from aliasing.commands import Command
from grounder.envs.spec import EpisodeSpec
from grounder.vla.base import ACTION_DIM, ContinuousVLA, TokenActionVLA

# N of the floor: the resolution of an N-sample experiment (exact), or the samples drawn per
# command and frame (continuous, where every sample is a full flow integration).
DEFAULT_N_EXACT = 256
DEFAULT_N_SAMPLES = 32


class AliasingInputError(ValueError):
    """Bad input to an aliasing measurement (too few commands, mismatched observations...)."""


# ---- observations ------------------------------------------------------------------------


@dataclass
class Observations:
    """Camera frames of a reference trajectory of one episode.

    Attributes:
        spec: the episode.
        frames: uint8 (K+1, H, W, 3): the first frame, then K frames along the trajectory.
        steps: the control step of each frame.
        source: what produced the trajectory (``expert``).
    """

    spec: EpisodeSpec
    frames: np.ndarray
    steps: list[int] = field(default_factory=list)
    source: str = "expert"

    @property
    def task(self) -> str:
        """The episode's task."""
        return self.spec.task

    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` (frames + JSON metadata) that :meth:`load` reads back."""
        meta = {"spec": self.spec.to_dict(), "steps": self.steps, "source": self.source}
        np.savez_compressed(path, frames=self.frames, meta=json.dumps(meta))

    @classmethod
    def load(cls, path: str | Path) -> Observations:
        """Read :meth:`save` output."""
        with np.load(path) as data:
            meta = json.loads(str(data["meta"]))
            frames = data["frames"]
        return cls(EpisodeSpec.from_dict(meta["spec"]), frames, meta["steps"], meta["source"])


def reference_observations(spec: EpisodeSpec, k: int = 4, *, env: Any = None,
                           max_steps: int | None = None) -> Observations:
    """The first frame plus ``k`` frames evenly spaced along the scripted expert's trajectory.

    ``env`` (a :func:`grounder.envs.make_env` env of ``spec.task`` and ``spec.start``) is
    created and closed here when not given.
    """
    from grounder.envs import make_env
    from grounder.envs.camera import camera_frame
    from grounder.envs.expert import expert_steps
    from grounder.envs.spec import MAX_STEPS

    own = env is None
    if own:
        env = make_env(spec.task, split=spec.split, start=spec.start)
    try:
        limit = max_steps or MAX_STEPS[spec.start]
        frames = [camera_frame(st.obs) for st in expert_steps(env, spec, max_steps=limit)]
    finally:
        if own:
            env.close()
    # Frames at steps 0 and k evenly spaced later steps (the last one included).
    steps = sorted({0, *np.linspace(0, len(frames) - 1, k + 1).round().astype(int)[1:]})
    return Observations(spec, np.stack([frames[s] for s in steps]), [int(s) for s in steps])


def check_observations(obs: Observations, spec: EpisodeSpec | str) -> None:
    """Raise :class:`AliasingInputError` unless ``obs`` were recorded on ``spec``'s task
    (and episode, when a spec is given)."""
    task = spec if isinstance(spec, str) else spec.task
    if obs.task != task:
        raise AliasingInputError(f"observations are from task {obs.task!r}, not {task!r}")
    if not isinstance(spec, str) and obs.spec.episode_id != spec.episode_id:
        raise AliasingInputError(f"observations are from episode {obs.spec.episode_id}, "
                                 f"not {spec.episode_id}")
    frames = np.asarray(obs.frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
        raise AliasingInputError(f"observations must be (K+1, H, W, 3) frames, got "
                                 f"{frames.shape}")


def as_commands(commands: Sequence[str | Command]) -> list[Command]:
    """Commands as :class:`Command` (bare strings become ``grounder`` samples); at least 2.

    Raises:
        AliasingInputError: fewer than two commands, or a non-string.
    """
    out = []
    for c in commands:
        if isinstance(c, Command):
            out.append(c)
        elif isinstance(c, str):
            out.append(Command(c, "grounder", "sample"))
        else:
            raise AliasingInputError(f"commands must be strings, got {type(c).__name__}")
    if len(out) < 2:
        raise AliasingInputError(f"aliasing needs at least two commands, got {len(out)}")
    return out


# ---- distributions -----------------------------------------------------------------------


def token_distributions(vla: TokenActionVLA, frames: np.ndarray, commands: Sequence[str], *,
                        prefix_tokens: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact shared-prefix distributions for every (frame, command): (F, C, D, n_bins).

    One greedy decode of the reference command (``commands[0]``) per frame gives the shared
    prefix (unless ``prefix_tokens`` (F, D) is given); then one batched teacher-forced
    forward serves all F x C rows. Returns (distributions, prefix_tokens).
    """
    if not isinstance(vla, TokenActionVLA):
        raise AliasingInputError(f"exact token divergences need a token-action VLA; "
                                 f"{vla.name} is continuous (use the sample-based metrics)")
    frames = np.asarray(frames)
    n_f, n_c = len(frames), len(commands)
    if prefix_tokens is None:
        prefix_tokens = vla.greedy_prefix(frames, [commands[0]] * n_f)
    images = np.repeat(frames, n_c, axis=0)
    cmds = [c for _ in range(n_f) for c in commands]
    prefix = np.repeat(np.asarray(prefix_tokens), n_c, axis=0)
    rows = []
    step = getattr(vla, "max_batch", 64)
    for i in range(0, len(images), step):  # batched, chunked only to bound memory
        rows.append(vla.action_distributions(images[i:i + step], cmds[i:i + step],
                                             prefix[i:i + step]))
    probs = np.concatenate(rows).reshape(n_f, n_c, ACTION_DIM, -1)
    return probs, np.asarray(prefix_tokens)


def continuous_samples(vla: ContinuousVLA, frames: np.ndarray, commands: Sequence[str], *,
                       n: int = 32, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Samples (F, C, n, chunk*action_dim) under common random numbers (the same ``n`` noise
    draws for every command of a frame), and floor samples (F, C, n, ...) from fresh noise."""
    rng = np.random.default_rng(seed)
    n_c = len(commands)
    out, fresh = [], []
    for frame in np.asarray(frames):
        per = []
        for _ in range(2):
            noise = rng.standard_normal(vla.noise_shape(n)).astype(np.float32)
            imgs = np.repeat(frame[None], n * n_c, axis=0)
            cmds = [c for c in commands for _ in range(n)]
            acts = vla.sample_actions(imgs, cmds, np.tile(noise, (n_c,) + (1,) * (noise.ndim - 1)))
            per.append(acts.reshape(n_c, n, -1))
        out.append(per[0])
        fresh.append(per[1])
    return np.stack(out), np.stack(fresh)


# ---- tables ------------------------------------------------------------------------------


def _cmd_cols(prefix: str, c: Command, i: int) -> dict:
    return {f"{prefix}": i, f"cmd_{prefix}": c.text, f"family_{prefix}": c.family,
            f"kind_{prefix}": c.kind, f"refers_{prefix}": c.refers_to}


def divergence_table(vla: Any, obs: Observations, commands: Sequence[str | Command], *,
                     n: int | None = None, metric: str | None = None, alpha: float = 0.05,
                     repeats: int = 200, seed: int = 0, mode: str = "auto",
                     permutations: int = 100,
                     spec: EpisodeSpec | None = None) -> pd.DataFrame:
    """Per frame and ordered command pair ``(i, j)``, ``i != j``: every divergence, the
    self-divergence floor, the p-value and the aliasing flag of the decision ``metric``.

    ``mode``: ``exact`` (token VLAs: closed form on one teacher-forced forward), ``samples``
    (continuous VLAs: MMD / energy / sliced W2 under common random numbers) or ``auto``.
    ``n`` is the samples per command the floor assumes (exact, default
    ``DEFAULT_N_EXACT``) or draws (samples, default ``DEFAULT_N_SAMPLES``). Pass
    ``spec`` to check that ``obs`` were recorded on that episode.

    Raises:
        AliasingInputError: fewer than two commands, observations from another task or
            episode, or exact mode on a continuous VLA.
    """
    cmds = as_commands(commands)
    check_observations(obs, spec if spec is not None else obs.spec)
    texts = [c.text for c in cmds]
    if mode == "auto":
        mode = "exact" if isinstance(vla, TokenActionVLA) else "samples"
    if mode == "exact":
        return _exact_table(vla, obs, cmds, texts, n=n or DEFAULT_N_EXACT, metric=metric or "js", alpha=alpha,
                            repeats=repeats, seed=seed)
    if mode == "samples":
        if not isinstance(vla, ContinuousVLA):
            raise AliasingInputError("sample-based divergences need a continuous VLA "
                                     "(sample_actions with caller noise)")
        return _sample_table(vla, obs, cmds, texts, n=n or DEFAULT_N_SAMPLES, metric=metric or "mmd2", alpha=alpha,
                             seed=seed, permutations=permutations)
    raise AliasingInputError(f"unknown mode {mode!r}; choose exact, samples or auto")


def _exact_table(vla: TokenActionVLA, obs: Observations, cmds: list[Command],
                 texts: list[str], *, n: int, metric: str, alpha: float, repeats: int,
                 seed: int) -> pd.DataFrame:
    probs, _ = token_distributions(vla, obs.frames, texts)
    centers = vla.bin_centers()
    rng = np.random.default_rng(seed)
    rows = []
    sym = metric in dv.SYMMETRIC
    for f in range(len(obs.frames)):
        # One simulated bank and null per command and frame, reused by all its pairs.
        banks = [dv.empirical_bank(probs[f, c], n, repeats, rng) for c in range(len(cmds))]
        nulls = [dv.token_floor(probs[f, c], n, metric=metric, centers=centers, bank=banks[c])
                 for c in range(len(cmds))]
        done: dict[tuple[int, int], dict] = {}
        for i in range(len(cmds)):
            for j in range(len(cmds)):
                if i == j:
                    continue
                p, q = probs[f, i], probs[f, j]
                if sym and (j, i) in done:  # symmetric metric: mirror the test
                    test = done[(j, i)]
                else:
                    test = dv.token_divergence_test(
                        p, q, n=n, metric=metric, centers=centers, alpha=alpha,
                        banks=(banks[i], banks[j]),
                        null=np.concatenate([nulls[i], nulls[j]])).to_dict()
                    done[(i, j)] = test
                per_dim = dv.token_divergences(p, q, centers)
                rows.append({"frame": f, "step": obs.steps[f] if obs.steps else f,
                             **_cmd_cols("i", cmds[i], i), **_cmd_cols("j", cmds[j], j),
                             **{m: float(v.sum()) for m, v in per_dim.items()},
                             "joint_kl": float(dv.joint_kl(p, q)),
                             # Greedy rollouts act on the argmax: share of dims that agree.
                             "greedy_match": float(np.mean(p.argmax(-1) == q.argmax(-1))),
                             **{f"js_d{d}": float(per_dim["js"][d]) for d in range(ACTION_DIM)},
                             "floor_i": float(nulls[i].mean()),
                             "floor_j": float(nulls[j].mean()),
                             **{k: v for k, v in test.items() if k != "value"}})
    return pd.DataFrame(rows)


def _sample_table(vla: ContinuousVLA, obs: Observations, cmds: list[Command],
                  texts: list[str], *, n: int, metric: str, alpha: float, seed: int,
                  permutations: int) -> pd.DataFrame:
    x, fresh = continuous_samples(vla, obs.frames, texts, n=n, seed=seed)
    rows = []
    for f in range(len(obs.frames)):
        floors = [dv.CONTINUOUS_METRICS[metric](x[f, c], fresh[f, c]) for c in range(len(cmds))]
        for i in range(len(cmds)):
            for j in range(len(cmds)):
                if i == j:
                    continue
                test = dv.continuous_divergence_test(x[f, i], x[f, j], fresh[f, i],
                                                     metric=metric, alpha=alpha,
                                                     permutations=permutations,
                                                     rng=seed + f)
                others = {m: fn(x[f, i], x[f, j]) for m, fn in dv.CONTINUOUS_METRICS.items()}
                rows.append({"frame": f, "step": obs.steps[f] if obs.steps else f,
                             **_cmd_cols("i", cmds[i], i), **_cmd_cols("j", cmds[j], j),
                             **others, "floor_i": floors[i], "floor_j": floors[j],
                             "floor_mean": max(floors[i], floors[j]),
                             "floor_q": max(floors[i], floors[j]),
                             "sampled_mean": test.value,
                             **{k: v for k, v in test.to_dict().items()
                                if k not in ("value", "floor")}})
    return pd.DataFrame(rows)


def pair_summary(table: pd.DataFrame, *, level: float = 0.95, seed: int = 0) -> pd.DataFrame:
    """One row per ordered pair: decision metric averaged over frames with a bootstrap
    interval over frames, the averaged floor and power, ``frames_aliased`` (the share of
    frames at which the pair is within the floor) and ``aliased``: within the floor at every
    frame (no observation of the trajectory tells the two commands apart at N samples).
    """
    metric = str(table["metric"].iloc[0])
    keys = [c for c in table.columns if c[:-1] in ("", "cmd_", "family_", "kind_", "refers_")
            and c[-1] in "ij"]
    rows = []
    for _, g in table.groupby(["i", "j"], sort=True):
        first = g.iloc[0]
        lo, hi = dv.bootstrap_ci(g[metric].to_numpy(), level=level, rng=seed)
        rows.append({**{k: first[k] for k in keys}, "metric": metric,
                     "value": float(g[metric].mean()), "ci_lo": lo, "ci_hi": hi,
                     "floor": float(g["floor_mean"].mean()), "floor_q": float(g["floor_q"].mean()),
                     "power": float(g["power"].mean()) if "power" in g else float("nan"),
                     # What an N-sample experiment would measure, relative to the floor;
                     # > 1 at some frame roughly means "told apart" there.
                     "sampled": float(g["sampled_mean"].mean()),
                     "floor_ratio_max": float((g["sampled_mean"] / g["floor_q"].where(
                         g["floor_q"] > 0)).max()),
                     "p_value_min": float(g["p_value"].min()),
                     "frames_aliased": float(g["aliased"].mean()),
                     # A difference at any observation can change the rollout, so a pair is
                     # aliased only if no frame tells the two commands apart. (False
                     # "distinct" frames are rare: they need the median N-sample draw of
                     # identical distributions above the null's 1 - alpha quantile.)
                     "aliased": bool(g["aliased"].all()),
                     **({"greedy_match": float(g["greedy_match"].mean())}
                        if "greedy_match" in g else {}),
                     "frames": len(g), "n": int(first["n"])})
    return pd.DataFrame(rows)


def matrix(pairs: pd.DataFrame, column: str = "value", labels: str = "cmd") -> pd.DataFrame:
    """Square (C x C) matrix of ``column`` from :func:`pair_summary` (diagonal 0 / True)."""
    n = int(max(pairs["i"].max(), pairs["j"].max())) + 1
    diag = True if pairs[column].dtype == bool else 0.0
    m = np.full((n, n), diag, dtype=object if diag is True else float)
    for r in pairs.itertuples():
        m[r.i, r.j] = getattr(r, column)
    names = {int(r.i): r.cmd_i for r in pairs.itertuples()}
    idx = [names[k] if labels == "cmd" else k for k in range(n)]
    return pd.DataFrame(m, index=idx, columns=idx)


def aliasing_classes(pairs: pd.DataFrame, n: int | None = None) -> list[list[int]]:
    """Aliasing classes: connected components of the graph joining commands aliased in
    both directions (sorted by their smallest member)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = n or int(max(pairs["i"].max(), pairs["j"].max())) + 1
    both = pairs[pairs["aliased"]]
    sym = set(zip(both["i"], both["j"]))
    edges = [(a, b) for a, b in sym if (b, a) in sym]
    rows = [a for a, _ in edges] or [0]
    cols = [b for _, b in edges] or [0]
    data = [1] * len(edges) or [0]
    _, labels = connected_components(coo_matrix((data, (rows, cols)), shape=(n, n)),
                                     directed=False)
    groups: dict[int, list[int]] = {}
    for i, lab in enumerate(labels):
        groups.setdefault(int(lab), []).append(i)
    return sorted(groups.values(), key=lambda g: g[0])


def aliasing_rate(pairs: pd.DataFrame, members: Sequence[int]) -> dict[str, float]:
    """A group's aliasing: ``pair_rate`` (aliased unordered pairs / all pairs, aliased meaning
    both directions) and ``redundancy`` (``1 - classes / size``: the share of the group's
    candidates that add no behaviour of their own)."""
    members = sorted(set(int(m) for m in members))
    sub = pairs[pairs["i"].isin(members) & pairs["j"].isin(members)]
    if len(members) < 2:
        return {"size": len(members), "pair_rate": float("nan"), "redundancy": 0.0}
    al = set(zip(sub.loc[sub["aliased"], "i"], sub.loc[sub["aliased"], "j"]))
    unordered = [(a, b) for k, a in enumerate(members) for b in members[k + 1:]]
    rate = float(np.mean([(a, b) in al and (b, a) in al for a, b in unordered]))
    remap = {m: k for k, m in enumerate(members)}
    local = sub.assign(i=sub["i"].map(remap), j=sub["j"].map(remap))
    n_classes = len(aliasing_classes(local, len(members)))
    return {"size": len(members), "pair_rate": rate, "redundancy": 1 - n_classes / len(members)}


def aliasing_rates(pairs: pd.DataFrame, commands: Sequence[Command],
                   reference: int = 0) -> pd.DataFrame:
    """Per family (and per edit kind): the share of its commands aliased with the
    ``reference`` command (``rate_vs_base``), and the family's own :func:`aliasing_rate`."""
    cmds = as_commands(commands)
    ref = pairs[(pairs["i"] == reference)].set_index("j")["aliased"]
    rows = []
    for level in ("family", "kind"):
        groups: dict[tuple[str, str], list[int]] = {}
        for k, c in enumerate(cmds):
            if k != reference:
                groups.setdefault((c.family, c.kind if level == "kind" else "*"), []).append(k)
        for (fam, kind), members in groups.items():
            rate = aliasing_rate(pairs, members)
            rows.append({"level": level, "family": fam, "kind": kind,
                         "rate_vs_base": float(ref.reindex(members).astype(float).mean()),
                         "n": len(members), "pair_rate": rate["pair_rate"],
                         "redundancy": rate["redundancy"]})
    return pd.DataFrame(rows)


# ---- outcomes ----------------------------------------------------------------------------


def rollout_outcomes(env: Any, vla: Any, spec: EpisodeSpec, commands: Sequence[str | Command],
                     *, rollouts: int = 1, temperature: float = 0.0,
                     seed: int = 0) -> pd.DataFrame:
    """Success rate of each command on ``spec`` over ``rollouts`` episodes
    (:func:`grounder.rollout.run_episode`; greedy unless ``temperature > 0``, then sampled
    with seeds ``seed + r``).

    Repeated greedy episodes are not redundant: the CPU simulator is not bit-reproducible
    across resets, so one greedy episode per command carries outcome noise of its own.
    """
    from grounder.envs.scene import MAX_STEPS
    from grounder.rollout import run_episode

    rows = []
    for k, c in enumerate(as_commands(commands)):
        succ = []
        for r in range(rollouts):
            res = run_episode(env, vla, spec, c.text, temperature=temperature,
                              sampling_seed=seed + r if temperature > 0 else None,
                              max_steps=MAX_STEPS[spec.start])
            succ.append(float(res.success))
        rows.append({"i": k, "cmd": c.text, "family": c.family, "kind": c.kind,
                     "success": float(np.mean(succ)), "rollouts": rollouts})
    return pd.DataFrame(rows)


def divergence_vs_outcome(pairs: pd.DataFrame, outcomes: pd.DataFrame) -> pd.DataFrame:
    """Unordered pairs with their divergence, aliasing flag and outcome difference
    ``|success_i - success_j|``."""
    s = outcomes.set_index("i")["success"]
    sub = pairs[pairs["i"] < pairs["j"]].copy()
    rev = pairs.set_index(["j", "i"])["aliased"]
    sub["aliased"] = [bool(a and rev.get((i, j), False)) for a, i, j in
                      zip(sub["aliased"], sub["i"], sub["j"])]
    sub["success_i"] = sub["i"].map(s)
    sub["success_j"] = sub["j"].map(s)
    sub["outcome_diff"] = (sub["success_i"] - sub["success_j"]).abs()
    return sub.reset_index(drop=True)


def outcome_agreement(vs: pd.DataFrame) -> pd.DataFrame:
    """Does low divergence predict equal success? Mean outcome difference and the share of
    equal outcomes for aliased vs non-aliased pairs, plus the Spearman correlation of
    divergence and outcome difference."""
    from scipy.stats import spearmanr

    rows = []
    for flag, g in vs.groupby("aliased"):
        rows.append({"aliased": bool(flag), "pairs": len(g),
                     "mean_outcome_diff": float(g["outcome_diff"].mean()),
                     "equal_outcome": float((g["outcome_diff"] == 0).mean())})
    out = pd.DataFrame(rows)
    varied = vs["outcome_diff"].nunique() > 1 and vs["value"].nunique() > 1
    out["spearman_value_vs_diff"] = (float(spearmanr(vs["value"], vs["outcome_diff"])[0])
                                     if varied else float("nan"))
    return out
