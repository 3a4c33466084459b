"""pi0 / pi0.5 on transformers' real classes with the published configs' layout.

The models are ``PI0ForConditionalGeneration`` / ``PI05ForConditionalGeneration`` with random
weights, built by ``load_pi0(tiny=True, published_layout=True)``: the layout of
``lerobot/pi0_base`` / ``pi05_base`` (transformers' config defaults) shrunk in width and
depth. Every reference here is computed with the model's own methods on inputs built
independently of the backend (prompt strings as ``PI0Processor.build_prompts`` writes them,
pixels from the processor's normalisation), so the backend is checked against the class,
not against itself.
"""

from __future__ import annotations

import json
import shutil
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import torch
from serving import Server, serve_process
from transformers import PI0Config, PI05Config

from grounder.vla.base import VLAError, make_vla
from grounder.vla.pi0 import PI0VLA, load_pi0
from probing.hooks import LayerCapture

VARIANTS = ("pi0", "pi05")
COMMANDS = ["pick up the red cube", "open the top drawer", "put the blue block in the bowl"]
# exactly the model's 224 x 224 input: the processor's pixels are then resize-free
IMAGES = np.random.default_rng(0).integers(0, 256, (3, 224, 224, 3), dtype=np.uint8)


@pytest.fixture(scope="module", params=VARIANTS)
def vla(request) -> PI0VLA:
    torch.set_num_threads(1)  # tiny model: one thread is fastest on shared cores
    return load_pi0(tiny=True, published_layout=True, variant=request.param)


def noise_for(vla: PI0VLA, batch: int, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal(vla.noise_shape(batch)).astype(np.float32)


def prompt_text(vla: PI0VLA, command: str) -> str:
    """The text after the image tokens, as PI0Processor / PI05Processor.build_prompts write
    it (state-free)."""
    tok = vla.tokenizer
    if vla.variant == "pi05":
        return f"{tok.bos_token}Task: {command};\nAction: "
    return f"{tok.bos_token}{command}\n"


def prompt_ids(vla: PI0VLA, command: str) -> list[int]:
    return vla.tokenizer(prompt_text(vla, command), add_special_tokens=False)["input_ids"]


def reference_inputs(vla: PI0VLA, images: np.ndarray, commands: list[str],
                     cut: int | None = None) -> dict[str, torch.Tensor]:
    """Model inputs built without the backend: image tokens, BOS + prompt right-padded to
    the limit (cut to ``cut`` tokens first), pixels normalised with mean = std = 0.5."""
    cfg = vla.model.config
    vision = cfg.vlm_config.vision_config
    n_img = (vision.image_size // vision.patch_size) ** 2
    limit = {"pi0": 48, "pi05": 200}[vla.variant]
    B = len(commands)
    ids = torch.full((B, n_img + limit), vla.tokenizer.pad_token_id, dtype=torch.long)
    mask = torch.zeros((B, n_img + limit), dtype=torch.long)
    ids[:, :n_img] = cfg.vlm_config.image_token_id
    mask[:, :n_img] = 1
    for b, command in enumerate(commands):
        row = prompt_ids(vla, command)[:cut]
        ids[b, n_img:n_img + len(row)] = torch.tensor(row)
        mask[b, n_img:n_img + len(row)] = 1
    pixels = (images.astype(np.float32) / 255.0 - 0.5) / 0.5
    kwargs = {
        "input_ids": ids,
        "attention_mask": mask,
        "pixel_values": torch.from_numpy(pixels).permute(0, 3, 1, 2)[:, None].contiguous(),
        "pixel_attention_mask": torch.ones((B, 1), dtype=torch.bool),
    }
    if vla.variant == "pi0":
        kwargs["state"] = torch.zeros((B, cfg.max_state_dim))
    return kwargs


def model_sample(vla: PI0VLA, kwargs: dict[str, torch.Tensor], noise: np.ndarray) -> np.ndarray:
    """The class's own ``sample_actions`` (config's step count), first 7 action dims."""
    out = vla.model.sample_actions(noise=torch.from_numpy(noise), **kwargs)
    return out[..., :7].numpy()


def prefix_hidden_states(vla: PI0VLA, kwargs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
    """``output_hidden_states`` of the VLM prefix forward exactly as ``sample_actions`` runs
    it (embed_prefix, cumsum positions, all-zero token types, cache on)."""
    core, mask = vla.model.model, kwargs["attention_mask"]
    with torch.no_grad():
        embeds = core.embed_prefix(kwargs["input_ids"], kwargs["pixel_values"],
                                   kwargs["pixel_attention_mask"])
        out = core.vlm(inputs_embeds=embeds, attention_mask=mask,
                       position_ids=mask.cumsum(-1) - 1,
                       token_type_ids=torch.zeros_like(embeds)[:, :, 0], use_cache=True,
                       output_hidden_states=True)
    return out.hidden_states


# ---- the published layout -----------------------------------------------------------------
def layout(cfg) -> dict:
    """What a checkpoint's config fixes beyond width and depth."""
    text, expert, vision = cfg.vlm_config.text_config, cfg.dit_config, cfg.vlm_config.vision_config
    return {
        "class": type(cfg).__name__,
        "chunk_size": cfg.chunk_size,
        "max_action_dim": cfg.max_action_dim,
        "max_state_dim": getattr(cfg, "max_state_dim", None),
        "num_inference_steps": cfg.num_inference_steps,
        "vlm heads / kv heads": (text.num_attention_heads, text.num_key_value_heads),
        "vlm heads x head_dim / hidden": text.num_attention_heads * text.head_dim / text.hidden_size,
        "vlm mlp ratio": text.intermediate_size / text.hidden_size,
        "expert heads / kv heads": (expert.num_attention_heads, expert.num_key_value_heads),
        "expert head_dim = vlm head_dim": expert.head_dim == text.head_dim,
        "expert / vlm width": expert.hidden_size / text.hidden_size,
        "expert mlp ratio": expert.intermediate_size / expert.hidden_size,
        "expert depth = vlm depth": expert.num_hidden_layers == text.num_hidden_layers,
        "vision heads": vision.num_attention_heads,
        "vision mlp ratio": round(vision.intermediate_size / vision.hidden_size, 1),
        "patch / image": (vision.patch_size, vision.image_size),
        "vision head": vision.vision_use_head,
        "projection = vlm width": cfg.vlm_config.projection_dim == text.hidden_size,
        "image token one past the vocabulary": cfg.vlm_config.image_token_id == text.vocab_size,
    }


def test_published_layout(vla: PI0VLA) -> None:
    published = (PI05Config if vla.variant == "pi05" else PI0Config)()
    assert layout(vla.model.config) == layout(published)
    assert type(vla.model).__module__.startswith("transformers.models.pi0")
    assert sum(p.numel() for p in vla.model.parameters()) < 1_000_000
    assert vla.noise_shape(2) == (2, 50, 32) and vla.num_image_tokens == 256
    assert vla.max_prompt_tokens == {"pi0": 48, "pi05": 200}[vla.variant]


# ---- act and caller-supplied noise --------------------------------------------------------
def test_caller_noise_is_the_model_own_sampling(vla: PI0VLA) -> None:
    noise = noise_for(vla, 3)
    ours = vla.sample_actions(IMAGES, COMMANDS, noise)
    assert ours.shape == (3, 50, 7) and ours.dtype == np.float32
    np.testing.assert_array_equal(ours, vla.sample_actions(IMAGES, COMMANDS, noise))
    ref = model_sample(vla, reference_inputs(vla, IMAGES, COMMANDS), noise)
    np.testing.assert_array_equal(ours, ref)
    # a row does not depend on its batch-mates
    alone = vla.sample_actions(IMAGES[1:2], COMMANDS[1:2], noise[1:2])
    np.testing.assert_allclose(alone[0], ours[1], atol=1e-6)
    assert np.abs(ours[0] - ours[1]).max() > 1e-3  # the prompt reaches the actions


def test_act_seed_is_a_documented_noise_draw(vla: PI0VLA) -> None:
    a = vla.act(IMAGES[:2], COMMANDS[:2], seed=7)
    np.testing.assert_array_equal(a, vla.act(IMAGES[:2], COMMANDS[:2], seed=7))
    noise = torch.randn(vla.noise_shape(2), generator=torch.Generator().manual_seed(7))
    ref = model_sample(vla, reference_inputs(vla, IMAGES[:2], COMMANDS[:2]), noise.numpy())
    np.testing.assert_array_equal(a, ref)
    assert np.abs(a - vla.act(IMAGES[:2], COMMANDS[:2], seed=8)).max() > 1e-3


# ---- hooks = output_hidden_states ---------------------------------------------------------
def test_capture_equals_output_hidden_states(vla: PI0VLA) -> None:
    n = vla.model.config.vlm_config.text_config.num_hidden_layers
    layers = [f"llm.layer.{i}" for i in range(n)]
    with LayerCapture(vla, layers) as cap:
        feats = cap.capture(IMAGES, COMMANDS)
    kwargs = reference_inputs(vla, IMAGES, COMMANDS)
    hidden = prefix_hidden_states(vla, kwargs)
    assert len(hidden) == n + 1
    pos = vla.prepare_inputs(IMAGES, COMMANDS)["positions"]
    last = kwargs["attention_mask"].sum(1) - 1
    assert torch.equal(pos["last_prompt"], last)
    rows = torch.arange(len(COMMANDS))
    m = pos["instruction"].float()[..., None]
    for i in range(n - 1):
        np.testing.assert_array_equal(feats[(f"llm.layer.{i}", "last_prompt")],
                                      hidden[i + 1][rows, last].numpy())
        np.testing.assert_allclose(feats[(f"llm.layer.{i}", "instruction")],
                                   ((hidden[i + 1] * m).sum(1) / m.sum(1)).numpy(), atol=1e-6)
    # the last entry is after the final norm; the last layer's hook sees the stream before it
    norm = vla.model.model.vlm.language_model.norm
    with torch.no_grad():
        normed = norm(torch.from_numpy(feats[(f"llm.layer.{n - 1}", "last_prompt")]))
    np.testing.assert_allclose(normed.numpy(), hidden[n][rows, last].numpy(), atol=1e-5)


def test_hooks_inside_sample_actions_equal_output_hidden_states(vla: PI0VLA) -> None:
    """Hooks on the stable layer names fire inside the class's own ``sample_actions``: the
    VLM layers once (the prefix), the expert layers once per flow step; their first firing
    equals ``output_hidden_states`` of the prefix forward and of the class's forward at
    t = 1 (the first Euler step)."""
    kwargs = reference_inputs(vla, IMAGES[:2], COMMANDS[:2])
    noise = noise_for(vla, 2, seed=3)
    mods = vla.layer_modules()
    n = vla.model.config.vlm_config.text_config.num_hidden_layers
    names = [f"llm.layer.{i}" for i in range(n)] + [f"expert.layer.{i}" for i in range(n)]
    seen: dict[str, list[torch.Tensor]] = {k: [] for k in names}

    def hook(name: str):
        def fn(_module, _args, out):
            seen[name].append((out[0] if isinstance(out, tuple) else out).detach().clone())

        return fn

    handles = [mods[k].register_forward_hook(hook(k)) for k in names]
    try:
        model_sample(vla, kwargs, noise)
    finally:
        for h in handles:
            h.remove()
    assert all(len(seen[f"llm.layer.{i}"]) == 1 for i in range(n))
    assert all(len(seen[f"expert.layer.{i}"]) == vla.num_inference_steps for i in range(n))
    prefix = prefix_hidden_states(vla, kwargs)
    for i in range(n - 1):
        torch.testing.assert_close(seen[f"llm.layer.{i}"][0], prefix[i + 1], rtol=0, atol=0)
    with torch.no_grad():
        first_step = vla.model(noise=torch.from_numpy(noise), timestep=torch.ones(2),
                               output_hidden_states=True, **kwargs)
    expert = first_step.hidden_states
    assert expert is not None and len(expert) == n + 1
    for i in range(n - 1):
        torch.testing.assert_close(seen[f"expert.layer.{i}"][0], expert[i + 1],
                                   rtol=0, atol=1e-6)


# ---- the prompt limit ---------------------------------------------------------------------
def command_of(vla: PI0VLA, total: int) -> str:
    """A command whose prompt (BOS and template included) is ``total`` tokens: digits never
    occur in the tokenizer's training text, so each is one token and nothing merges."""
    base = len(prompt_ids(vla, "1"))
    command = "1" * (total - base + 1)
    assert len(prompt_ids(vla, command)) == total
    return command


def test_prompt_limit_is_openpi_truncation(vla: PI0VLA) -> None:
    P = vla.max_prompt_tokens
    n_img = vla.num_image_tokens
    fits, over = command_of(vla, P), command_of(vla, P + 1)
    noise = noise_for(vla, 1, seed=4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # exactly at the limit: no warning, nothing cut
        inp = vla.prepare_inputs(IMAGES[:1], [fits])
        vla.sample_actions(IMAGES[:1], [fits], noise)
    assert int(inp["attention_mask"].sum()) == n_img + P
    assert inp["input_ids"][0, n_img:].tolist() == prompt_ids(vla, fits)
    assert fits not in vla.truncated_commands
    with pytest.warns(UserWarning, match=f"truncated to {P} prompt tokens"):
        got = vla.sample_actions(IMAGES[:1], [over], noise)
    assert vla.truncated_commands[over] == 1
    inp = vla.prepare_inputs(IMAGES[:1], [over])
    # openpi keeps the first P tokens: the template's tail ("\n" / "Action: ") is lost
    assert inp["input_ids"][0, n_img:].tolist() == prompt_ids(vla, over)[:P]
    ref = model_sample(vla, reference_inputs(vla, IMAGES[:1], [over], cut=P), noise)
    np.testing.assert_array_equal(got, ref)


def test_prompt_limit_error_mode(vla: PI0VLA) -> None:
    strict = PI0VLA(vla.model, vla.tokenizer, long_prompt="error")
    P = strict.max_prompt_tokens
    strict.prepare_inputs(IMAGES[:1], [command_of(vla, P)])  # at the limit: fine
    with pytest.raises(VLAError, match=f"{P + 1}-token prompt .* limit of {P}") as err:
        strict.act(IMAGES[:1], [command_of(vla, P + 1)], seed=0)
    assert "\n" not in str(err.value)
    with pytest.raises(VLAError, match="long_prompt"):
        PI0VLA(vla.model, vla.tokenizer, long_prompt="cut")


# ---- real-checkpoint failure modes --------------------------------------------------------
STATS = {"norm_stats": {
    "actions": {"mean": [0.5] * 32, "std": [2.0] * 32, "q01": [-3.0] * 32, "q99": [1.0] * 32},
    "state": {"mean": [0.1] * 32, "std": [0.5] * 32, "q01": [-1.0] * 32, "q99": [1.0] * 32},
}}


@pytest.fixture(scope="module")
def saved_pi0(tmp_path_factory) -> tuple[PI0VLA, Path]:
    """A published-layout pi0 saved as a transformers checkpoint without statistics."""
    torch.set_num_threads(1)
    vla = load_pi0(tiny=True, published_layout=True)
    folder = tmp_path_factory.mktemp("pi0") / "bare"
    vla.model.save_pretrained(folder)
    vla.tokenizer.save_pretrained(folder)
    return vla, folder


def copy_of(folder: Path, dest: Path, *, drop: tuple[str, ...] = ()) -> Path:
    shutil.copytree(folder, dest)
    for pattern in drop:
        for f in dest.glob(pattern):
            f.unlink()
    return dest


def one_line_error(match: str, *args, **kwargs) -> str:
    with pytest.raises(VLAError, match=match) as err:
        load_pi0(*args, **kwargs)
    assert "\n" not in str(err.value)
    return str(err.value)


def test_missing_statistics(saved_pi0, tmp_path) -> None:
    vla, folder = saved_pi0
    msg = one_line_error("no dataset statistics", str(folder))
    assert "unnorm_stats=" in msg and "raw_actions=True" in msg
    raw = load_pi0(str(folder), raw_actions=True)
    noise = noise_for(vla, 1)
    np.testing.assert_array_equal(raw.sample_actions(IMAGES[:1], COMMANDS[:1], noise),
                                  vla.sample_actions(IMAGES[:1], COMMANDS[:1], noise))
    one_line_error("unnorm_stats file not found", str(folder), unnorm_stats=str(tmp_path / "x"))
    (tmp_path / "empty.json").write_text("{}")
    one_line_error("holds no dataset statistics", str(folder),
                   unnorm_stats=str(tmp_path / "empty.json"))


def test_openpi_norm_stats(saved_pi0, tmp_path) -> None:
    vla, folder = saved_pi0
    ckpt = copy_of(folder, tmp_path / "with_assets")
    (ckpt / "assets" / "libero").mkdir(parents=True)
    (ckpt / "assets" / "libero" / "norm_stats.json").write_text(json.dumps(STATS))
    loaded = load_pi0(str(ckpt))
    assert loaded.describe()["unnorm"] == "mean_std"  # pi0 prefers mean/std, as PI0Processor
    noise = noise_for(vla, 1)
    states = np.full((1, 8), 0.6)
    raw = vla.sample_actions(IMAGES[:1], COMMANDS[:1], noise, states=(states - 0.1) / 0.5)
    got = loaded.sample_actions(IMAGES[:1], COMMANDS[:1], noise, states=states)
    np.testing.assert_allclose(got, raw * 2.0 + 0.5, rtol=1e-5, atol=1e-5)
    # the same file named explicitly
    named = load_pi0(str(folder), unnorm_stats=str(ckpt / "assets" / "libero" / "norm_stats.json"))
    np.testing.assert_array_equal(named.sample_actions(IMAGES[:1], COMMANDS[:1], noise,
                                                       states=states), got)
    (ckpt / "assets" / "droid").mkdir()
    (ckpt / "assets" / "droid" / "norm_stats.json").write_text(json.dumps(STATS))
    one_line_error("several datasets; pass unnorm_stats=", str(ckpt))


def test_states_without_state_statistics(saved_pi0, tmp_path) -> None:
    _, folder = saved_pi0
    actions_only = {"norm_stats": {"actions": STATS["norm_stats"]["actions"]}}
    (tmp_path / "norm_stats.json").write_text(json.dumps(actions_only))
    loaded = load_pi0(str(folder), unnorm_stats=str(tmp_path / "norm_stats.json"))
    loaded.act(IMAGES[:1], COMMANDS[:1], seed=0)  # no states: fine
    with pytest.raises(VLAError, match="no state statistics") as err:
        loaded.act(IMAGES[:1], COMMANDS[:1], states=np.zeros((1, 8)), seed=0)
    assert "\n" not in str(err.value)


def test_wrong_checkpoint_formats(saved_pi0, tmp_path) -> None:
    _, folder = saved_pi0
    lerobot = tmp_path / "lerobot"
    lerobot.mkdir()
    (lerobot / "config.json").write_text(json.dumps({"type": "pi0", "chunk_size": 50}))
    one_line_error("LeRobot policy checkpoint", str(lerobot))
    openpi = tmp_path / "openpi"
    (openpi / "params").mkdir(parents=True)
    (openpi / "assets").mkdir()
    one_line_error(r"openpi \(JAX\) checkpoint.*--vla remote", str(openpi))
    empty = tmp_path / "empty"
    empty.mkdir()
    one_line_error("has no config.json", str(empty))
    paligemma = tmp_path / "paligemma"
    paligemma.mkdir()
    (paligemma / "config.json").write_text(json.dumps({"model_type": "paligemma"}))
    one_line_error("'paligemma' model, not pi0/pi05", str(paligemma))
    openvla = tmp_path / "openvla"
    openvla.mkdir()
    (openvla / "config.json").write_text(json.dumps(
        {"model_type": "openvla", "auto_map": {"AutoConfig": "configuration_prismatic.X"}}))
    one_line_error("use --vla openvla", str(openvla))


def test_missing_tokenizer_and_weights(saved_pi0, tmp_path) -> None:
    _, folder = saved_pi0
    no_tok = copy_of(folder, tmp_path / "no_tok", drop=("tokenizer*", "special_tokens*"))
    one_line_error("no tokenizer at .* pass tokenizer=", str(no_tok), raw_actions=True)
    loaded = load_pi0(str(no_tok), raw_actions=True, tokenizer=str(folder))  # the named fix
    assert loaded.tokenizer.is_fast
    no_weights = copy_of(folder, tmp_path / "no_weights", drop=("*.safetensors",))
    one_line_error("cannot load pi0 from", str(no_weights), raw_actions=True)


# ---- server / remote = in-process ---------------------------------------------------------
@contextmanager
def pi0_server(*args: str) -> Iterator[Server]:
    """``python -m grounder.vla.serve --vla pi0 ...`` on a free port."""
    cmd = [sys.executable, "-m", "grounder.vla.serve", "--vla", "pi0", "--port", "0", *args]
    with serve_process(cmd, "pi0", env={"OMP_NUM_THREADS": "1"}, timeout=120) as server:
        yield server


@pytest.mark.slow
def test_served_checkpoint_equals_in_process(saved_pi0, tmp_path) -> None:
    vla, folder = saved_pi0
    ckpt = copy_of(folder, tmp_path / "served")
    (ckpt / "norm_stats.json").write_text(json.dumps(STATS))
    local = load_pi0(str(ckpt))
    long = command_of(vla, 60)
    commands = [COMMANDS[0], long]
    states = np.full((2, 8), 0.3)
    noise = noise_for(vla, 2, seed=9)
    with pi0_server("--arg", f"checkpoint={ckpt}") as server:
        remote = make_vla("remote", host="127.0.0.1", port=server.port, timeout=60.0)
        try:
            assert remote.noise_shape(2) == (2, 50, 32) and remote.chunk_size == 50
            info = remote.describe()["server"]
            assert info["variant"] == "pi0" and info["max_prompt_tokens"] == 48
            with pytest.warns(UserWarning, match="truncated to 48"):  # the server cuts it too
                in_process = local.sample_actions(IMAGES[:2], commands, noise, states=states)
            np.testing.assert_array_equal(
                remote.sample_actions(IMAGES[:2], commands, noise, states=states), in_process)
            np.testing.assert_array_equal(
                remote.act(IMAGES[:2], commands, states=states, seed=5),
                local.act(IMAGES[:2], commands, states=states, seed=5))
        finally:
            remote.close()
        with server.client(openpi=True) as openpi:  # openpi's infer: one fresh draw per row
            assert openpi.act(IMAGES[:1], COMMANDS[:1], states=states[:1]).shape == (1, 50, 7)
        code, err = server.stop()
    assert code == 0, err
