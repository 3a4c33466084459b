"""The warm start of the embedded grounder: CLI checks, batches, a 2-step run, resume."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from grounder.policy import warm_start
from grounder.policy.warm_start import WarmStartConfig, episode_specs

# A model small enough for a unit test (the shipped one is 128 wide, 4 layers).
SMALL = ["--hidden", "32", "--layers", "1", "--vision-depth", "1", "--vision-dim", "16",
         "--image-side", "56", "--vocab-size", "800", "--batch-size", "2", "--warmup", "1",
         "--lr", "1e-2"]


@pytest.mark.parametrize("argv, message", [
    (["--tasks", "nope"], "unknown task"),
    (["--steps", "0"], "--steps"),
    (["--simple-fraction", "1.5"], "--simple-fraction"),
    (["--image-side", "100"], "--image-side"),
    (["--resume", "maybe"], "expected true/false"),
    (["--prior-rules", "nope"], "unknown prior rules"),
    (["--bogus"], "unrecognized arguments"),
])
def test_bad_input_exits_2_with_one_line(argv, message, capsys):
    with pytest.raises(SystemExit) as err:
        warm_start.main(argv)
    assert err.value.code == 2
    lines = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln.strip()]
    assert message in lines[-1] and lines[-1].startswith("python -m grounder.policy.warm_start")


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


def test_two_steps_change_the_parameters_and_resume(tmp_path, capsys):
    from grounder.policy.tiny import build_tiny_qwen_vl
    from grounder.policy.vlm import load_embedded

    torch.set_num_threads(1)
    cfg = _cfg(tmp_path, "--steps", "2", "--save-every", "1")
    final = warm_start.train(cfg)
    init, _, _ = build_tiny_qwen_vl(hidden=32, layers=1, vision_depth=1, vision_dim=16,
                                    image_side=56)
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
