"""Do a command policy's commands depend on the generation batch? (issue 25)

    python benchmarks/policy_batch_invariance.py --episodes 36 --batches 6,12

On the first frames of ``--episodes`` held-out VL-Think episodes (test split, tasks
interleaved so every batch mixes them; rendered once into ``--frames-cache``) each policy
model (``--models``: ``tiny`` = the random-init tiny Qwen2-VL, ``embedded`` = the shipped
grounder before GRPO, ``grounder`` = it with the shipped GRPO adapter; a model that does
not load is skipped with a note) writes one command per episode, as the evaluator does,
with batch size 1 (the reference) and with each of ``--batches``, on the episodes in order
and shuffled. Each row counts the commands (and raw completions) that differ from the
batch-1 reference, for:

- ``before``: the sampler of before issue 25 (``CommandPolicy.row_sampling = False``: one
  ``torch.manual_seed`` per call, HF's batched multinomial) and the evaluator's old seed
  per chunk (``seed * 1_000_003 + first index``);
- ``old_sampler``: that sampler with one seed for every chunk (the sampler's share alone);
- ``after``: per-row generators (:class:`grounder.policy.vlm.RowSampler`) and one seed per
  evaluation seed, as ``grounder.evaluate`` now generates.

``--temperatures`` (default ``0.6,0``: the evaluator's sampling, then greedy) and the
seconds of each pass are recorded. Prints the table and writes
``policy_batch_invariance.csv`` under ``--out``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from grounder.args import arg, parse_config

PROG = "python benchmarks/policy_batch_invariance.py"
FRAMES_CACHE = "data/policy_batch_invariance/first_frames.npz"


@dataclass
class Config:
    """Arguments of ``python benchmarks/policy_batch_invariance.py`` (each field is a
    flag)."""

    episodes: int = arg(36, "held-out VL-Think episodes (first frames), task-interleaved")
    batches: str = arg("6,12", "batch sizes compared with batch 1")
    models: str = arg("tiny,embedded,grounder", "policy models: tiny (random-init tiny "
                      "Qwen2-VL), embedded (shipped grounder before GRPO), grounder (with "
                      "the shipped GRPO adapter)")
    temperatures: str = arg("0.6,0", "comma-separated sampling temperatures (0: greedy)")
    modes: str = arg("before,old_sampler,after", "comma-separated samplers compared: "
                     "before, old_sampler, after")
    seed: int = arg(0, "generation seed, and the seed of the shuffled order")
    frames_cache: str = arg(FRAMES_CACHE, "the .npz the first frames are rendered into once")
    out: str = arg("benchmarks/results", "folder of policy_batch_invariance.csv")


def episodes(n: int) -> list:
    """``n`` VL-Think test episodes, task-interleaved (seed 0 of every task, then seed 1...)."""
    from grounder.envs import TASK_INFO, VL_THINK, sample_spec

    per_task = -(-n // len(VL_THINK))
    return [sample_spec(t, s, "test", TASK_INFO[t].default_start)
            for s in range(per_task) for t in VL_THINK][:n]


def load(model: str, temperature: float):
    """The policy of a ``--models`` name at ``temperature`` (thinking as the model's own)."""
    from grounder.policy import PolicyConfig, load_policy
    from grounder.policy.vlm import SHIPPED_ADAPTER

    if model == "tiny":
        cfg = PolicyConfig(tiny=True, max_new_tokens=24, temperature=temperature)
    elif model == "grounder":
        cfg = PolicyConfig(adapter=str(SHIPPED_ADAPTER), temperature=temperature)
    else:
        cfg = PolicyConfig(model=model, temperature=temperature)
    return load_policy(cfg)


def commands(policy, frames: np.ndarray, instructions: list[str], order: np.ndarray,
             batch: int, seed: int, mode: str) -> tuple[list[str], list[str], float]:
    """(commands, completions) per episode (original order) generated in chunks of
    ``batch`` over ``order``; and the seconds it took."""
    policy.row_sampling = mode == "after"
    same_seed = mode in ("after", "old_sampler")
    cmd: list[str] = [""] * len(order)
    text: list[str] = [""] * len(order)
    t0 = time.perf_counter()
    for lo in range(0, len(order), batch):
        idx = order[lo: lo + batch]
        chunk_seed = seed if same_seed else seed * 1_000_003 + lo
        outs = policy.generate(frames[idx], [instructions[i] for i in idx], seed=chunk_seed,
                               count=False)
        for i, o in zip(idx, outs):
            cmd[i], text[i] = o.command, o.completion
    return cmd, text, time.perf_counter() - t0


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point."""
    a = parse_config(Config, argv, PROG, __doc__)

    import torch

    from grounder.policy import PolicyLoadError
    from grounder.recipes.warm_start import first_frames

    torch.set_num_threads(1)
    specs = episodes(a.episodes)
    frames = first_frames(specs, a.frames_cache)
    instructions = [s.instruction for s in specs]
    n = len(specs)
    shuffled = np.random.default_rng(a.seed).permutation(n)
    rows = []
    for model in a.models.split(","):
        for temperature in (float(t) for t in a.temperatures.split(",")):
            try:
                policy = load(model, temperature)
            except PolicyLoadError as err:
                print(f"{model}: skipped ({str(err).splitlines()[0]})")
                break
            for mode in a.modes.split(","):
                ref_cmd, ref_text, ref_s = commands(policy, frames, instructions,
                                                    np.arange(n), 1, a.seed, mode)
                for batch in (int(b) for b in a.batches.split(",")):
                    for order_name, order in (("in order", np.arange(n)),
                                              ("shuffled", shuffled)):
                        cmd, text, secs = commands(policy, frames, instructions, order,
                                                   batch, a.seed, mode)
                        rows.append({
                            "model": model, "temperature": temperature, "mode": mode,
                            "batch": batch, "order": order_name, "episodes": n,
                            "commands_changed": sum(x != y for x, y in zip(cmd, ref_cmd)),
                            "completions_changed": sum(x != y
                                                       for x, y in zip(text, ref_text)),
                            "seconds": round(secs, 2), "seconds_batch1": round(ref_s, 2)})
                        print(rows[-1], flush=True)
    df = pd.DataFrame(rows)
    print(df.to_string(index=False))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "policy_batch_invariance.csv", index=False)
    print(f"wrote {out / 'policy_batch_invariance.csv'}")


if __name__ == "__main__":
    main()
