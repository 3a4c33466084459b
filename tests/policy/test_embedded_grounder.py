"""The shipped embedded grounder loads by name, keeps the contract, and tiny stays random."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grounder.policy import PolicyConfig, PolicyLoadError, load_policy, vlm


@pytest.fixture(scope="module")
def embedded():
    torch.set_num_threads(1)
    return load_policy(PolicyConfig(model="embedded"))


def test_embedded_is_the_default_and_loads_with_its_settings(embedded):
    assert PolicyConfig().model == "embedded"
    model, tok = embedded.model, embedded.tokenizer
    assert type(model).__name__ == "Qwen2VLForConditionalGeneration"
    assert model.config.image_token_id == tok.convert_tokens_to_ids("<|image_pad|>")
    assert model.dtype == torch.float32 and not model.training
    # The saved image processor settings: 128 px frames -> 140 px -> 10x10 patches, 5x5
    # tokens (the earlier grounder: 84 px, 3x3 tokens).
    enc = embedded.encode(np.zeros((1, 128, 128, 3), np.uint8), ["put carrot on stop sign"])
    assert enc["image_grid_thw"].tolist() == [[1, 10, 10]]
    assert int(enc["mm_token_type_ids"].sum()) == 25
    earlier = load_policy(PolicyConfig(model="embedded-v2"))
    enc = earlier.encode(np.zeros((1, 128, 128, 3), np.uint8), ["put carrot on stop sign"])
    assert enc["image_grid_thw"].tolist() == [[1, 6, 6]]
    assert earlier.describe()["model"] == "embedded-v2"
    # Trained to think first, it thinks by default; an explicit setting wins.
    assert embedded.config.thinking is True and vlm.default_thinking("embedded")
    assert load_policy(PolicyConfig(model="embedded", thinking=False)).config.thinking is False
    assert not vlm.default_thinking("Qwen/Qwen3.5-9B")
    # Its prompt carries the prior rules its warm start used; other models get 'derived'.
    assert vlm.default_prior_rules("embedded") == vlm.warm_start_config("embedded")[
        "prior_rules"]
    assert vlm.default_prior_rules("Qwen/Qwen3.5-9B") == "derived"
    assert embedded.describe()["model"] == "embedded"
    n_bytes = (vlm.EMBEDDED_DIR / "model.safetensors").stat().st_size
    assert n_bytes < 16e6, "the shipped weights stay small"


def test_embedded_generates_answers(embedded):
    frames = np.random.default_rng(0).integers(0, 256, (2, 128, 128, 3), dtype=np.uint8)
    outs = embedded.generate(frames, ["put carrot on stop sign", "put eggplant on blue plate"],
                             num_return_sequences=2, seed=0)
    assert len(outs) == 4 and all(o.command for o in outs)
    assert "<|image_pad|>" not in "".join(o.completion for o in outs)


def test_missing_embedded_folder_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(vlm.EMBEDDED_MODELS, "embedded", tmp_path / "nothing")
    with pytest.raises(PolicyLoadError, match="no embedded grounder at .*warm_start"):
        load_policy(PolicyConfig(model="embedded"))


def test_tiny_is_still_a_random_init_model(embedded):
    tiny = load_policy(PolicyConfig(tiny=True))
    assert tiny.model.config.text_config.hidden_size == 64
    assert tiny.model.config.text_config.hidden_size != (
        embedded.model.config.text_config.hidden_size)


@pytest.mark.slow
def test_embedded_answers_real_scenes(embedded):
    """On rendered first frames of held-out scenes, most completions keep the contract."""
    from grounder.envs import make_env, sample_spec
    from grounder.rollout import EpisodeStepper

    specs = [sample_spec("traffic", 1, "test", "grasped"), sample_spec("traffic", 2, "test",
                                                                       "grasped")]
    env = make_env("traffic", split="test", start="grasped")
    try:
        frames = np.concatenate([EpisodeStepper(env, s, "").reset() for s in specs])
    finally:
        env.close()
    outs = embedded.generate(frames, [s.instruction for s in specs], num_return_sequences=8,
                             seed=0, count=False)
    answered = sum(o.parsed.fallback is None for o in outs)
    assert answered >= 0.75 * len(outs), [o.completion for o in outs]
    assert sum("carrot" in o.command for o in outs) >= 0.75 * len(outs)


def test_default_prior_rules_follow_the_warm_start(tmp_path):
    (tmp_path / "train_config.json").write_text(
        '{"think_fraction": 1.0, "prior_rules": "derived_v3"}')
    assert vlm.default_prior_rules(str(tmp_path)) == "derived_v3"
    (tmp_path / "train_config.json").write_text('{"think_fraction": 1.0}')
    assert vlm.default_prior_rules(str(tmp_path)) == "derived"


def test_descriptions_record_repository_relative_adapter_paths(tmp_path):
    # result files never hold a machine's absolute path for what ships in the repository
    assert vlm.shown_path(vlm.SHIPPED_ADAPTER.resolve()) == (
        "grounder/policy/adapters/embedded_vl_think")
    assert vlm.shown_path(tmp_path) == str(tmp_path)  # outside it: as given
    assert vlm.shown_path(None) is None


@pytest.mark.parametrize("adapter", ["embedded_vl_think", "embedded_rl4vla",
                                     "embedded_v2_vl_think", "embedded_vl_think_v2",
                                     "embedded_vl_think_v1"])
def test_every_shipped_adapter_loads_onto_its_own_grounder(adapter):
    import json

    folder = vlm.SHIPPED_ADAPTER.parent / adapter
    settings = json.loads((folder / "grounder_policy.json").read_text())
    policy = load_policy(PolicyConfig(adapter=str(folder)))
    assert settings["policy_model"] in vlm.EMBEDDED_MODELS
    assert policy.describe()["model"] == settings["policy_model"]
    # the prompt is the one its base grounder was trained with
    assert policy.config.prior_rules == vlm.default_prior_rules(settings["policy_model"])
    frames = np.zeros((1, 128, 128, 3), dtype=np.uint8)
    assert policy.generate(frames, ["put carrot on stop sign"], seed=0)[0].command
