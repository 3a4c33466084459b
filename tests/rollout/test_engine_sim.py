"""The rollout engine on the real simulator (slow): equal to run_episode, crash recovery."""

from __future__ import annotations

import os
import signal

import pytest

pytestmark = pytest.mark.slow

FIELDS = ("success", "success_any", "grasped_any", "consecutive_grasp",
          "on_wrong_target_any", "grasped_wrong_object", "steps")


def _outcome(results):
    return [tuple(getattr(r, f) for f in FIELDS) for r in results]


def test_engine_matches_run_episode_and_survives_a_kill():
    import torch

    torch.set_num_threads(1)
    from grounder.envs import make_env, sample_spec
    from grounder.envs.language import oracle_command
    from grounder.rollout import RolloutConfig, RolloutEngine, run_episode
    from grounder.vla.minivla import load_minivla

    vla = load_minivla(tiny=True)
    specs = [sample_spec("color", s, "test", "grasped") for s in (0, 1)]
    specs.append(sample_spec("pepper", 0, "test", "pick"))
    commands = [specs[0].instruction, oracle_command(specs[1]), specs[2].instruction]
    steps = 6
    env = make_env("color", split="test", start="grasped")
    ref = [run_episode(env, vla, s, c, max_steps=steps) for s, c in zip(specs[:2], commands)]
    env.close()
    killed = []

    def kill_once(engine, rnd):
        if rnd == 3 and not killed:
            pid = engine.worker_pids()[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    with RolloutEngine(vla, RolloutConfig(workers=2, max_steps=steps)) as eng:
        first = eng.run(specs, commands)
        assert _outcome(first[:2]) == _outcome(ref)
        assert all(r.steps == steps for r in first)
        again = RolloutEngine(vla, RolloutConfig(workers=2, max_steps=steps, cache=False))
        with again:
            second = again.run(specs, commands, on_round=kill_once)
            assert killed and again.stats.restarts == 1
        assert _outcome(second) == _outcome(first)
        cached = eng.run(specs, commands)
        assert eng.stats.hits == 3 and _outcome(cached) == _outcome(first)
