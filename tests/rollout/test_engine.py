"""Rollout engine: determinism, cache, JSONL log, crash recovery, Ray — on a fake env.

The fake env (``fake_env.py``) has the suite's interface without the simulator, so these
tests are fast; ``test_engine_sim.py`` repeats the key ones on the real simulator.
"""

from __future__ import annotations

import json
import os
import signal

import pytest
import torch
from fake_env import FakeEnv, make_fake_env

from grounder.envs import sample_spec
from grounder.rollout import (
    RolloutConfig,
    RolloutEngine,
    RolloutLog,
    RolloutResult,
    parse_workers,
    run_episode,
)

FACTORY = f"{make_fake_env.__module__}:make_fake_env"
FIELDS = ("success", "success_any", "grasped_any", "on_wrong_target_any", "steps", "command")


def outcome(results: list[RolloutResult]) -> list[tuple]:
    return [tuple(getattr(r, f) for f in FIELDS) + (r.spec.seed,) for r in results]


@pytest.fixture(scope="module")
def vla():
    from grounder.vla.minivla import load_minivla

    torch.set_num_threads(1)
    return load_minivla(tiny=True)


@pytest.fixture
def batch():
    specs = [sample_spec("color", i) for i in range(6)] + [sample_spec("pepper", 0)]
    commands = ["put carrot on red", "go left", "put carrot on red", "x", "y", "z", "put it"]
    return specs, commands


def cfg(**kw) -> RolloutConfig:
    return RolloutConfig(**{"workers": 2, "backend": "inline", "env_factory": FACTORY, **kw})


def test_same_results_twice_and_equal_to_run_episode(vla, batch):
    specs, commands = batch
    with RolloutEngine(vla, cfg(cache=False)) as eng:
        a = eng.run(specs, commands)
        b = eng.run(specs, commands)
    assert outcome(a) == outcome(b)
    ref = [run_episode(FakeEnv(s.task), vla, s, c) for s, c in zip(specs, commands)]
    assert outcome(a) == outcome(ref)
    assert len({r.success for r in a}) == 2, "the fake env should give both outcomes"
    assert a[0].vla == vla.describe()


def test_sampled_results_reproducible_per_seed(vla, batch):
    specs, commands = batch
    seeds = list(range(len(specs)))
    with RolloutEngine(vla, cfg(cache=False, temperature=1.0)) as eng:
        a = eng.run(specs, commands, seeds)
        b = eng.run(specs[::-1], commands[::-1], seeds[::-1])[::-1]  # other batch mix
    assert outcome(a) == outcome(b)
    ref = [run_episode(FakeEnv(s.task), vla, s, c, temperature=1.0, sampling_seed=k)
           for k, (s, c) in enumerate(zip(specs, commands))]
    assert outcome(a) == outcome(ref)


def test_cached_pairs_are_not_resimulated(vla, batch, tmp_path):
    specs, commands = batch
    log = tmp_path / "rollouts.jsonl"
    with RolloutEngine(vla, cfg(log_path=str(log))) as eng:
        # A GRPO-like group: 8 commands on one episode, some duplicated.
        group = ["a", "b", "a", "c", "a", "b", "d", "e"]
        res = eng.run([specs[0]] * 8, group)
        assert (eng.stats.misses, eng.stats.hits) == (5, 3)
        assert outcome(res)[0] == outcome(res)[2] == outcome(res)[4]
        steps = eng.stats.steps
        again = eng.run(specs[:1] * 8, group)
        assert eng.stats.steps == steps, "cache hits must not step the simulator"
        assert (eng.stats.misses, eng.stats.hits) == (5, 11)
        assert outcome(again) == outcome(res)
        eng.run(specs, commands, sampling_seeds=None)
    assert len(RolloutLog.read(log)) == 5 + len(specs)  # one line per simulated rollout
    with RolloutEngine(vla, cfg(cache=False)) as eng:
        res = eng.run([specs[0]] * 3, ["a"] * 3)
        assert all(r is not None for r in res) and eng.stats.misses == 3
        assert len(set(outcome(res))) == 1


def test_log_tolerates_truncated_last_line_and_primes_cache(vla, batch, tmp_path):
    specs, commands = batch
    log = tmp_path / "rollouts.jsonl"
    with RolloutEngine(vla, cfg(log_path=str(log))) as eng:
        first = eng.run(specs, commands)
    with log.open("a") as fh:
        fh.write('{"spec": {"task": "col')  # a crash mid-write
    records = RolloutLog.read(log)
    assert len(records) == len(specs)
    assert RolloutResult.from_record(records[0]).spec == specs[0] or any(
        RolloutResult.from_record(r).spec == specs[0] for r in records)
    with RolloutEngine(vla, cfg(log_path=str(log))) as eng:
        again = eng.run(specs, commands)
        assert eng.stats.hits == len(specs) and eng.stats.steps == 0
        eng.run([specs[0]], ["brand new command"])  # appends after the broken line
    assert outcome(again) == outcome(first)
    lines = log.read_text().splitlines()
    assert json.loads(lines[-1])["command"] == "brand new command"
    assert len(RolloutLog.read(log)) == len(specs) + 1


def test_worker_killed_mid_episode_is_recovered(vla, batch, monkeypatch):
    specs, commands = batch
    with RolloutEngine(vla, cfg(cache=False)) as eng:
        expected = outcome(eng.run(specs, commands))
    monkeypatch.setenv("FAKE_ENV_SLOW", "0.01")  # inherited by the spawned workers
    killed = []

    def kill_once(engine: RolloutEngine, rnd: int) -> None:
        if rnd == 3 and not killed:
            pid = engine.worker_pids()[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    with RolloutEngine(vla, cfg(backend="process", cache=False)) as eng:
        got = eng.run(specs, commands, on_round=kill_once)
        assert killed and eng.stats.restarts == 1
        assert killed[0] not in eng.worker_pids()
    assert outcome(got) == expected, "a restart must not change (or fail) the episode"


@pytest.mark.slow
def test_ray_workers_same_code_path(vla, batch):
    ray = pytest.importorskip("ray")
    specs, commands = batch
    with RolloutEngine(vla, cfg(cache=False)) as eng:
        expected = outcome(eng.run(specs, commands))
    killed = []

    def kill_once(engine: RolloutEngine, rnd: int) -> None:
        if rnd == 2 and not killed:
            pid = engine.worker_pids()[1]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    try:
        with RolloutEngine(vla, cfg(backend="ray", cache=False, ray_num_cpus=2)) as eng:
            got = eng.run(specs, commands, on_round=kill_once)
            assert eng.stats.restarts == 1
    finally:
        ray.shutdown()
    assert outcome(got) == expected


def test_parse_workers_and_bad_config():
    assert parse_workers("3") == ("process", 3)
    assert parse_workers("ray") == ("ray", 2)
    assert parse_workers("ray:4") == ("ray", 4)
    with pytest.raises(ValueError, match="--workers"):
        parse_workers("gpu")
    with pytest.raises(ValueError, match="backend"):
        RolloutConfig(backend="threads")


def test_first_frames_and_input_checks(vla, batch):
    specs, commands = batch
    with RolloutEngine(vla, cfg()) as eng:
        frames = eng.first_frames(specs[:3])
        assert frames.shape == (3, 32, 32, 3) and frames.dtype.name == "uint8"
        with pytest.raises(ValueError, match="commands"):
            eng.run(specs, commands[:-1])
        with pytest.raises(ValueError, match="sampling seeds"):
            eng.run(specs, commands, [0, 1])
        assert eng.run([], []) == []


def test_cache_key_follows_the_weights_not_the_folder(tmp_path) -> None:
    """A checkpoint folder retrained in place must not hit rollouts of its old weights."""
    from grounder.vla.minivla import build_tiny_minivla, load_minivla

    folder = tmp_path / "minivla"
    keys = []
    for seed in (0, 0, 1):
        model, tokenizer = build_tiny_minivla(seed=seed)
        model.save_pretrained(folder)
        tokenizer.save_pretrained(folder)
        engine = RolloutEngine(load_minivla(folder), cfg())
        keys.append(engine.cache_key(sample_spec("color", 0), "put it", None))
    assert keys[0] == keys[1]
    assert keys[1] != keys[2]


def test_robot_states_reach_a_vla_that_reads_them(batch, monkeypatch):
    """Each batched call gets its rows' robot states (the fake hand's x follows the summed
    actions), the same as one episode at a time; an env without states is a clear error."""
    from grounder.rollout import RolloutError
    from grounder.vla.minivla import load_minivla

    reader = load_minivla(tiny=True, tiny_state_dim=4)
    seen = []
    act = reader.act

    def recording_act(images, commands, **kw):
        seen.append(kw.get("states"))
        return act(images, commands, **kw)

    monkeypatch.setattr(reader, "act", recording_act)
    specs, commands = batch
    with RolloutEngine(reader, cfg(cache=False)) as eng:
        got = eng.run(specs, commands)
    assert seen and all(s is not None and s.shape[1] == 4 for s in seen)
    assert len({float(x) for s in seen for x in s[:, 0]}) > 1  # the state follows the hand
    calls = len(seen)
    ref = [run_episode(FakeEnv(s.task), reader, s, c) for s, c in zip(specs, commands)]
    assert outcome(got) == outcome(ref) and all(s is not None for s in seen[calls:])
    blind = cfg(cache=False, env_factory=f"{make_fake_env.__module__}:make_fake_env_without_state")
    with RolloutEngine(reader, blind) as eng, pytest.raises(RolloutError, match="robot states"):
        eng.run(specs[:1], commands[:1])
    with pytest.raises(RolloutError, match="robot states"):
        run_episode(FakeEnv(specs[0].task, proprio=False), reader, specs[0], commands[0])


def test_workers_exit_quietly_when_their_parent_is_killed(tmp_path):
    """A training run stopped by hand (the parent killed) used to leave one
    ConnectionResetError traceback per simulator worker in its log."""
    import subprocess
    import sys
    from pathlib import Path

    script = tmp_path / "parent.py"
    script.write_text(
        "import os, signal, sys, time\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "import torch\n"
        "from grounder.envs import sample_spec\n"
        "from grounder.rollout import RolloutConfig, RolloutEngine\n"
        "from grounder.vla.minivla import load_minivla\n"
        "if __name__ == '__main__':  # the workers are spawned: they re-import this file\n"
        "    torch.set_num_threads(1)\n"
        f"    eng = RolloutEngine(load_minivla(tiny=True), RolloutConfig(workers=2, "
        f"backend='process', cache=False, env_factory={FACTORY!r}))\n"
        "    eng.run([sample_spec('color', 0), sample_spec('color', 1)], ['go left', 'x'])\n"
        "    print('workers', *eng.worker_pids(), flush=True)\n"
        "    for i in range(2):  # replies left unread: the kill resets the connections\n"
        "        eng._pool.send(i, ('pid',))\n"
        "    time.sleep(2)\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n")
    # the workers inherit the stderr pipe: run() returns once they have all exited
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=300, cwd=Path(__file__).parents[2])
    assert done.returncode == -signal.SIGKILL and done.stdout.startswith("workers")
    assert "Traceback" not in done.stderr, done.stderr[-2000:]
