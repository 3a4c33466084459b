"""Does a VLA that takes the robot state act on it? Its grasp decisions under the true,
a swapped and a missing state.

    python benchmarks/minivla_state_use.py --checkpoints q3a=data/q3a/final

On the scripted expert's RL4VLA ``pick`` demonstrations (shards with ``states``,
``grounder.recipes.demos``), four frames of each episode decide the grasp: two of the
descent (``descend``: 4-8 cm above the object, ``last_descent``: ~1 cm above it; the
expert keeps the fingers open), the ``close`` (at the object) and the first frame of the
``lift`` (the fingers shut on it, the hand about to rise). For each, the teacher-forced
probability that the z action and the gripper action land within ``TOLERANCE`` (in
normalised action units: 1 cm of z) of the expert's (the exact distributions of
``action_distributions``, the expert's earlier tokens as the prefix) with

- the frame's own state (``true``);
- the state of the frame's partner in the same episode (``swapped``: descend <-> lift,
  last_descent <-> close), so the image says one phase and the state another;
- no state (``missing``: the model's missing-state token).

A policy that reads its state loses probability under ``swapped``; one that ignores it
scores the three alike. A checkpoint that reads no state gets ``missing`` only. Writes
``minivla_state_use.csv`` and ``.png`` under ``--out``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import ArgsError, MiniVLAsArgs, arg, parse_benchmark
from grounder.results import save_csvs

PROG = "python benchmarks/minivla_state_use.py"
PHASES = ("descend", "last_descent", "close", "lift")
PARTNER = {"descend": "lift", "lift": "descend", "last_descent": "close",
           "close": "last_descent"}
Z, GRIPPER = 2, 6
TOLERANCE = 0.1  # normalised action units: 1 cm of z, any close / open for the gripper


@dataclass
class Config(MiniVLAsArgs):
    """Arguments of ``python benchmarks/minivla_state_use.py`` (each field is a flag)."""

    demos: str = arg("data/pp_demos", "folder of RL4VLA pick shards with states")
    tasks: str = arg("multi_carrot,multi_plate,pepper", "tasks, comma-separated")
    episodes: int = arg(40, "episodes per task (the shard's first ones)")
    out: str = arg("benchmarks/results/minivla_state_use", "output folder")

    def check(self) -> None:
        """Checkpoints, then every task's shard and its states (one line, exit 2)."""
        super().check()
        for task in self.tasks.split(","):
            shard = Path(self.demos) / f"{task}_pick.npz"
            if not shard.is_file():
                raise ArgsError(f"no shard {shard}; record it with python -m "
                                "grounder.recipes.demos --tasks rl4vla --start pick")
            with np.load(shard) as data:
                if "states" not in data.files:
                    raise ArgsError(f"{shard} has no robot states; record it again with "
                                    "python -m grounder.recipes.demos")
        if self.episodes < 1:
            raise ArgsError("--episodes must be >= 1")


def decision_frames(demos: str, task: str, episodes: int) -> pd.DataFrame:
    """The four grasp-deciding frames of the shard's first ``episodes`` episodes."""
    from grounder.envs.language import oracle_command
    from grounder.envs.spec import EpisodeSpec

    shard = Path(demos) / f"{task}_pick.npz"
    with np.load(shard) as data:
        actions, episode = data["actions"], data["episode"]
        frames, states = data["frames"], data["states"]
    specs = [EpisodeSpec.from_dict(json.loads(line))
             for line in shard.with_suffix(".jsonl").read_text().splitlines()]
    rows = []
    for ep in np.unique(episode)[:episodes]:
        idx = np.flatnonzero(episode == ep)
        shut = np.flatnonzero(actions[idx, GRIPPER] < 0)
        if not len(shut) or shut[0] < 2 or shut[0] + 3 >= len(idx):
            continue
        c = shut[0]
        for phase, k in zip(PHASES, (c - 2, c - 1, c, c + 3)):
            i = idx[k]
            rows.append({"task": task, "episode": int(ep), "phase": phase,
                         "command": oracle_command(specs[int(ep)]), "frame": frames[i],
                         "state": states[i], "action": actions[i]})
    return pd.DataFrame(rows)


def state_use(vla, data: pd.DataFrame, batch: int = 32) -> pd.DataFrame:
    """Per decision frame and condition, the probability that the z and gripper actions
    land within :data:`TOLERANCE` of the expert's (teacher-forced on the expert's earlier
    tokens)."""
    from grounder.vla.action_tokens import ActionTokenizer, normalize_actions

    expert = normalize_actions(np.stack(data.action), vla.norm_stats, vla.unnorm_key)
    tokens = ActionTokenizer(vla.actions.vocab_size, vla.n_bins).encode(expert)
    centres = vla.bin_centers()
    own = np.stack(data.state)
    partner = own.copy()
    position = {(t, e, p): i for i, (t, e, p) in enumerate(zip(data.task, data.episode,
                                                               data.phase))}
    for i, (t, e, p) in enumerate(zip(data.task, data.episode, data.phase)):
        partner[i] = own[position[(t, e, PARTNER[p])]]
    conditions = {"true": own, "swapped": partner, "missing": None}
    if not vla.reads_states:
        conditions = {"missing": None}
    frames = np.stack(data.frame)
    rows = []
    for name, states in conditions.items():
        probs = np.concatenate([
            vla.action_distributions(
                frames[i:i + batch], list(data.command[i:i + batch]), tokens[i:i + batch],
                states=None if states is None else states[i:i + batch])
            for i in range(0, len(data), batch)])
        for dim, label in ((Z, "z"), (GRIPPER, "gripper")):
            near = np.abs(centres[None] - expert[:, dim, None]) <= TOLERANCE
            p = (probs[:, dim] * near).sum(-1)
            rows += [{"task": t, "phase": ph, "condition": name, "token": label, "p_expert": v}
                     for t, ph, v in zip(data.task, data.phase, p)]
    return pd.DataFrame(rows)


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point."""
    a = parse_benchmark(Config, argv, PROG, __doc__)
    import seaborn as sns

    data = pd.concat([decision_frames(a.demos, t, a.episodes) for t in a.tasks.split(",")],
                     ignore_index=True)
    print(f"{len(data)} decision frames from {data.groupby('task').episode.nunique().sum()} "
          "episodes")
    parts = []
    for name, vla in a.named_minivlas():
        parts.append(state_use(vla, data).assign(checkpoint=name))
    steps = pd.concat(parts, ignore_index=True)
    table = (steps.groupby(["checkpoint", "token", "phase", "condition"], sort=False)
             .p_expert.mean().unstack("condition"))
    table = table[[c for c in ("true", "swapped", "missing") if c in table]].reset_index()
    out = save_csvs(a.out, {"minivla_state_use.csv": table})
    print(table.round(3).to_string(index=False))
    grid = sns.catplot(data=steps, x="phase", y="p_expert", hue="condition", row="token",
                       col="checkpoint", kind="bar", order=list(PHASES), height=2.8,
                       aspect=1.4, errorbar=None)
    grid.set_axis_labels("", "p(within 0.1 of the expert)")
    grid.savefig(out / "minivla_state_use.png", dpi=110, bbox_inches="tight")


if __name__ == "__main__":
    main()
