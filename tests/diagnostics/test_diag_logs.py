"""Reading logs: the trainer's format, the engine's and the evaluator's; bad lines."""

from __future__ import annotations

import csv
import json

import pytest

from diagnostics.logs import COLUMNS, LogError, candidates, load_log
from diagnostics.synthetic import make_records

TRAINER_KEYS = {
    "step", "group", "candidate", "role", "task", "family", "episode_seed", "split", "start",
    "spec", "instruction", "completion", "command", "fallback", "rollout", "sampling_seed",
    "success", "success_any", "grasped_any", "consecutive_grasp", "on_wrong_target_any",
    "grasped_wrong_object", "steps", "value", "reward", "shared_with", "time",
}


def test_synthetic_records_have_exactly_the_trainer_format():
    from grounder.envs import EpisodeSpec, sample_spec

    recs = make_records(steps=2, groups_per_step=3, group_size=3, rollouts=2, seed=1)
    assert all(set(r) == TRAINER_KEYS for r in recs)
    base = [r for r in recs if r["role"] == "baseline"]
    cand = [r for r in recs if r["role"] == "candidate"]
    assert base and cand
    assert all(r["candidate"] == -1 and r["reward"] is None and r["completion"] is None
               for r in base)
    assert all(0 <= r["candidate"] < 3 and isinstance(r["reward"], float) for r in cand)
    r = recs[0]
    assert r["spec"] == sample_spec(r["task"], r["episode_seed"], r["split"], r["start"]).to_dict()
    EpisodeSpec.from_dict(json.loads(json.dumps(r["spec"])))  # survives JSON
    assert make_records(steps=2, seed=1) == make_records(steps=2, seed=1)


def test_trainer_log_with_a_truncated_last_line(small_log):
    loaded = load_log(small_log)
    assert loaded.skipped == 1 and loaded.reasons == {"truncated or invalid JSON": 1}
    assert loaded.first_bad[0][0] == loaded.lines  # the last line
    assert "skipped 1 malformed" in loaded.skipped_line()
    df = loaded.frame
    assert list(df.columns) == list(COLUMNS) and len(df) == loaded.lines - 1
    assert set(df["role"]) == {"candidate", "baseline"} and df["step"].max() == 5
    table = candidates(df)
    assert (table["rollouts"] >= 1).all() and table["success"].between(0, 1).all()
    with pytest.raises(LogError, match="malformed record at line"):
        load_log(small_log, strict=True)


def test_engine_records_default_step_role_group_and_candidate(tmp_path):
    from grounder.envs import sample_spec

    a, b = sample_spec("traffic", 1, "test", "grasped"), sample_spec("color", 2, "test",
                                                                     "grasped")
    path = tmp_path / "engine.jsonl"
    lines = []
    for spec, command, ok in [(a, a.instruction, False), (a, "put carrot on the red board", True),
                              (a, "put carrot on the red board", False), (b, "go left", True)]:
        lines.append(json.dumps({
            "spec": spec.to_dict(), "command": command, "vla": {"name": "minivla"},
            "sampling_seed": None, "success": ok, "success_any": ok, "grasped_any": True,
            "consecutive_grasp": True, "on_wrong_target_any": not ok,
            "grasped_wrong_object": False, "steps": 80}))
    path.write_text("\n".join(lines) + "\n")
    df = load_log(path).frame
    assert set(df["format"]) == {"engine"} and (df["step"] == 0).all()
    assert (df["role"] == "candidate").all()
    assert df["group"].tolist() == [0, 0, 0, 1]
    assert df["candidate"].tolist() == [0, 1, 1, 0] and df["rollout"].tolist() == [0, 0, 1, 0]
    assert df["is_rewrite"].tolist() == [False, True, True, True]


def test_evaluator_csv(tmp_path):
    from grounder.envs import sample_spec

    path = tmp_path / "episodes.csv"
    cols = ["family", "task", "start", "eval_seed", "episode", "policy", "command", "contract",
            "fallback", "success", "success_any", "grasped_any", "wrong_target",
            "wrong_object", "steps"]
    spec = sample_spec("traffic", 10000, "test", "grasped")
    rows = [["vl_think", "traffic", "grasped", 1, 10000, "raw", spec.instruction, False, "",
             False, False, True, True, False, 90],
            ["vl_think", "traffic", "grasped", 1, 10000, "oracle", "put carrot on red", False,
             "", True, True, True, False, False, 50],
            ["vl_think", "nope", "grasped", 1, 3, "raw", "x", False, "", True, True, True,
             False, False, 50]]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        w.writerows(rows)
    loaded = load_log(path)
    assert loaded.skipped == 1 and "unknown task" in loaded.first_bad[0][1]
    df = loaded.frame
    assert df["role"].tolist() == ["baseline", "candidate"]
    assert df["spec"].iloc[0] == spec.to_dict() and df["split"].iloc[0] == "test"
    assert df["on_wrong_target_any"].tolist() == [True, False]
    assert df["instruction"].iloc[1] == spec.instruction
    # The run's eval.json names its split; a raw command that does not match the decoded
    # episode's instruction is a wrong split and is skipped as such.
    (tmp_path / "eval.json").write_text(json.dumps({"config": {"split": "train"}}))
    wrong = load_log(path)
    assert wrong.reasons["raw command is not the instruction of traffic/train/grasped/10000 "
                         "(wrong split?)"] == 1
    assert set(wrong.frame["split"]) == {"train"}


@pytest.mark.parametrize(("content", "needle"), [
    (None, "no such log"),
    ("", "log is empty"),
    ("\n\n", "log is empty"),
    ('{"step": 0, "command": "put carr', "no usable rollout record"),
    ('{"step": 0}\n[1, 2]\n', "no usable rollout record"),
])
def test_unusable_logs_raise_one_line(tmp_path, content, needle):
    path = tmp_path / "rollouts.jsonl"
    if content is not None:
        path.write_text(content)
    with pytest.raises(LogError, match=needle) as err:
        load_log(path)
    assert "\n" not in str(err.value)


def test_malformed_records_are_counted_by_reason(tmp_path, small_log):
    good = small_log.read_text().splitlines()[:6]
    bad = ['{"command": "x"}', "not json", '{"spec": 3, "command": "x", "success": true}',
           json.dumps({**json.loads(good[0]), "success": "maybe"})]
    path = tmp_path / "mixed.jsonl"
    path.write_text("\n".join(good[:3] + bad + good[3:]) + "\n")
    loaded = load_log(path)
    assert len(loaded.frame) == 6 and loaded.skipped == 4
    assert loaded.reasons["truncated or invalid JSON"] == 1
    assert loaded.reasons["spec is not an object"] == 1
    assert loaded.reasons["success is not a boolean"] == 1


def test_a_gzip_compressed_log_reads_as_the_plain_one(small_log, tmp_path):
    import gzip

    from grounder.rollout import RolloutLog

    packed = tmp_path / "rollouts.jsonl.gz"
    packed.write_bytes(gzip.compress(small_log.read_bytes()))
    plain, compressed = load_log(small_log), load_log(packed)
    assert compressed.frame.equals(plain.frame) and compressed.skipped == plain.skipped
    assert RolloutLog.read(packed) == RolloutLog.read(small_log)


@pytest.mark.parametrize("log", ["benchmarks/results/grpo_v2/rollouts.jsonl",
                                 "benchmarks/results/grpo_v3/rollouts.jsonl.gz",
                                 "benchmarks/results/grounder_tower_140_more_data/grpo_ws15/"
                                 "rollouts.jsonl.gz",
                                 "benchmarks/results/grpo_rl4vla/rollouts.jsonl.gz",
                                 "benchmarks/results/grpo_aliasing_v3/rollouts.jsonl.gz",
                                 "benchmarks/results/grpo_aliasing_rl4vla/rollouts.jsonl.gz",
                                 "benchmarks/results/grpo_aliasing_rl4vla/pick_place/"
                                 "rollouts.jsonl.gz",
                                 "benchmarks/results/grpo_v3_embedded_v1/"
                                 "rollouts_steps1-300.jsonl.gz"])
def test_kept_training_logs_have_no_malformed_line(log):
    from pathlib import Path

    loaded = load_log(Path(__file__).parents[2] / log, strict=True)
    steps = set(loaded.frame["step"])
    assert loaded.skipped == 0 and steps == set(range(max(steps) + 1)) and max(steps) >= 99
