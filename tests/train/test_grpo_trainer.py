"""GRPO trainer behaviour on tiny models (TRL's trainer, PEFT LoRA, real rollout engine)."""

from __future__ import annotations

import json
import math

import pytest
import torch

from grounder.rollout import RolloutLog
from grounder.train import TrainInputError, main, parse_args, train


def _train(args, **kw):
    cfg, resume = parse_args(args)
    for k, v in kw.items():
        setattr(cfg, k, v)
    return train(cfg, resume)


def _by_step(path) -> dict[int, list[tuple]]:
    out: dict[int, list[tuple]] = {}
    for r in RolloutLog.read(path):
        out.setdefault(r["step"], []).append(
            (r["group"], r["episode_seed"], r["candidate"], r["role"], r["command"], r["reward"],
             r["success"]))
    return out


def test_few_steps_change_lora_parameters_and_only_them(run_args):
    from grounder.policy.tiny import build_tiny_qwen_vl

    result = _train(run_args(max_steps=3, save_steps=10))
    model = result["trainer"].model
    reference, _, _ = build_tiny_qwen_vl(seed=0)
    ref = dict(reference.named_parameters())
    lora_changed, others = 0, 0
    for name, p in model.named_parameters():
        if "lora_" in name:
            assert p.requires_grad
            if "lora_B" in name:  # PEFT initialises B at zero; training moves it
                lora_changed += int(p.detach().abs().sum() > 0)
            continue
        base = name.replace("base_model.model.", "").replace(".base_layer", "")
        assert not p.requires_grad, name
        assert torch.equal(p.detach(), ref[base].detach()), f"{name} changed"
        others += 1
    assert lora_changed > 0 and others > 0
    # LoRA sits on the language model's projections only, never the vision tower.
    lora_names = [n for n, _ in model.named_parameters() if "lora_" in n]
    assert all("language_model" in n for n in lora_names)
    assert not any("visual" in n for n in lora_names)
    # The saved adapter loads with PEFT.
    from peft import PeftModel

    again = PeftModel.from_pretrained(build_tiny_qwen_vl(seed=0)[0], str(result["adapter"]))
    assert any("lora_" in n for n, _ in again.named_parameters())


def test_all_equal_rewards_give_zero_advantage_and_no_nan(run_args):
    # The random-init tiny MiniVLA ignores the command, so every candidate and the
    # baseline get the same outcome: rewards are all equal.
    result = _train(run_args("equal", vla="minivla", checkpoint="tiny", max_steps=2))
    logs = [h for h in result["trainer"].state.log_history if "loss" in h]
    assert logs
    for h in logs:
        assert h["frac_reward_zero_std"] == 1.0
        assert h["reward_std"] == 0.0
        assert math.isfinite(h["loss"]) and h["loss"] == 0.0
        assert math.isfinite(h["grad_norm"])
    rewards = [r["reward"] for r in RolloutLog.read(result["adapter"].parent / "rollouts.jsonl")
               if r["role"] == "candidate"]
    assert rewards and all(r == 0.0 for r in rewards)


def test_kill_and_resume_reproduce_logged_rewards(run_args, tmp_path):
    from transformers import TrainerCallback

    full = _train(run_args("full", max_steps=4, save_steps=2))
    expected = _by_step(full["adapter"].parent / "rollouts.jsonl")
    assert set(expected) == {0, 1, 2, 3}

    class Crash(TrainerCallback):
        def on_step_end(self, args, state, control, **kw):
            if state.global_step == 3:
                raise RuntimeError("simulated crash")

    cfg, _ = parse_args(run_args("crashed", max_steps=4, save_steps=2))
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(cfg, None, callbacks=[Crash()])
    log = tmp_path / "crashed" / "rollouts.jsonl"
    assert max(_by_step(log)) == 2  # step 2 was logged before the crash
    resumed = _train(run_args("crashed", max_steps=4, save_steps=2, resume=True))
    got = _by_step(log)
    assert resumed["trainer"].state.global_step == 4
    assert set(got) == {0, 1, 2, 3}
    for step in (2, 3):  # the steps after the checkpoint: redone identically
        assert got[step] == expected[step], step
    # the resumed run's counters are the whole run's, as the uninterrupted run's are
    for key in ("requested", "groups"):  # (simulated: a resume replays cached rollouts)
        assert resumed[key] == full[key], key
    assert resumed["fallbacks"]["total"] == full["fallbacks"]["total"] == len(
        [r for r in RolloutLog.read(log) if r["role"] == "candidate"])
    assert resumed["engine"]["requested"] == full["engine"]["requested"]


def test_malformed_completions_fall_back_to_instruction_and_are_counted(run_args):
    result = _train(run_args("fallback", max_steps=1))
    records = [r for r in RolloutLog.read(result["adapter"].parent / "rollouts.jsonl")
               if r["role"] == "candidate"]
    counts = result["fallbacks"]
    assert counts["total"] == len(records) == 8
    # An untrained model writes no <answer>: every completion takes a fallback, counted.
    assert sum(counts.get(k, 0) for k in ("unclosed_answer", "after_think", "tail",
                                          "instruction")) == 8
    for r in records:
        assert r["fallback"] is not None
        assert any(ch.isalpha() for ch in r["command"])
        if r["fallback"] == "instruction":
            assert r["command"] == r["instruction"]


def test_candidate_filter_shares_rollouts_and_accounting(run_args, tmp_path):
    result = _train(run_args("filter", max_steps=1,
                             candidate_filter="train_filters:share_with_first"))
    # One group of 4 candidates + 1 baseline: the filter leaves 1 candidate to roll out.
    assert result["requested"] == 2 * (4 + 1)
    assert result["filtered"] == 2 * 3
    assert result["simulated"] <= 2 * 2
    records = [r for r in RolloutLog.read(result["adapter"].parent / "rollouts.jsonl")
               if r["role"] == "candidate"]
    shared = [r for r in records if r["shared_with"] is not None]
    assert len(shared) == 6 and all(r["shared_with"] == 0 for r in shared)
    for group in {r["group"] for r in records}:
        rewards = {r["reward"] for r in records if r["group"] == group}
        assert len(rewards) == 1  # everyone shares candidate 0's rollouts


def test_a_filter_with_starts_judges_on_each_starts_first_frame(run_args):
    result = _train(run_args("filter_starts", max_steps=1,
                             candidate_filter="train_filters:ShareWithFirstOnTwoStarts"))
    assert result["filtered"] == 2 * 3  # the filter ran on both groups and shared


def test_relative_reward_is_command_minus_baseline(run_args):
    result = _train(run_args("relative", max_steps=1))
    records = RolloutLog.read(result["adapter"].parent / "rollouts.jsonl")
    for group in {r["group"] for r in records}:
        rows = [r for r in records if r["group"] == group]
        base = [r["value"] for r in rows if r["role"] == "baseline"]
        assert base
        for r in rows:
            if r["role"] == "candidate":
                assert r["reward"] == pytest.approx(r["value"] - sum(base) / len(base),
                                                    abs=5e-4)


@pytest.mark.parametrize("flags, message", [
    ({"tasks": "nope"}, "unknown task"),
    ({"episodes": 0}, "no episodes"),
    ({"resume": True}, "no checkpoint"),
    ({"reward": "bogus"}, "unknown reward"),
    ({"num_generations": 3}, "num_generations"),
    ({"phrasing_fraction": 1.5}, "--phrasing_fraction"),
    ({"phrasing_split": "heldout"}, "--phrasing_split must be one of train, train_wide"),
    ({"stop_at_step": 0}, "--stop_at_step"),
    ({"candidate_filter": "no.such:thing"}, None),
])
def test_bad_input_exits_2(run_args, capsys, flags, message):
    args = run_args("bad", **flags)
    if message is None:  # detected when the run starts: still one line, exit 2
        assert main(args) == 2
        assert "candidate filter" in capsys.readouterr().err
        return
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err


@pytest.mark.parametrize("changed", [{"lora_r": 8}, {"phrasing_fraction": 0.5}],
                         ids=["lora_r", "phrasing_fraction"])
def test_resume_with_another_model_or_data_is_refused(run_args, capsys, changed):
    _train(run_args("other", max_steps=2, save_steps=2))
    with pytest.raises(SystemExit) as exc:
        main(run_args("other", max_steps=4, resume=True, **changed))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "another model" in err and next(iter(changed)) in err


def test_missing_vla_server_is_one_line(run_args, capsys):
    assert main(run_args("remote", vla="remote", checkpoint="127.0.0.1:9")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "VLA server" in err[0]


def test_equal_rewards_stay_equal_through_float32_group_statistics():
    from grounder.train import quantize

    # 0.3 - 1.0 in float32: the group std of eight copies is not exactly 0 unquantised.
    rewards = torch.tensor([quantize(0.1 + 0.2 - 1.0)] * 8, dtype=torch.float32)
    assert rewards.std().item() == 0.0
    assert (rewards - rewards.mean()).abs().max().item() == 0.0
    assert abs(quantize(0.1 + 0.2 - 1.0) - (-0.7)) <= 5e-4


def test_reward_rejects_bad_settings():
    from grounder.train import RolloutReward

    with pytest.raises(TrainInputError):
        RolloutReward(None, num_generations=4, baseline_rollouts=0)
    with pytest.raises(TrainInputError):
        RolloutReward(None, num_generations=4, value="nope")


def test_run_file_records_identity(run_args, tmp_path):
    _train(run_args("ident", max_steps=1))
    run = json.loads((tmp_path / "ident" / "grounder_run.json").read_text())
    assert run["identity"]["policy_model"] == "tiny"
    assert (tmp_path / "ident" / "timings.csv").read_text().startswith("step,generation_s")


def test_saved_adapter_carries_its_base_model_and_prompt(run_args):
    from grounder.policy import PolicyConfig, load_policy

    result = _train(run_args(max_steps=1, save_steps=10, prompt_set="simple"))
    # The default config asks for the embedded model and the guided prompt; the adapter
    # was trained on the tiny model with the simple prompt, and that is what loads.
    policy = load_policy(PolicyConfig(adapter=str(result["adapter"])))
    assert policy.config.tiny and policy.config.prompt_set == "simple"
    assert any("lora_" in n for n, _ in policy.model.named_parameters())
    # no machine's path in the saved files: the base is named as --policy_model named it
    config = json.loads((result["adapter"] / "adapter_config.json").read_text())
    assert config["base_model_name_or_path"] == "tiny"
    assert not (result["adapter"] / "README.md").exists()


@pytest.mark.slow
def test_trained_adapter_runs_as_the_evaluators_grounder_policy(run_args, tmp_path):
    import subprocess
    import sys

    import pandas as pd

    result = _train(run_args(max_steps=1, save_steps=10))
    out = tmp_path / "eval"
    proc = subprocess.run(
        [sys.executable, "-m", "grounder.evaluate", "--tasks", "color", "--policies",
         "raw,grounder", "--policy-adapter", str(result["adapter"]), "--seeds", "0",
         "--episodes", "2", "--checkpoint", "tiny", "--max-steps", "3", "--workers",
         "inline", "--out", str(out)], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    eps = pd.read_csv(out / "episodes.csv")
    assert set(eps.policy) == {"raw", "grounder"} and len(eps) == 4


def test_aliasing_filter_plugs_into_the_trainer(run_args):
    # The real filter (one VLA forward per candidate on the first frame) on the test VLA:
    # every shared candidate points at an earlier one and copies its reward.
    result = _train(run_args("aliasing", max_steps=1,
                             candidate_filter="aliasing.filter:AliasingCandidateFilter"))
    assert result["requested"] == 2 * (4 + 1)
    records = [r for r in RolloutLog.read(result["adapter"].parent / "rollouts.jsonl")
               if r["role"] == "candidate"]
    by_key = {(r["group"], r["candidate"]): r for r in records}
    for r in records:
        if r["shared_with"] is not None:
            assert r["shared_with"] < r["candidate"]
            assert r["reward"] == by_key[(r["group"], r["shared_with"])]["reward"]
    assert result["filtered"] == sum(r["shared_with"] is not None for r in records)


@pytest.mark.parametrize("split", ["train", "train_wide"])
def test_phrasing_fraction_trains_on_the_train_phrasings(run_args, split):
    from grounder.envs.phrasing import phrase
    from grounder.envs.spec import EpisodeSpec, sample_spec

    result = _train(run_args(max_steps=1, save_steps=10, phrasing_fraction=1.0,
                             phrasing_split=split))
    rows = list(RolloutLog.read(result["adapter"].parent / "rollouts.jsonl"))
    assert rows
    for r in rows:  # what the policy read and the raw baseline sent: the train rewording
        spec = EpisodeSpec.from_dict(r["spec"])
        suite = sample_spec(spec.task, spec.seed, spec.split, spec.start)
        assert r["instruction"] == spec.instruction == phrase(suite, split).instruction
        assert spec.instruction != suite.instruction


def test_stop_at_step_ends_the_run_there_on_the_longer_schedule(run_args):
    result = _train(run_args(max_steps=4, save_steps=10, stop_at_step=2))
    trainer = result["trainer"]
    assert trainer.state.global_step == 2 and trainer.state.max_steps == 4
    settings = json.loads((result["adapter"] / "grounder_policy.json").read_text())
    assert settings["steps"] == 2
    assert (result["adapter"].parent / "checkpoint-2").is_dir()
