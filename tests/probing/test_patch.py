"""Activation patching: own states change nothing (exactly), B's states everywhere give B's
distribution, misaligned commands are refused in one line, and the model is left as it was."""

from __future__ import annotations

import numpy as np
import pytest

from probing.patch import (
    PatchError,
    _index,
    capture_states,
    group_positions,
    patch_sweep,
    patched_distributions,
    recovered_table,
)

# the tiny tokenizer splits "green" and "yellow" into three tokens each, "blue" too, and
# "left"/"right"/"middle" are one token: every B aligns with A token for token
A = ["put the carrot on the green board on the left"] * 3
B = ["put the carrot on the yellow board on the right",
     "put the carrot on the blue board on the middle",
     "put the carrot on the green board on the right"]
LAYERS = ["llm.layer.0", "llm.layer.1"]


@pytest.fixture(scope="module")
def images():
    return np.random.default_rng(0).integers(0, 256, (3, 96, 96, 3), dtype=np.uint8)


def _all_layers(vla, images, source, group):
    """Patch every layer at once with ``source``'s states at ``group``."""
    prefix = vla.greedy_prefix(images, A)
    p_a = vla.action_distributions(images, A, prefix)
    p_src, states = capture_states(vla, images, source, prefix, LAYERS)
    index = _index(group_positions(vla, images, A, source, group))
    patched = patched_distributions(vla, images, A, prefix,
                                    {n: (states[n], index) for n in LAYERS})
    return p_a, p_src, patched


def test_patching_with_own_states_changes_nothing_exactly(vla, images):
    for group in ("instruction", "last_prompt", "patches", "all"):
        p_a, _, patched = _all_layers(vla, images, A, group)
        np.testing.assert_array_equal(patched, p_a)
    rows = patch_sweep(vla, images, A, A, groups="instruction,last_prompt,patches,all")
    assert (rows.kl_ab == 0).all() and (rows.kl_patched == 0).all()
    assert rows.recovered.isna().all()  # nothing to recover: not a fake 0 or 1


def test_patching_all_layers_from_b_reproduces_b(vla, images):
    p_a, p_b, patched = _all_layers(vla, images, B, "all")
    assert np.abs(p_a - p_b).max() > 1e-5  # the commands act differently (a tiny random model)
    np.testing.assert_array_equal(patched, p_b)


def test_sweep_heat_map_values(vla, images):
    prefix = vla.greedy_prefix(images, A)
    before = vla.action_distributions(images, A, prefix)
    rows = patch_sweep(vla, images, A, B, groups=["instruction", "last_prompt", "patches",
                                                  "all"])
    assert len(rows) == len(LAYERS) * 4 * 3 and (rows.kl_ab > 0).all()
    table = recovered_table(rows)
    assert list(table.index) == LAYERS
    assert list(table.columns) == ["instruction", "last_prompt", "patches", "all"]
    np.testing.assert_allclose(table["all"], 1.0, atol=1e-9)  # the upper bound, every layer
    # patches precede the prompt: in a causal model B's states there are A's (up to
    # float32 rounding: the patched forward has more rows than A's, and the BLAS may block
    # another batch size differently)
    np.testing.assert_allclose(table["patches"], 0.0, atol=1e-5)
    # the last layer's instruction states reach no later position's logits
    assert table.loc["llm.layer.1", "instruction"] == 0.0
    assert table.loc["llm.layer.0", "instruction"] > 0.05
    # the edit hooks are gone: the model computes what it did before
    np.testing.assert_array_equal(vla.action_distributions(images, A, prefix), before)


def test_misaligned_or_bad_input_is_refused_in_one_line(vla, images):
    red = ["put the carrot on the red board on the left"] * 3  # "red" is two tokens
    with pytest.raises(PatchError, match=r"observation 0: .* tokenise to 12 and 11 "
                                         r"instruction tokens"):
        patch_sweep(vla, images, A, red, groups="instruction")
    rows = patch_sweep(vla, images, A, red, groups="last_prompt,patches")  # these align
    assert set(rows.group) == {"last_prompt", "patches"}
    with pytest.raises(PatchError, match="unknown position group 'prompt'; choose from "
                                         "instruction, suffix, last_prompt, patches, all"):
        patch_sweep(vla, images, A, B, groups="prompt")
    with pytest.raises(PatchError, match="sequences of 96 and 95 tokens"):
        patch_sweep(vla, images, A, red, groups="all")
    with pytest.raises(PatchError, match="batch_size must be >= 1, got 0"):
        patch_sweep(vla, images, A, B, batch_size=0)

    class Plain:
        name = "plain"

    with pytest.raises(PatchError, match="needs an OpenVLA-format .* 'plain' is not one"):
        patch_sweep(Plain(), images, A, B)


def test_commands_of_different_lengths_align_by_the_documented_rule(vla, images):
    red = ["put the carrot on the red board on the left"] * 3  # one token shorter than A
    last_a = vla.prepare_inputs(images, A)["positions"]["last_prompt"]
    last_red = vla.prepare_inputs(images, red)["positions"]["last_prompt"]
    assert (last_a - last_red == 1).all()
    # suffix: the template's tail, position for position from the end; last_prompt: the last
    for group in ("suffix", "last_prompt"):
        for (dst, src), la in zip(group_positions(vla, images, A, red, group), last_a):
            assert len(dst) == len(src) and dst[-1] == int(la)
            np.testing.assert_array_equal(dst - src, 1)
    rows = patch_sweep(vla, images, A, red, groups="suffix,last_prompt,patches")
    assert (rows.kl_ab > 0).all() and rows.recovered.notna().all()


def test_sweep_values_do_not_depend_on_its_batch_size(vla, images):
    groups = "suffix,last_prompt,patches"
    whole = patch_sweep(vla, images, A, B, groups=groups)  # one chunk
    for batch_size in (1, 3, 6):  # chunks of 1, 1 and 2 observations
        chunked = patch_sweep(vla, images, A, B, groups=groups, batch_size=batch_size)
        assert list(chunked.layer + chunked.group) == list(whole.layer + whole.group)
        np.testing.assert_array_equal(chunked.kl_ab, whole.kl_ab)
        np.testing.assert_array_equal(chunked.kl_patched, whole.kl_patched)
    # rows of different lengths: each chunk pads to its own width, so float32 rounding
    # differs (the KLs here are ~1e-5 nats)
    mixed = [B[0], "put the carrot on the red board on the left", B[2]]
    whole = patch_sweep(vla, images, A, mixed, groups=groups)
    chunked = patch_sweep(vla, images, A, mixed, groups=groups, batch_size=1)
    np.testing.assert_allclose(chunked.kl_ab, whole.kl_ab, rtol=1e-2, atol=1e-7)
    np.testing.assert_allclose(chunked.kl_patched, whole.kl_patched, rtol=1e-2, atol=1e-7)


def test_sweep_distributions_are_the_backends_bit_for_bit(vla, images):
    from probing.patch import sweep_distributions

    cmds = [A[0], "put the carrot on the red board", "go"]  # three prompt lengths
    prefix = vla.greedy_prefix(images, cmds)
    np.testing.assert_array_equal(sweep_distributions(vla, images, cmds, prefix),
                                  vla.action_distributions(images, cmds, prefix))
    # the head is back to every position afterwards
    inputs = vla.prepare_inputs(images, cmds)
    out = vla.model(input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"],
                    pixel_values=inputs["pixel_values"])
    assert out.logits.shape[1] == inputs["positions"]["patches"].shape[1]


# ---- the suffix group, closed-loop patching, the CLI -----------------------------------------
def test_suffix_group_aligns_and_own_states_change_nothing(vla, images):
    p_a, _, patched = _all_layers(vla, images, A, "suffix")
    np.testing.assert_array_equal(patched, p_a)
    pos = group_positions(vla, images, A, B, "suffix")
    last = vla.prepare_inputs(images, A)["positions"]["last_prompt"]
    for (dst, src), lp in zip(pos, last):
        np.testing.assert_array_equal(dst, src)
        assert dst[-1] == int(lp) and len(dst) > 1  # the template's tail, last prompt included
    rows = patch_sweep(vla, images, A, B, groups="suffix,last_prompt")
    table = recovered_table(rows)
    # the suffix holds the last prompt position: it recovers at least as much
    assert (table["suffix"] >= table["last_prompt"] - 1e-12).all()


def test_closed_loop_patch_is_exact_and_leaves_the_model_as_it_was(vla, images):
    import copy

    from probing.patch import patched_vla

    before = vla.act(images, A)
    # B = A: patching a run with its own states changes nothing, bit for bit
    same = patched_vla(vla, "llm.layer.0", "instruction", A[0])
    np.testing.assert_array_equal(same.act(images, A), before)
    # the KV-cached decode (patched prompt forward, decode steps through the cache) gives
    # the tokens a full recompute per token (patched every forward) gives
    recompute = copy.copy(vla)
    recompute.use_cache = False
    for layer, group in (("llm.layer.0", "instruction"), ("llm.layer.1", "suffix")):
        cached = patched_vla(vla, layer, group, B[0]).greedy_prefix(images, A)
        full = patched_vla(recompute, layer, group, B[0]).greedy_prefix(images, A)
        np.testing.assert_array_equal(cached, full)
    moved = patched_vla(vla, "llm.layer.0", "instruction", B[0])
    assert not np.array_equal(moved.greedy_prefix(images, A), vla.greedy_prefix(images, A))
    assert moved.describe()["edit"].startswith("patch llm.layer.0 @ instruction")
    np.testing.assert_array_equal(vla.act(images, A), before)  # hooks gone after each call
    with pytest.raises(PatchError, match="closed-loop patching takes a prompt group"):
        patched_vla(vla, "llm.layer.0", "all", B[0])


def test_best_patch_and_success_table():
    import pandas as pd

    from probing.patch import best_patch, success_table

    table = pd.DataFrame({"instruction": [0.9, 0.0], "suffix": [0.1, 0.9],
                          "all": [1.0, 1.0]}, index=["llm.layer.0", "llm.layer.1"])
    assert best_patch(table) == ("llm.layer.0", "instruction", 0.9)  # a tie: earliest layer
    with pytest.raises(PatchError, match="KL\\(A \\|\\| B\\) = 0 everywhere"):
        best_patch(table.assign(instruction=np.nan, suffix=np.nan))
    runs = pd.DataFrame({"variant": ["A"] * 4 + ["B"] * 4, "seed": list(range(4)) * 2,
                         "success": [0, 0, 1, 0, 1, 1, 1, 0]})
    s = success_table(runs, [("B", "A")], n_boot=200).set_index("row")
    assert s.loc["A", "success"] == 0.25 and s.loc["B", "success"] == 0.75
    assert s.loc["B - A", "success"] == pytest.approx(0.5) and s.loc["B - A", "episodes"] == 4
    assert s.loc["B - A", "ci_low"] <= 0.5 <= s.loc["B - A", "ci_high"]


def test_command_pairs_name_a_distractor_that_aligns(vla):
    from probing.data import episode_specs
    from probing.patch import command_pairs

    specs = episode_specs("public_info", 10)
    kept, cmd_a, cmd_b = command_pairs(vla, specs, "oracle")
    assert kept
    for spec, a, b in zip(kept, cmd_a, cmd_b):
        assert a != b and f"{spec.target.colour} board" in b
        rows, spans = vla.prompt_ids([a, b])
        assert len(rows[0]) == len(rows[1])
        assert spans[0][1] - spans[0][0] == spans[1][1] - spans[1][0]


def _cli(args, capsys):
    from probing import patch

    try:
        rc = patch.main(args)
    except SystemExit as err:  # argument errors exit before any work
        rc = err.code
    return rc, capsys.readouterr()


@pytest.mark.parametrize(("args", "needle"), [
    (["--groups", "prompt"], "unknown position group 'prompt'; choose from instruction, "
                             "suffix, last_prompt, patches, all"),
    (["--layers", "llm.layer.9"], "unknown layer 'llm.layer.9'; available: vision, "
                                  "projector, llm.layer.0..1, or any named_modules() path"),
    (["--layers", "language_model.model.nope"], "unknown layer 'language_model.model.nope'"),
    (["--layers", "projector"], "layer 'projector' sees only the image"),
    (["--dims", "size"], "--dims: unknown truth dimension 'size'"),
    (["--command-a", "put the carrot on the red board"], "--command-a and --command-b go "
                                                        "together"),
    (["--command-a", "put the carrot on the green board on the left", "--command-b",
      "put the carrot on the red board on the left", "--groups", "instruction"],
     "tokenise to 12 and 11 instruction tokens"),
    (["--vla", "nope"], "unknown VLA backend 'nope'"),
    (["--batch-size", "0"], "--batch-size must be >= 1, got 0"),
])
def test_cli_bad_input_is_one_line_exit_2(args, needle, tmp_path, capsys, monkeypatch):
    import probing.data

    monkeypatch.setattr(probing.data, "render_frames", _fake_frames)
    out = tmp_path / "out"
    rc, cap = _cli(["--checkpoint", "tiny", "--episodes", "3", "--rollouts", "0", *args,
                    "--out", str(out)], capsys)
    assert rc == 2
    errors = [ln for ln in cap.err.splitlines() if "error:" in ln]
    assert len(errors) == 1 and needle in errors[0], cap.err
    assert not out.exists()


def _fake_frames(specs, frame_steps=(0,), progress=None):
    rng = np.random.default_rng(0)
    return (rng.integers(0, 256, (len(specs) * len(frame_steps), 96, 96, 3), dtype=np.uint8),
            [(i, t) for i in range(len(specs)) for t in frame_steps])


def test_cli_writes_the_heat_map(tmp_path, capsys, monkeypatch):
    import json

    import pandas as pd

    import probing.data

    monkeypatch.setattr(probing.data, "render_frames", _fake_frames)
    out = tmp_path / "out"
    rc, cap = _cli(["--checkpoint", "tiny", "--episodes", "6", "--rollouts", "0",
                    "--groups", "instruction,suffix,last_prompt,patches,all",
                    "--out", str(out)], capsys)
    assert rc == 0, cap.err
    assert "best patch: llm.layer." in cap.out
    table = pd.read_csv(out / "patch_recovered.csv", index_col="layer")
    assert list(table.index) == LAYERS
    assert list(table.columns) == ["instruction", "suffix", "last_prompt", "patches", "all"]
    np.testing.assert_allclose(table["all"], 1.0, atol=1e-9)
    np.testing.assert_allclose(table["patches"], 0.0, atol=1e-5)  # as in the sweep test
    assert (out / "patch_heatmap.png").stat().st_size > 5_000
    res = json.loads((out / "patch_results.json").read_text())
    assert res["best"]["group"] != "all" and res["n_frames"] + res["dropped_episodes"] == 6
    assert len(pd.read_csv(out / "patch_rows.csv")) == 2 * 5 * res["n_frames"]


@pytest.mark.slow
def test_cli_closed_loop_in_the_simulator(tmp_path):
    import subprocess
    import sys

    import pandas as pd

    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "probing.patch", "--checkpoint", "tiny",
                           "--episodes", "4", "--rollouts", "2", "--max-steps", "4",
                           "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    runs = pd.read_csv(out / "patch_closed_loop.csv")
    assert runs.groupby("variant").size().to_dict() == {"A": 2, "A + best patch": 2, "B": 2}
    assert (runs.steps == 4).all()
    success = pd.read_csv(out / "patch_success.csv")
    assert "A + best patch - B" in set(success.row)
