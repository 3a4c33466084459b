"""The warm start of the embedded grounder: CLI checks, batches, a 2-step run, resume."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grounder.policy.contract import is_well_formed
from grounder.policy.prior_commands import scene_layout
from grounder.recipes import warm_start
from grounder.recipes.warm_start import WarmStartConfig, episode_specs

# A model small enough for a unit test (the shipped one is 128 wide, 4 layers).
SMALL = ["--hidden", "32", "--layers", "1", "--vision-depth", "1", "--vision-dim", "16",
         "--image-side", "56", "--vocab-size", "800", "--batch-size", "2", "--warmup", "1",
         "--lr", "1e-2"]


@pytest.mark.parametrize("argv, message", [
    (["--tasks", "nope"], "unknown task"),
    (["--steps", "0"], "--steps"),
    (["--simple-fraction", "1.5"], "--simple-fraction"),
    (["--image-side", "100"], "--image-side"),
    (["--resume", "maybe"], "true/false"),
    (["--prior-rules", "nope"], "unknown prior rules"),
    (["--kind", "qwen9_vl"], "--kind must be one of"),
    (["--think-fraction", "2"], "--think-fraction"),
    (["--swapped-layout-fraction", "-0.1"], "--swapped-layout-fraction"),
    (["--phrasing-fraction", "1.5"], "--phrasing-fraction"),
    (["--phrasing-split", "heldout"], "--phrasing-split must be one of train, train_wide"),
    (["--layout-order", "shape_first"], "invalid choice"),
    (["--vision-lr-ratio", "-1"], "--vision-lr-ratio"),
    (["--describe-steps", "-3"], "--describe-steps"),
    (["--feature-scale", "0"], "--feature-scale"),
    (["--init", "/no/such/model"], "--init: no saved model"),
    (["--vision-pretrain-steps", "-1"], "--vision-pretrain-steps"),
    (["--vision-pretrain-steps", "5", "--init", "/no/such/model"], "cannot go with --init"),
    (["--vision-pretrain-steps", "5", "--tasks", "pepper"], "needs VL-Think tasks"),
    (["--bogus"], "unrecognized arguments"),
])
def test_bad_input_exits_2_with_one_line(argv, message, capsys):
    with pytest.raises(SystemExit) as err:
        warm_start.main(argv)
    assert err.value.code == 2
    lines = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln.strip()]
    assert message in lines[-1] and lines[-1].startswith("python -m grounder.recipes.warm_start")


def _fake_frames(path, specs) -> None:
    # Stand-in frames, so the run below needs no simulator (the slow test renders).
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (len(specs), 128, 128, 3), dtype=np.uint8)
    np.savez_compressed(path, episode_ids=np.array([s.episode_id for s in specs]),
                        frames=frames)


def _cfg(tmp_path, *extra: str) -> WarmStartConfig:
    frames = tmp_path / "frames.npz"
    cfg = warm_start.parse_args(["--tasks", "traffic,multi_plate", "--scenes", "2",
                                 "--out", str(tmp_path / "run"), "--frames", str(frames),
                                 *SMALL, *extra])
    _fake_frames(frames, episode_specs(("traffic", "multi_plate"), 2))
    return cfg


def test_batch_supervises_only_the_completion(tmp_path):
    from grounder.policy.tiny import build_tiny_qwen_vl
    from grounder.policy.vlm import CommandPolicy, PolicyConfig

    torch.set_num_threads(1)
    model, tok, ip = build_tiny_qwen_vl(hidden=32, layers=1, vision_dim=16, image_side=56)
    policies = {ps: CommandPolicy(model, tok, ip, config=PolicyConfig(prompt_set=ps))
                for ps in ("guided", "simple")}
    frames = np.zeros((2, 128, 128, 3), np.uint8)
    completions = ["<answer>put the carrot on the red board</answer>", "<answer>x</answer>"]
    batch = warm_start.build_batch(policies, frames, ["put carrot on stop sign", "put a on b"],
                                   ["guided", "simple"], completions)
    enc = policies["guided"].encode(frames[:1], ["put carrot on stop sign"])
    n = enc["input_ids"].shape[1]
    assert torch.equal(batch["input_ids"][0, :n], enc["input_ids"][0])  # the generation prompt
    target = tok(completions[0], add_special_tokens=False)["input_ids"] + [tok.eos_token_id]
    assert batch["labels"][0][batch["labels"][0] != -100].tolist() == target
    assert (batch["labels"][0, :n] == -100).all()
    assert int(batch["mm_token_type_ids"].sum()) == 2 * 4  # 56 px -> 2x2 image tokens each
    loss, acc = warm_start.completion_loss(model, batch)
    assert loss.item() > 0 and 0 <= acc <= 1


def test_thinking_rows_reason_with_the_layout_under_the_thinking_prompt():
    from grounder.policy.tiny import build_tiny_qwen_vl
    from grounder.policy.vlm import CommandPolicy, PolicyConfig

    specs = episode_specs(("traffic",), 3)
    idx, keys, completions, _ = warm_start.sample_rows(specs, np.random.default_rng(0), 6,
                                                       simple_fraction=0.0, think_fraction=1.0)
    assert keys == [("guided", True)] * 6
    for i, text in zip(idx, completions):
        assert is_well_formed(text, thinking=True)
        assert text.startswith(f"<think>{scene_layout(specs[int(i)])}</think>")
    _, keys, completions, _ = warm_start.sample_rows(specs, np.random.default_rng(0), 6,
                                                     simple_fraction=0.0, think_fraction=0.0)
    assert all(not k[1] and is_well_formed(c, thinking=False) for k, c in zip(keys, completions))
    model, tok, ip = build_tiny_qwen_vl(hidden=32, layers=1, vision_dim=16, image_side=56)
    policies = {(ps, th): CommandPolicy(model, tok, ip, config=PolicyConfig(prompt_set=ps,
                                                                            thinking=th))
                for ps in ("guided", "simple") for th in (False, True)}
    frames = np.zeros((1, 128, 128, 3), np.uint8)
    batch = warm_start.build_batch(policies, frames, [specs[0].instruction],
                                   [("guided", True)], completions[:1])
    prompt = policies[("guided", True)].encode(frames, [specs[0].instruction])["input_ids"][0]
    assert torch.equal(batch["input_ids"][0, : len(prompt)], prompt)
    assert "<think>" in tok.decode(prompt)  # the thinking system prompt
    plain = policies[("guided", False)].encode(frames, [specs[0].instruction])["input_ids"][0]
    assert "<think>" not in tok.decode(plain)


def test_swap_places_moves_the_boards_and_keeps_what_they_are():
    for spec in episode_specs(("arrow", "shape", "weather"), 4):
        moved = warm_start.swap_places(spec, np.random.default_rng(spec.seed))
        boards = [(i.colour, i.shape) for i in spec.items if i.kind == spec.target.kind]
        assert sorted(boards) == sorted((i.colour, i.shape) for i in moved.items
                                        if i.kind == spec.target.kind)
        assert [i.position for i in moved.items] != [i.position for i in spec.items]
        assert (moved.target.colour, moved.target.shape) == (spec.target.colour,
                                                             spec.target.shape)
        assert moved.target in moved.items and moved.instruction == spec.instruction


def test_swapped_layout_rows_teach_only_what_follows_the_listing():
    from grounder.policy.tiny import build_tiny_qwen_vl
    from grounder.policy.vlm import CommandPolicy, PolicyConfig

    specs = episode_specs(("arrow",), 4)
    idx, _, completions, _ = warm_start.sample_rows(specs, np.random.default_rng(0), 16,
                                                    0.0, 1.0, swapped_layout_fraction=0.5)
    swapped = [(i, c) for i, c in zip(idx, completions) if isinstance(c, tuple)]
    assert 0 < len(swapped) < 16
    i, (listing, rest) = swapped[0]
    assert rest.startswith(" target: ") and is_well_formed(listing + rest, thinking=True)
    assert listing != f"<think>{scene_layout(specs[int(i)], with_target=False)}."
    model, tok, ip = build_tiny_qwen_vl(hidden=32, layers=1, vision_dim=16, image_side=56)
    policies = {("guided", True): CommandPolicy(model, tok, ip,
                                                config=PolicyConfig(thinking=True))}
    frames = np.zeros((1, 128, 128, 3), np.uint8)
    batch = warm_start.build_batch(policies, frames, [specs[int(i)].instruction],
                                   [("guided", True)], [(listing, rest)])
    taught = batch["labels"][0][batch["labels"][0] != -100].tolist()
    assert tok.decode(taught[:-1]) == rest  # the listing is input only, then eos
    whole = tok.decode(batch["input_ids"][0][batch["attention_mask"][0] == 1])
    assert whole.endswith(listing + rest + tok.eos_token)


def test_describe_rows_are_the_image_and_a_short_request():
    from grounder.policy.tiny import build_tiny_qwen_vl

    specs = episode_specs(("traffic",), 3)
    idx, keys, completions, _ = warm_start.sample_rows(specs, np.random.default_rng(0), 4,
                                                       0.2, 0.5, describe=True)
    assert keys == [("describe", False)] * 4
    assert completions == [scene_layout(specs[int(i)], with_target=False) for i in idx]
    model, tok, ip = build_tiny_qwen_vl(hidden=32, layers=1, vision_dim=16, image_side=56)
    prompt = warm_start.DescribePolicy(model, tok, ip).prompt(warm_start.DESCRIBE_REQUEST)
    assert "system" not in prompt and prompt.count("<|image_pad|>") == 1
    assert warm_start.DESCRIBE_REQUEST in prompt


def test_describe_fraction_mixes_alignment_rows_into_the_prior_rows():
    specs = episode_specs(("traffic", "multi_carrot"), 3)
    _, keys, completions, _ = warm_start.sample_rows(specs, np.random.default_rng(0), 8,
                                                     0.2, 0.5, describe_fraction=1.0)
    assert keys == [("describe", False)] * 8
    # fraction 0 draws nothing extra: the same rows as before the option existed
    plain = warm_start.sample_rows(specs, np.random.default_rng(1), 8, 0.2, 0.5)
    zero = warm_start.sample_rows(specs, np.random.default_rng(1), 8, 0.2, 0.5,
                                  describe_fraction=0.0)
    assert plain[1:] == zero[1:] and np.array_equal(plain[0], zero[0])
    _, keys, _, _ = warm_start.sample_rows(specs, np.random.default_rng(2), 400, 0.2, 0.5,
                                           describe_fraction=0.3)
    share = sum(k[0] == "describe" for k in keys) / len(keys)
    assert 0.2 < share < 0.4


@pytest.mark.parametrize("kind", ["qwen2_vl", "qwen3_vl"])
def test_merger_capture_and_feature_scale_penalty(kind):
    from grounder.policy.tiny import build_tiny_qwen_vl
    from grounder.policy.vlm import CommandPolicy, PolicyConfig

    torch.set_num_threads(1)
    model, tok, ip = build_tiny_qwen_vl(kind, hidden=32, layers=1, vision_dim=16,
                                        image_side=56)
    cap = warm_start.MergerCapture(model)
    enc = CommandPolicy(model, tok, ip, config=PolicyConfig()).encode(
        np.zeros((1, 128, 128, 3), np.uint8), ["put carrot on stop sign"])
    model(**enc)
    feats = cap.pop()
    assert feats and all(f.shape[-1] == 32 for f in feats)  # what the LM gets per token
    assert cap.pop() == []
    emb = model.get_input_embeddings().weight
    norm = (feats[0].norm(dim=-1).mean() / emb.norm(dim=-1).mean()).item()
    assert float(warm_start.feature_scale_penalty(feats[:1], emb, 2 * norm)) == 0.0
    big = warm_start.feature_scale_penalty([f * 10 for f in feats[:1]], emb, 2 * norm)
    assert abs(float(big) - 16.0) < 1e-2  # (10 / 2 - 1) ** 2
    cap.remove()
    model(**enc)
    assert cap.pop() == []


def test_frozen_vision_tower_stays_put(tmp_path):
    from grounder.policy.vlm import load_embedded

    torch.set_num_threads(1)
    cfg = _cfg(tmp_path, "--steps", "2", "--vision-lr-ratio", "0")
    first = load_embedded(warm_start.train(cfg))[0]
    (tmp_path / "b").mkdir()
    cfg2 = _cfg(tmp_path / "b", "--steps", "2", "--vision-lr-ratio", "1")
    second = load_embedded(warm_start.train(cfg2))[0]
    from grounder.policy.tiny import build_tiny_qwen_vl

    init = build_tiny_qwen_vl(cfg.kind, hidden=32, layers=1, vision_depth=1, vision_dim=16,
                              image_side=56)[0].state_dict()
    vis = [k for k in init if ".visual." in k or k.startswith("model.visual")]
    assert vis
    assert all(torch.equal(init[k], first.state_dict()[k]) for k in vis)
    assert not all(torch.equal(init[k], second.state_dict()[k]) for k in vis)
    lm = [k for k in init if "language_model" in k]
    assert not all(torch.equal(init[k], first.state_dict()[k]) for k in lm)


def test_two_steps_change_the_parameters_and_resume(tmp_path, capsys):
    from grounder.policy.tiny import build_tiny_qwen_vl
    from grounder.policy.vlm import load_embedded

    torch.set_num_threads(1)
    cfg = _cfg(tmp_path, "--steps", "2", "--save-every", "1")
    final = warm_start.train(cfg)
    init, _, _ = build_tiny_qwen_vl(cfg.kind, hidden=32, layers=1, vision_depth=1,
                                    vision_dim=16, image_side=56)
    trained, tok, ip = load_embedded(final)
    before, after = init.state_dict(), trained.state_dict()
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert len(changed) > len(before) // 2, "two AdamW steps move most tensors"
    assert (tmp_path / "run" / "step_2" / "optimizer.pt").is_file()
    assert ip.size["longest_edge"] == 56 * 56
    # Resume: a longer run continues from step_2 instead of starting again.
    warm_start.train(_cfg(tmp_path, "--steps", "3", "--save-every", "1"))
    assert "resuming from" in capsys.readouterr().out
    assert (tmp_path / "run" / "step_3").is_dir()


def test_a_warm_start_folder_loads_like_the_embedded_grounder(tmp_path):
    """By path, a warm-started grounder loads as the shipped one does (float32, its own
    thinking default), not as a hub model (bf16): a candidate is measured as it would
    run once shipped."""
    from grounder.policy import PolicyConfig, load_policy
    from grounder.policy.vlm import default_thinking

    torch.set_num_threads(1)
    thinker = warm_start.train(_cfg(tmp_path, "--steps", "1", "--think-fraction", "1.0"))
    policy = load_policy(PolicyConfig(model=str(thinker)))
    assert next(policy.model.parameters()).dtype == torch.float32
    assert policy.config.thinking is True and default_thinking(str(thinker))
    (tmp_path / "b").mkdir()
    plain = warm_start.train(_cfg(tmp_path / "b", "--steps", "1", "--think-fraction", "0"))
    assert not default_thinking(str(plain))
    assert not default_thinking(str(tmp_path / "nothing here"))


@pytest.mark.slow
def test_two_steps_on_rendered_frames(tmp_path):
    """The real path: first frames rendered by a simulator worker, cached, reused."""
    torch.set_num_threads(1)
    frames = tmp_path / "frames.npz"
    cfg = warm_start.parse_args(["--tasks", "traffic,pepper", "--scenes", "2", "--steps", "2",
                                 "--out", str(tmp_path / "run"), "--frames", str(frames),
                                 *SMALL])
    warm_start.train(cfg)
    with np.load(frames) as data:
        assert len(data["episode_ids"]) == 4
        assert data["frames"].shape == (4, 128, 128, 3) and data["frames"].std() > 10
    specs = episode_specs(("traffic", "pepper"), 2)
    again = warm_start.first_frames(specs, frames, progress=False)  # from the cache only
    assert again.shape == (4, 128, 128, 3)


def test_board_labels_name_each_place_of_a_vl_think_scene():
    specs = episode_specs(("traffic", "color"), 3)
    labels = warm_start.board_labels(specs)
    assert list(labels.columns) == list(warm_start.BOARD_ATTRIBUTES) and len(labels) == 6
    for spec, (_, row) in zip(specs, labels.iterrows()):
        boards = [it for it in spec.items if it.kind == "board"]
        assert boards
        for b in boards:
            assert row[f"colour_{b.position}"] == b.colour
            assert row[f"shape_{b.position}"] == b.shape
        empty = set(warm_start.PLACES) - {b.position for b in boards}
        assert all(row[f"colour_{p}"] == "none" for p in empty)


def test_vision_pretraining_moves_the_tower_and_a_frozen_tower_stays_there(tmp_path):
    """Stage 0 trains the vision tower; with --vision-lr-ratio 0 it then stays where stage
    0 left it (1 or 2 later steps: the same tower), while the language model trains."""
    from grounder.policy.vlm import load_embedded

    torch.set_num_threads(1)
    runs = {}
    for steps in ("1", "2"):
        (tmp_path / steps).mkdir()
        cfg = _cfg(tmp_path / steps, "--steps", steps, "--vision-lr-ratio", "0",
                   "--vision-pretrain-steps", "3")
        runs[steps] = load_embedded(warm_start.train(cfg))[0].state_dict()
        assert warm_start.WarmStartConfig.from_saved(tmp_path / steps / "run" / "final") == cfg
    init = warm_start.build_fresh_model(cfg)[0].state_dict()
    vis = [k for k in init if "visual" in k]
    lm = [k for k in init if "language_model" in k]
    assert vis and lm
    assert not all(torch.equal(init[k], runs["1"][k]) for k in vis)
    assert all(torch.equal(runs["1"][k], runs["2"][k]) for k in vis)
    assert not all(torch.equal(runs["1"][k], runs["2"][k]) for k in lm)


def _saved_tower(path, **shape):
    """A saved tiny grounder (language model as wide as SMALL's) to take a tower from."""
    from grounder.policy.tiny import build_tiny_qwen_vl

    model, tok, ip = build_tiny_qwen_vl(seed=7, hidden=32, layers=1, **shape)
    return warm_start.save_model(path, model, tok, ip, {"source": "test"})


def test_vision_init_bad_input_is_one_line_exit_2(tmp_path, capsys):
    donor = _saved_tower(tmp_path / "tower", vision_depth=2, vision_dim=24, image_side=84)
    for argv, message in [
        (["--vision-init", str(tmp_path / "none")], "--vision-init: no saved grounder"),
        (["--vision-init", str(donor), *SMALL],
         "--vision-init's tower has --image-side 84: pass --image-side 84, not 56"),
        (["--vision-init", str(donor), *SMALL, "--image-side", "84"],
         "--vision-init's tower has --vision-dim 24: pass --vision-dim 24, not 16"),
    ]:
        with pytest.raises(SystemExit) as err:
            warm_start.main(argv)
        assert err.value.code == 2
        assert message in capsys.readouterr().err.strip().splitlines()[-1]


def test_vision_init_swaps_in_the_tower_and_its_image_side(tmp_path):
    """--vision-init: the run reads frames at the donor's side through the donor's tower
    (kept frozen here), and its language model trains."""
    from grounder.policy.vlm import load_embedded

    torch.set_num_threads(1)
    donor = _saved_tower(tmp_path / "tower", vision_depth=2, vision_dim=24, image_side=84)
    cfg = _cfg(tmp_path, "--steps", "2", "--vision-init", str(donor), "--image-side", "84",
               "--vision-dim", "24", "--vision-depth", "2", "--vision-lr-ratio", "0")
    trained, _, ip = load_embedded(warm_start.train(cfg))
    tower = load_embedded(donor)[0]
    assert ip.size["longest_edge"] == 84 * 84
    assert trained.config.vision_config.embed_dim == 24
    theirs = tower.model.visual.state_dict()
    assert all(torch.equal(v, theirs[k]) for k, v in trained.model.visual.state_dict().items())
    fresh = warm_start.build_fresh_model(cfg)[0].state_dict()
    after = trained.state_dict()
    lm = [k for k in fresh if "language_model" in k]
    assert lm and not all(torch.equal(fresh[k], after[k]) for k in lm)
    assert warm_start.saved_vision_shape(tmp_path / "run" / "final") == {
        "image_side": 84, "vision_dim": 24, "vision_depth": 2}


def test_a_tower_for_another_language_model_width_is_refused(tmp_path):
    from grounder.policy.tiny import build_tiny_qwen_vl

    wide, tok, ip = build_tiny_qwen_vl(hidden=48, layers=1, vision_dim=16, image_side=56)
    donor = warm_start.save_model(tmp_path / "wide", wide, tok, ip, {"source": "test"})
    model = build_tiny_qwen_vl(hidden=32, layers=1, vision_dim=16, image_side=56)[0]
    with pytest.raises(ValueError, match="emits 48-d features; the language model reads 32"):
        warm_start.with_vision_tower(model, donor)


def test_frame_features_are_the_image_tokens_per_frame_in_any_batch():
    from grounder.policy.tiny import build_tiny_qwen_vl
    from grounder.policy.vlm import CommandPolicy, PolicyConfig

    torch.set_num_threads(1)
    model, tok, ip = build_tiny_qwen_vl(hidden=32, layers=1, vision_dim=16, image_side=56)
    policy = CommandPolicy(model, tok, ip, config=PolicyConfig())
    frames = np.random.default_rng(0).integers(0, 256, (3, 128, 128, 3), dtype=np.uint8)
    feats = warm_start.frame_features(model, policy, frames, batch=2)
    assert feats.shape == (3, 4, 32) and feats.dtype == np.float32  # 56 px -> 2x2 tokens
    assert np.allclose(feats, warm_start.frame_features(model, policy, frames), atol=1e-5)
    enc = policy.encode(frames[1:2], ["x"])
    with torch.no_grad():
        one = warm_start.image_features(model, enc["pixel_values"], enc["image_grid_thw"])
    assert np.allclose(feats[1], one.numpy(), atol=1e-5)


def test_phrasing_fraction_rewords_command_rows_with_the_train_split():
    from grounder.envs.phrasing import phrase

    specs = episode_specs(("traffic", "multi_carrot"), 3)
    idx, keys, _, _ = warm_start.sample_rows(specs, np.random.default_rng(0), 16, 0.2, 0.5,
                                             describe_fraction=0.3)
    suite = warm_start.row_requests(specs, idx, keys, np.random.default_rng(1))
    assert suite == [warm_start.DESCRIBE_REQUEST if k[0] == "describe"
                     else specs[int(i)].instruction for i, k in zip(idx, keys)]
    reworded = warm_start.row_requests(specs, idx, keys, np.random.default_rng(1), 1.0)
    for i, k, text in zip(idx, keys, reworded):
        want = (warm_start.DESCRIBE_REQUEST if k[0] == "describe"
                else phrase(specs[int(i)], "train").instruction)
        assert text == want
    assert any(a != b for a, b in zip(suite, reworded))
    wide = warm_start.row_requests(specs, idx, keys, np.random.default_rng(1), 1.0,
                                   "train_wide")
    for i, k, text in zip(idx, keys, wide):
        if k[0] != "describe":
            assert text == phrase(specs[int(i)], "train_wide").instruction
