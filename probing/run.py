"""``python -m probing.run --task public_info``: the toolkit's main job.

Linear probes on the frozen VLA's hidden states need the VLA backends (issue 3), which
have not landed yet. Until they do, this entry point runs the best end-to-end thing that
exists on the same episodes the probes will use: it decodes ``--episodes`` episodes of
``--task``, renders their first frames, runs the scripted expert on each and writes

- ``episodes.csv``: per-episode ground truth (the future probe labels: target concept,
  target position, target colour) and the expert's outcome;
- ``label_balance.png``: a seaborn figure of the label distribution and expert success;
- ``frames/``: the first frame of each episode as the VLA sees it.

The command name and its options stay stable when the probes arrive.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

from grounder.envs.tasks import SPLITS, TASKS, UnknownTaskError, resolve_tasks

LABELS = ("target", "position", "colour")


@dataclass
class ProbeRunConfig:
    """Arguments of ``probing.run``."""

    task: str = "public_info"
    """Suite task whose episodes are probed."""
    episodes: int = 24
    """Number of episodes (seeds ``seed .. seed+episodes-1``)."""
    seed: int = 0
    """First episode seed."""
    split: str = "test"
    """Episode split."""
    label: str = "target"
    """Ground-truth label to report: target, position or colour."""
    out: str = "outputs/probing"
    """Output folder."""


def parse_args(argv: list[str] | None = None) -> ProbeRunConfig:
    """Parse arguments (exit 2 with one line on bad input)."""
    d = ProbeRunConfig()
    p = argparse.ArgumentParser(prog="python -m probing.run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default=d.task, help=f"one of: {', '.join(TASKS)}")
    p.add_argument("--episodes", type=int, default=d.episodes)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--split", default=d.split, choices=SPLITS)
    p.add_argument("--label", default=d.label, choices=LABELS)
    p.add_argument("--out", default=d.out)
    a = p.parse_args(argv)
    try:
        task = resolve_tasks(a.task)[0]
    except UnknownTaskError as err:
        p.error(str(err))
    if a.episodes < 1:
        p.error(f"--episodes must be >= 1, got {a.episodes}")
    if a.seed < 0:
        p.error(f"--seed must be >= 0, got {a.seed}")
    return ProbeRunConfig(task=task, episodes=a.episodes, seed=a.seed, split=a.split,
                          label=a.label, out=a.out)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    cfg = parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import pandas as pd
    import seaborn as sns
    import torch
    from PIL import Image
    from tqdm import tqdm

    from grounder.envs import RenderBackendError, make_env, sample_spec
    from grounder.envs.expert import run_expert
    from grounder.envs.scene import CAMERA_NAME

    torch.set_num_threads(1)
    try:
        env = make_env(cfg.task, split=cfg.split)
    except RenderBackendError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = Path(cfg.out)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in tqdm(range(cfg.seed, cfg.seed + cfg.episodes), desc=f"{cfg.task} episodes"):
        spec = sample_spec(cfg.task, seed, cfg.split)
        obs, _ = env.reset(options={"spec": spec})
        Image.fromarray(obs["sensor_data"][CAMERA_NAME]["rgb"][0].cpu().numpy()).save(
            out / "frames" / f"{cfg.task}_{seed:05d}.png")
        r = run_expert(env, spec=spec)
        rows.append({
            "task": cfg.task, "seed": seed, "instruction": spec.instruction,
            "target": spec.target.name, "position": spec.target.position,
            "colour": spec.target.colour, "expert_success": r["success"],
            "steps": r["steps"],
        })
    env.close()
    df = pd.DataFrame(rows)
    df.to_csv(out / "episodes.csv", index=False)
    counts = df.groupby(cfg.label).agg(episodes=("seed", "size"),
                                       expert_success=("expert_success", "mean"))
    ax = sns.barplot(data=counts.reset_index(), x=cfg.label, y="episodes", color="tab:blue")
    ax.set(title=f"{cfg.task}: {cfg.label} labels over {cfg.episodes} episodes")
    ax.tick_params(axis="x", rotation=45)
    ax.figure.tight_layout()
    ax.figure.savefig(out / "label_balance.png", dpi=120)
    print(counts.to_string(float_format=lambda v: f"{v:.2f}"))
    print(f"expert success {100 * df.expert_success.mean():.1f}% over {len(df)} episodes")
    print("note: hidden-state probes need the VLA backends (issue 3); this run checked the "
          f"episodes and labels they will use. Outputs in {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
