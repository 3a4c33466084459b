"""Hooks capture exactly the hidden states the models report, at the chosen positions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from probing.hooks import (
    FeaturesFolderError,
    FeatureWriter,
    LayerCapture,
    LayerError,
    edit_outputs,
    extract_features,
    features_frame,
    load_features,
    random_init_like,
    resolve_layers,
)

COMMANDS = ["put carrot on wifi sign", "put the carrot on the red board on the left",
            "put carrot on stop sign"]


@pytest.fixture(scope="module")
def images():
    return np.random.default_rng(0).integers(0, 256, (3, 96, 96, 3), dtype=np.uint8)


def test_capture_equals_hidden_states(vla, images):
    with LayerCapture(vla) as cap:
        feats = cap.capture(images, COMMANDS)
    inputs = vla.prepare_inputs(images, COMMANDS)
    out = vla.forward_inputs(inputs)  # output_hidden_states=True: the reference
    pos = inputs["positions"]
    rows = torch.arange(len(COMMANDS))
    n_layers = len(out.hidden_states) - 1
    for i in range(n_layers):
        ref = out.hidden_states[i + 1]
        got = feats[(f"llm.layer.{i}", "last_prompt")]
        if i == n_layers - 1:
            # HF's last hidden_states entry is after the final norm; the hook sees the
            # layer's own output
            got = vla._core.language_model.model.norm(torch.from_numpy(got)).detach().numpy()
        np.testing.assert_allclose(got, ref[rows, pos["last_prompt"]].numpy(), atol=1e-5)
        if i < n_layers - 1:
            for name in ("instruction", "patches"):
                m = pos[name].float()[..., None]
                mean = (ref * m).sum(1) / m.sum(1)
                np.testing.assert_allclose(feats[(f"llm.layer.{i}", name)], mean.numpy(),
                                           atol=1e-5)
    np.testing.assert_allclose(feats[("projector", "patches")],
                               out.projector_features.mean(1).numpy(), atol=1e-6)


def test_one_forward_captures_all_layers(vla, images):
    calls = []
    handle = vla._core.language_model.register_forward_pre_hook(lambda *a: calls.append(1))
    try:
        feats = extract_features(vla, images, COMMANDS, batch_size=8)
    finally:
        handle.remove()
    assert len(calls) == 1
    assert {k[0] for k in feats} == {"vision", "projector", "llm.layer.0", "llm.layer.1"}
    d = vla._core.config.text_config.hidden_size
    assert feats[("llm.layer.1", "last_prompt")].shape == (3, d)


def test_positions_are_within_the_sequence(vla, images):
    inputs = vla.prepare_inputs(images, COMMANDS)
    pos = inputs["positions"]
    assert pos["instruction"].sum(1).min() > 0
    assert not (pos["instruction"] & pos["patches"]).any()
    # the last prompt position is after every instruction token
    last_instr = pos["instruction"].float().cumsum(1).argmax(1)
    assert (pos["last_prompt"] >= last_instr).all()


def test_unknown_layer_is_one_line(vla):
    with pytest.raises(LayerError, match=r"unknown layer 'llm.layer.9'; available: vision, "
                                         r"projector, llm.layer.0..1"):
        resolve_layers(vla, "llm.layer.9")
    assert resolve_layers(vla, "llm") == ["llm.layer.0", "llm.layer.1"]


def test_named_modules_paths_address_the_same_modules(vla, images):
    path = "language_model.model.layers.1"
    mlp = f"{path}.mlp"
    vision_block = "vision_backbone.featurizer.encoder.layers.0"
    seen = {}
    handle = vla._core.get_submodule(mlp).register_forward_hook(
        lambda m, a, out: seen.setdefault("mlp", out.detach()))
    try:
        with LayerCapture(vla, ["llm.layer.1", path, mlp, vision_block],
                          positions=["last_prompt", "patches"]) as cap:
            feats = cap.capture(images, COMMANDS)
    finally:
        handle.remove()
    for pos in ("last_prompt", "patches"):  # the short name and its path: one module
        np.testing.assert_array_equal(feats[(path, pos)], feats[("llm.layer.1", pos)])
    last = vla.prepare_inputs(images, COMMANDS)["positions"]["last_prompt"]
    np.testing.assert_allclose(feats[(mlp, "last_prompt")],
                               seen["mlp"][torch.arange(3), last].numpy(), atol=1e-6)
    # a vision submodule sees only the image: its patch mean whatever the position
    np.testing.assert_array_equal(feats[(vision_block, "last_prompt")],
                                  feats[(vision_block, "patches")])
    assert resolve_layers(vla, f"{mlp},llm.layer.0") == ["llm.layer.0", mlp]


def test_unknown_layer_or_path_is_one_line_listing_short_names(vla):
    for bad in ("llm.layer.9", "language_model.model.layers.7"):
        with pytest.raises(LayerError) as err:
            with LayerCapture(vla, [bad]):
                pass
        msg = str(err.value)
        assert "\n" not in msg and f"unknown layer {bad!r}" in msg
        assert "vision, projector, llm.layer.0..1, or any named_modules() path" in msg
        assert "'language_model.model.layers.0.mlp'" in msg  # a real path, as an example


def test_edit_hook_is_removable_and_restores_the_model_bit_for_bit(vla, images):
    prefix = vla.greedy_prefix(images, COMMANDS)
    before = vla.action_distributions(images, COMMANDS, prefix)
    params = {k: v.clone() for k, v in vla.model.state_dict().items()}

    def hooks(vla):  # transformers installs output-capturing hooks of its own: compare
        return {n: list(m._forward_hooks) for n, m in vla.model.named_modules()}

    own_hooks = hooks(vla)
    with edit_outputs(vla, {"llm.layer.0": lambda h: h}):  # identity: nothing changes
        np.testing.assert_array_equal(vla.action_distributions(images, COMMANDS, prefix),
                                      before)
    with edit_outputs(vla, {"language_model.model.layers.0": torch.zeros_like,
                            "llm.layer.1": lambda h: h * 2}):
        edited = vla.action_distributions(images, COMMANDS, prefix)
    assert np.abs(edited - before).max() > 1e-3
    with pytest.raises(RuntimeError, match="boom"), \
            edit_outputs(vla, {"llm.layer.0": torch.zeros_like}):
        raise RuntimeError("boom")
    np.testing.assert_array_equal(vla.action_distributions(images, COMMANDS, prefix), before)
    assert hooks(vla) == own_hooks
    after = vla.model.state_dict()
    assert all(torch.equal(after[k], v) for k, v in params.items())
    with pytest.raises(LayerError, match="unknown layer 'nope'"):
        with edit_outputs(vla, {"llm.layer.0": torch.zeros_like, "nope": torch.zeros_like}):
            pass
    assert hooks(vla) == own_hooks  # none left behind


def test_writer_rerun_replaces_never_mixes(vla, images, tmp_path):
    folder = tmp_path / "f"
    with FeatureWriter(folder, shard_size=2) as w:  # 3 rows: shards 0 and 1
        extract_features(vla, images, COMMANDS, batch_size=1, writer=w,
                         meta=[{"run": 1, "seed": i} for i in range(3)])
    (folder / "notes.txt").write_text("kept")
    with FeatureWriter(folder, shard_size=8) as w:  # a second run into the same folder
        feats = extract_features(vla, images[:2], COMMANDS[:2], batch_size=2, writer=w,
                                 meta=[{"run": 2, "seed": i} for i in range(2)])
    df, arrays = load_features(folder)
    assert df.run.tolist() == [2, 2] and df.seed.tolist() == [0, 1]
    assert sorted(p.name for p in folder.glob("shard_*.npz")) == ["shard_00000.npz"]
    np.testing.assert_array_equal(arrays["llm.layer.1|last_prompt"],
                                  feats[("llm.layer.1", "last_prompt")])
    assert (folder / "notes.txt").read_text() == "kept"  # only the writer's own files go
    with FeatureWriter(folder):  # a run that writes nothing still replaces
        pass
    assert not (folder / "meta.csv").exists() and not list(folder.glob("shard_*.npz"))


def test_load_features_refuses_a_folder_that_mixes_runs(vla, images, tmp_path):
    import pandas as pd

    folder = tmp_path / "f"
    with FeatureWriter(folder, shard_size=8) as w:
        extract_features(vla, images, COMMANDS, writer=w)
    # what the old writer left after a second, smaller run: rows appended to meta.csv
    # (with a second header), shard 0 overwritten with 2 rows
    meta = pd.read_csv(folder / "meta.csv")
    meta.iloc[:2].to_csv(folder / "meta.csv", mode="a", index=False, header=True)
    with pytest.raises(FeaturesFolderError, match="mixes runs"):
        load_features(folder)
    meta.to_csv(folder / "meta.csv", index=False)
    with np.load(folder / "shard_00000.npz") as z:
        np.savez(folder / "shard_00000.npz", **{k: z[k][:2] for k in z.files})
    with pytest.raises(FeaturesFolderError, match="holds 2 rows but meta.csv lists 3"):
        load_features(folder)


def test_features_frame_matches_what_load_features_reads(vla, images, tmp_path):
    meta = [{"seed": i, "command": c} for i, c in enumerate(COMMANDS)]
    with FeatureWriter(tmp_path / "f") as w:
        feats = extract_features(vla, images, COMMANDS, writer=w, meta=meta)
    df, arrays = features_frame(feats, meta)
    df2, arrays2 = load_features(tmp_path / "f")
    assert df.equals(df2[list(df.columns)]) and arrays.keys() == arrays2.keys()
    for k in arrays:
        np.testing.assert_array_equal(arrays[k], arrays2[k])
    with pytest.raises(ValueError, match="2 metadata rows for 3 feature rows"):
        features_frame(feats, meta[:2])


def test_writer_round_trip(vla, images, tmp_path):
    meta = [{"seed": i, "command": c} for i, c in enumerate(COMMANDS)]
    with FeatureWriter(tmp_path / "f", shard_size=2) as w:
        feats = extract_features(vla, images, COMMANDS, batch_size=2, writer=w, meta=meta)
    df, arrays = load_features(tmp_path / "f")
    assert df.seed.tolist() == [0, 1, 2] and df.shard.nunique() == 2
    np.testing.assert_array_equal(arrays["llm.layer.1|last_prompt"],
                                  feats[("llm.layer.1", "last_prompt")])


def test_random_init_same_architecture_new_weights(vla, images):
    rand = random_init_like(vla)
    assert rand.model.config.to_dict() == vla.model.config.to_dict()
    a = extract_features(vla, images, COMMANDS, layers=["llm.layer.1"])
    b = extract_features(rand, images, COMMANDS, layers=["llm.layer.1"])
    key = ("llm.layer.1", "last_prompt")
    assert a[key].shape == b[key].shape and not np.allclose(a[key], b[key])
    assert vla.model is not rand.model


def test_pi0_vlm_layers(images):
    from grounder.vla.pi0 import load_pi0

    torch.set_num_threads(1)
    vla = load_pi0(tiny=True)
    with LayerCapture(vla, ["projector", "llm.layer.0"]) as cap:
        feats = cap.capture(images, COMMANDS)
    inputs = vla.prepare_inputs(images, COMMANDS)
    ids, mask = inputs["input_ids"], inputs["attention_mask"]
    with torch.no_grad():  # the reference: forward_inputs' VLM call with hidden states
        embeds = vla.model.model.embed_prefix(ids, inputs["pixel_values"],
                                              inputs["pixel_attention_mask"])
        out = vla._vlm(inputs_embeds=embeds, attention_mask=mask,
                       position_ids=mask.cumsum(-1) - 1, token_type_ids=torch.zeros_like(ids),
                       use_cache=False, output_hidden_states=True)
    ref = out.hidden_states[1][torch.arange(3), inputs["positions"]["last_prompt"]]
    np.testing.assert_allclose(feats[("llm.layer.0", "last_prompt")], ref.numpy(), atol=1e-5)
    assert feats[("projector", "patches")].shape[0] == 3


def test_openvla_remote_class_layers(tmp_path, images):
    """The same hooks on an OpenVLA-format remote-code checkpoint loaded by load_openvla."""
    from pathlib import Path

    from grounder.vla.minivla import build_tiny_minivla
    from grounder.vla.minivla import modeling as minivla_modeling
    from grounder.vla.openvla import load_openvla

    model, tokenizer = build_tiny_minivla(seed=1)
    folder = tmp_path / "tiny-openvla"
    folder.mkdir()
    (folder / "modeling_tiny_openvla.py").write_text(Path(minivla_modeling.__file__).read_text())
    model.config.auto_map = {"AutoConfig": "modeling_tiny_openvla.MiniVLAConfig",
                             "AutoModelForVision2Seq":
                                 "modeling_tiny_openvla.MiniVLAForActionPrediction"}
    model.save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    vla = load_openvla(str(folder))
    assert type(vla.model).__module__.startswith("transformers_modules")
    with LayerCapture(vla, ["llm.layer.0"], positions=["last_prompt"]) as cap:
        feats = cap.capture(images, COMMANDS)
    inputs = vla.prepare_inputs(images, COMMANDS)
    out = vla.forward_inputs(inputs)
    ref = out.hidden_states[1][torch.arange(3), inputs["positions"]["last_prompt"]]
    np.testing.assert_allclose(feats[("llm.layer.0", "last_prompt")], ref.numpy(), atol=1e-5)
    assert random_init_like(vla).model.config.to_dict() == vla.model.config.to_dict()


def test_release_freed_memory_returns_heap_pages_to_the_os():
    from pathlib import Path

    from probing import hooks

    if hooks._MALLOC_TRIM is None:
        pytest.skip("not glibc")

    def rss_mb() -> float:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
        raise RuntimeError("no VmRSS")

    # 100 KB blocks stay under glibc's mmap threshold; a block allocated after them pins
    # the top of the heap, so freeing them leaves their pages in the heap (as a forward's
    # activations are left behind the features it keeps).
    blocks = [bytearray(b"x" * 100_000) for _ in range(2000)]
    pin = bytearray(b"x" * 100_000)
    before_free = rss_mb()
    del blocks
    kept = rss_mb()
    hooks.release_freed_memory()
    after = rss_mb()
    assert kept > before_free - 50, "glibc kept the freed pages"
    assert after < kept - 100, (before_free, kept, after)
    del pin
