"""The MiniVLA training recipe: data selection, CLI errors, a tiny run of the recipe."""

from __future__ import annotations

import numpy as np
import pytest

from grounder.recipes.train_minivla import (
    main,
    pregrasp_frames,
    release_counts,
    sampling_pool,
    training_frames,
)

OPEN, CLOSE = 1.0, -1.0


def _episode(grippers: list[float]) -> np.ndarray:
    actions = np.zeros((len(grippers), 7), np.float32)
    actions[:, 6] = grippers
    return actions


def test_training_frames_keeps_everything_by_default() -> None:
    actions = _episode([CLOSE, CLOSE, OPEN, OPEN, OPEN])
    np.testing.assert_array_equal(training_frames(actions, np.zeros(5, int), 0), np.arange(5))


def test_training_frames_cuts_each_episode_after_its_release() -> None:
    # Episode 0 starts grasped (closed), releases at frame 2; episode 1 is a full pick:
    # open approach, close, release at its frame 4. Only frames past release + 2 go.
    grasped = [CLOSE, CLOSE, OPEN, OPEN, OPEN, OPEN]
    pick = [OPEN, OPEN, CLOSE, CLOSE, OPEN, OPEN, OPEN]
    actions = np.concatenate([_episode(grasped), _episode(pick)])
    episode = np.array([0] * len(grasped) + [1] * len(pick))
    kept = training_frames(actions, episode, 2)
    np.testing.assert_array_equal(kept, [0, 1, 2, 3, 6, 7, 8, 9, 10, 11])


def test_release_counts_take_one_count_or_one_per_folder() -> None:
    assert release_counts("4", 3) == [4, 4, 4]
    assert release_counts("4,4,0", 3) == [4, 4, 0]
    for bad in ("4,0", "-1", "a"):
        with pytest.raises(ValueError, match="one per --demos folder"):
            release_counts(bad, 3)


def test_the_pool_cuts_after_release_per_folder() -> None:
    # Two folders with one grasped episode each; folder 1 keeps its hover (count 0).
    from grounder.recipes.train_minivla import TrainMiniVLAConfig

    grasped = [CLOSE, CLOSE, OPEN, OPEN, OPEN, OPEN]
    data = {"actions": np.concatenate([_episode(grasped)] * 2),
            "episode": np.repeat([0, 1], 6), "folder": np.repeat([0, 1], 6),
            "step": np.tile(np.arange(6), 2)}
    cfg = TrainMiniVLAConfig(demos="a,b", keep_after_release="1,0")
    np.testing.assert_array_equal(sampling_pool(cfg, data, specs=[]),
                                  [0, 1, 2, 6, 7, 8, 9, 10, 11])


def test_training_frames_keeps_an_episode_that_never_releases() -> None:
    actions = _episode([OPEN, CLOSE, CLOSE])
    np.testing.assert_array_equal(training_frames(actions, np.zeros(3, int), 1), [0, 1, 2])


def test_close_hold_keeps_only_the_first_frames_of_the_expert_hold() -> None:
    # A pick: approach (moving, open), the close command held still for three frames
    # (3-5), the lift (6-7, moving, shut), a release (8, open). close_hold=1 drops 4-5.
    actions = _episode([OPEN, OPEN, OPEN, CLOSE, CLOSE, CLOSE, CLOSE, CLOSE, OPEN])
    actions[:3, 2] = -0.5
    actions[6:8, 2] = 0.9
    episode = np.zeros(len(actions), int)
    np.testing.assert_array_equal(training_frames(actions, episode, 0, close_hold=1),
                                  [0, 1, 2, 3, 6, 7, 8])
    np.testing.assert_array_equal(training_frames(actions, episode, 0, close_hold=2),
                                  [0, 1, 2, 3, 4, 6, 7, 8])
    np.testing.assert_array_equal(training_frames(actions, episode, 0), np.arange(9))
    # a grasped start (shut from its first frame) has no close command to thin
    grasped = _episode([CLOSE, CLOSE, CLOSE, OPEN])
    np.testing.assert_array_equal(training_frames(grasped, np.zeros(4, int), 0, 1),
                                  np.arange(4))


def test_pregrasp_frames_run_from_a_pick_reset_through_the_first_close() -> None:
    # Episode 0 starts grasped (shut): no pre-grasp frames. Episode 1 picks: open
    # approach and descent (frames 0-2), closes at its frame 3, releases later.
    grasped = [CLOSE, CLOSE, OPEN, OPEN]
    pick = [OPEN, OPEN, OPEN, CLOSE, CLOSE, OPEN]
    actions = np.concatenate([_episode(grasped), _episode(pick)])
    episode = np.array([0] * len(grasped) + [1] * len(pick))
    np.testing.assert_array_equal(pregrasp_frames(actions, episode), [4, 5, 6, 7])
    # an episode that never closes is not a pick: nothing to weight
    assert len(pregrasp_frames(_episode([OPEN, OPEN]), np.zeros(2, int))) == 0


def test_cli_rejects_a_missing_folder_among_several(tmp_path, capsys) -> None:
    demos = tmp_path / "demos"
    demos.mkdir()
    with pytest.raises(SystemExit) as exc:
        main(["--demos", f"{demos},{tmp_path / 'missing'}", "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    assert "missing" in capsys.readouterr().err.strip().splitlines()[-1]


def test_demo_repeat_needs_one_count_per_folder(tmp_path, capsys) -> None:
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
    demos = f"{tmp_path / 'a'},{tmp_path / 'b'}"
    for bad in ("2", "1,0", "1,x"):
        with pytest.raises(SystemExit) as exc:
            main(["--demos", demos, "--demo-repeat", bad, "--out", str(tmp_path / "out")])
        assert exc.value.code == 2
        assert "--demo-repeat" in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "out").exists()


def test_task_repeat_enters_the_named_tasks_frames_that_many_times() -> None:
    from types import SimpleNamespace

    from grounder.recipes.train_minivla import TrainMiniVLAConfig, sampling_pool

    data = {"actions": _episode([OPEN] * 6), "episode": np.array([0, 0, 0, 1, 1, 2]),
            "step": np.array([0, 1, 2, 0, 1, 0]), "folder": np.zeros(6, int)}
    specs = [SimpleNamespace(task=t) for t in ("multi_plate", "pepper", "color")]

    def counts(task_repeat: str) -> list[int]:
        pool = sampling_pool(TrainMiniVLAConfig(task_repeat=task_repeat), data, specs)
        return np.bincount(pool, minlength=6).tolist()

    assert counts("") == [1] * 6
    assert counts("multi_plate=3") == [3, 3, 3, 1, 1, 1]
    assert counts("vl_think=2, pepper=4") == [1, 1, 1, 4, 4, 2]  # a group names its tasks


def test_task_repeat_is_task_count_pairs(tmp_path, capsys) -> None:
    from grounder.recipes.train_minivla import task_repeats

    assert task_repeats("multi_plate=2, pepper=3") == {"multi_plate": 2, "pepper": 3}
    assert task_repeats("") == {}
    (tmp_path / "demos").mkdir()
    for bad, word in (("multi_plate", "task=count"), ("multi_plate=0", "task=count"),
                      ("no_such_task=2", "no_such_task")):
        with pytest.raises(SystemExit) as exc:
            main(["--demos", str(tmp_path / "demos"), "--task-repeat", bad,
                  "--out", str(tmp_path / "out")])
        assert exc.value.code == 2
        last = capsys.readouterr().err.strip().splitlines()[-1]
        assert "--task-repeat" in last and word in last
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv", [
    ["--keep-after-release", "-1"],
    ["--keep-after-release", "4,4,4"],
    ["--stop-at", "-1"],
    ["--demos", "/nonexistent/demos"],
    ["--steps", "0"],
    ["--early-repeat", "0"],
    ["--pregrasp-repeat", "0"],
    ["--close-hold", "-1"],
    ["--grounding-weight", "-1"],
    ["--grounding-tasks", "no_such_task"],
])
def test_cli_bad_input_exits_2(argv: list[str], tmp_path, capsys) -> None:
    demos = tmp_path / "demos"
    demos.mkdir()
    with pytest.raises(SystemExit) as exc:
        main(["--demos", str(demos), "--out", str(tmp_path / "out"), *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err and "error:" in err[-1]


def test_with_image_size_resizes_the_position_grid_and_keeps_the_rest() -> None:
    import torch

    from grounder.vla.minivla import build_tiny_minivla
    from grounder.vla.minivla.modeling import with_image_size

    model, _ = build_tiny_minivla(seed=0, image_size=96)
    resized = with_image_size(model, 128)
    key = "vision_backbone.featurizer.embeddings.position_embedding.weight"
    old, new = model.state_dict(), resized.state_dict()
    assert resized.config.vision_config.image_size == 128
    assert model.config.vision_config.image_size == 96  # the original is untouched
    assert new[key].shape == (64, old[key].shape[1])
    for name, value in old.items():
        if name != key:
            assert torch.equal(new[name], value), name
    # Bicubic resizing of a constant grid is that constant: the grid is resampled, not
    # re-initialised.
    flat = model.state_dict()
    flat[key] = torch.ones_like(flat[key])
    model.load_state_dict(flat)
    torch.testing.assert_close(with_image_size(model, 128).state_dict()[key],
                               torch.ones_like(new[key]))
    out = resized(input_ids=torch.tensor([[1, 5, 6]]), pixel_values=torch.zeros(1, 3, 128, 128))
    assert out.logits.shape[1] == 1 + 64 + 2
    with pytest.raises(ValueError, match="multiple of the patch size"):
        with_image_size(model, 100)


def _recipe_train_args(version: str) -> list[str]:
    """The ``train_minivla`` flags of a shipped version's last stage: for v2
    (scripts/train_minivla.sh) the shared flags of its ``bc`` helper plus those of the final
    ``bc runs/minivla_v2`` call; for v3 (scripts/remake_minivla_v3.sh) those of the shared
    ``bc`` step (scripts/minivla_steps.sh), its ``S8`` flags and the final ``bc data/v3k``."""
    import re
    import shlex
    from pathlib import Path

    scripts = Path(__file__).resolve().parents[2] / "scripts"
    if version == "v2":
        script = (scripts / "train_minivla.sh").read_text().replace("\\\n", " ")
        shared = re.search(r'-m grounder\.recipes\.train_minivla --out "\$out"(.*?)"\$@"',
                           script).group(1)
        final = re.search(r"^bc runs/minivla_v2 (.*)$", script, re.M).group(1)
        final = final.replace('"$STOP"', "0").replace('"$POLICY"', "init")
        return shlex.split(shared) + shlex.split(final)
    steps = (scripts / "minivla_steps.sh").read_text().replace("\\\n", " ")
    shared = re.search(r'-m grounder\.recipes\.train_minivla --out "\$out"(.*?)"\$@"',
                       steps).group(1)
    script = (scripts / "remake_minivla_v3.sh").read_text().replace("\\\n", " ")
    s8 = re.search(r'^S8="(.*?)"', script, re.M | re.S).group(1)
    final = re.search(r"^bc data/v3k (.*)$", script, re.M).group(1).replace("$S8", s8)
    return shlex.split(shared) + shlex.split(final)


@pytest.mark.slow
@pytest.mark.parametrize("version", ["v2", "v3"])
def test_a_tiny_run_of_the_recipe_changes_the_weights(tmp_path, tiny_demos_and_init,
                                                      version: str) -> None:
    """A shipped version's recipe, its last stage's own flags, on a two-episode subset (real
    specs, synthetic frames), from a tiny random-init MiniVLA: the run writes a loadable
    OpenVLA-format checkpoint whose weights moved."""
    import torch

    from grounder.vla.minivla import load_minivla

    demos, init, model = tiny_demos_and_init(tmp_path, frames_per_episode=3, side=128)
    args = _recipe_train_args(version)
    n_folders = len(args[args.index("--demos") + 1].split(","))
    overrides = {"--demos": ",".join([str(demos)] * n_folders), "--init-from": str(init),
                 "--steps": "3", "--save-every": "2", "--threads": "1"}
    for i, flag in enumerate(args):
        if flag in overrides:
            args[i + 1] = overrides[flag]
    assert "--image-size" in args and args[args.index("--image-size") + 1] == "128"
    assert "--demo-repeat" in args or "--keep-after-release" in args
    assert main([*args, "--out", str(tmp_path / "out"), "--batch-size", "4", "--warmup", "1"]) == 0
    trained = load_minivla(tmp_path / "out" / "final")
    assert trained.model.config.vision_config.image_size == 128
    before = dict(model.named_parameters())
    after = dict(trained.model.named_parameters())
    # OpenVLA-style towers read the second-to-last vision block, so the tiny model's one
    # vision block gets no gradient; everything on the path to the action tokens must move.
    on_path = [n for n in before if n.startswith(("projector.", "language_model."))]
    on_path.append("vision_backbone.featurizer.embeddings.patch_embedding.weight")
    still = [n for n in on_path if torch.equal(after[n], before[n])]
    assert len(on_path) > 20 and not still, still


def test_aux_grounding_loss_trains_and_is_not_saved(tmp_path, tiny_demos_and_init) -> None:
    """``--aux-weight`` adds the grounding head's loss to the log; the saved checkpoint is
    the plain OpenVLA-format model (no head)."""
    import json

    from grounder.vla.minivla import load_minivla

    demos, init, model = tiny_demos_and_init(tmp_path, frames_per_episode=2, side=96)
    assert main(["--demos", str(demos), "--out", str(tmp_path / "out"), "--init-from", str(init),
                 "--image-size", "96", "--steps", "2", "--batch-size", "4", "--warmup", "1",
                 "--threads", "1", "--bf16", "false", "--aux-weight", "0.5"]) == 0
    log = [json.loads(line) for line in (tmp_path / "out" / "train_log.jsonl").open()]
    assert log and np.isfinite(log[0]["aux_loss"]) and log[0]["aux_loss"] > 0
    trained = load_minivla(tmp_path / "out" / "final")
    assert set(trained.model.state_dict()) == set(model.state_dict())


def test_counterfactual_questions_ask_about_every_board_with_its_slot() -> None:
    """Every board of a VL-Think scene is asked about, each question names that board as
    the target, and the answers of one frame differ (the frame alone cannot tell them)."""
    import re

    from grounder.envs import sample_spec
    from grounder.envs.language import truth_command
    from grounder.recipes.train_minivla import SLOTS, counterfactual_questions

    specs = [sample_spec("color", seed, "train", "grasped") for seed in range(6)]
    questions = counterfactual_questions(specs, np.random.default_rng(0), frozenset(), 20)
    for spec, asked in zip(specs, questions):
        assert {slot for _, slot, _ in asked} == {0, 1, 2}
        assert {src for _, _, src in asked} == {-1}  # grasped: the source is not asked
        by_slot = {SLOTS.index(b.position): b for b in spec.items if b.kind == "board"}
        for text, slot, _ in asked:  # the target phrase names the asked board, not the others
            target_phrase = re.split(r" (?:on|onto|to) the ", text, maxsplit=1)[-1].split()
            colour = by_slot[slot].colour
            assert not any(b.colour in target_phrase
                           for s, b in by_slot.items() if s != slot and b.colour != colour)
        own = next(t for t, s, _ in asked if s == SLOTS.index(spec.target.position))
        assert own and truth_command(spec, "colour")


def test_source_questions_ask_which_object_to_move_from_pick() -> None:
    """With ``sources``, a pick scene with several objects is asked about each object as
    the one to move, answered by that object's slot (the target's slot kept); without it
    the questions are the board questions alone."""
    from grounder.envs import sample_spec
    from grounder.recipes.train_minivla import SLOTS, counterfactual_questions

    specs = [sample_spec("multi_carrot", seed, "train", "pick") for seed in range(6)]
    plain = counterfactual_questions(specs, np.random.default_rng(0), frozenset(), 4)
    asked = counterfactual_questions(specs, np.random.default_rng(0), frozenset(), 4,
                                     sources=True)
    for spec, without, with_src in zip(specs, plain, asked):
        objects = [i for i in spec.items if i.kind == "object"]
        assert len(objects) > 1
        assert [q[1] for q in without] == [q[1] for q in with_src[:len(without)]]
        assert {src for _, _, src in without} == {-1}
        assert {src for _, _, src in with_src[:len(without)]} == {
            SLOTS.index(spec.source.position)}
        extra = with_src[len(without):]
        assert len(extra) == 4 * len(objects)
        assert {src for _, _, src in extra} == {SLOTS.index(o.position) for o in objects}
        assert {slot for _, slot, _ in extra} == {SLOTS.index(spec.target.position)}
        for text, _, src in extra:  # each names its object (by name or description)
            obj = next(o for o in objects if SLOTS.index(o.position) == src)
            others = [o for o in objects if o is not obj]
            assert not any(o.name in text and o.name not in obj.name for o in others), text


@pytest.mark.parametrize("tasks", ["color", "vl_think"])  # a task, or a group of them
def test_counterfactual_grounding_loss_is_logged_and_not_saved(tmp_path, tiny_demos_and_init,
                                                                tasks) -> None:
    import json

    from grounder.vla.minivla import load_minivla

    demos, init, model = tiny_demos_and_init(tmp_path, frames_per_episode=2, side=96)
    assert main(["--demos", str(demos), "--out", str(tmp_path / "out"), "--init-from", str(init),
                 "--image-size", "96", "--steps", "2", "--batch-size", "4", "--warmup", "1",
                 "--threads", "1", "--bf16", "false", "--grounding-weight", "1",
                 "--grounding-batch", "3", "--grounding-tasks", tasks]) == 0
    log = [json.loads(line) for line in (tmp_path / "out" / "train_log.jsonl").open()]
    assert log and np.isfinite(log[0]["grounding_loss"]) and log[0]["grounding_loss"] > 0
    assert 0.0 <= log[0]["grounding_acc"] <= 1.0
    trained = load_minivla(tmp_path / "out" / "final")
    assert set(trained.model.state_dict()) == set(model.state_dict())


def test_proprio_adds_a_state_input_trained_from_the_shards_states(tmp_path,
                                                                   tiny_demos_and_init) -> None:
    """``--proprio`` from a checkpoint that reads no state: the saved model reads one, its
    statistics come from the shards, its state projector and every old weight on the
    action path moved; shards without states are refused with the remedy."""
    import torch

    from grounder.vla.minivla import load_minivla

    demos, init, model = tiny_demos_and_init(tmp_path, frames_per_episode=3, side=96)
    common = ["--init-from", str(init), "--image-size", "96", "--steps", "3",
              "--batch-size", "4", "--warmup", "1", "--threads", "1", "--bf16", "false",
              "--proprio", "true", "--state-dropout", "0.5"]
    assert main(["--demos", str(demos), "--out", str(tmp_path / "out"), *common]) == 0
    trained = load_minivla(tmp_path / "out" / "final")
    assert trained.reads_states and trained.model.config.state_dim == 4
    stats = trained.norm_stats["vlg_suite"]["proprio"]
    assert 0 <= min(stats["min"]) and max(stats["max"]) <= 0.3
    before = dict(model.named_parameters())
    after = dict(trained.model.named_parameters())
    assert not torch.equal(before["language_model.lm_head.weight"],
                           after["language_model.lm_head.weight"])
    # the projector's init is seeded: a run with no learning rate keeps it, so the
    # trained run's differs from it only because the gradient reached the projector
    assert main(["--demos", str(demos), "--out", str(tmp_path / "zero"), *common,
                 "--stop-at", "1", "--lr", "0"]) == 0
    untrained = dict(load_minivla(tmp_path / "zero" / "final").model.named_parameters())
    assert not torch.equal(untrained["state_projector.fc1.weight"],
                           after["state_projector.fc1.weight"])
    bare = tmp_path / "bare"
    bare.mkdir()
    for f in demos.iterdir():
        if f.suffix == ".npz":
            with np.load(f) as d:
                np.savez(bare / f.name, **{k: d[k] for k in d.files if k != "states"})
        else:
            (bare / f.name).write_text(f.read_text())
    with pytest.raises(ValueError, match="no shard .* has robot states"):
        main(["--demos", str(bare), "--out", str(tmp_path / "bare_out"), *common])


def test_state_dropout_out_of_range_exits_2(tmp_path, capsys) -> None:
    (tmp_path / "d").mkdir()
    with pytest.raises(SystemExit) as err:
        main(["--demos", str(tmp_path / "d"), "--out", str(tmp_path / "o"),
              "--state-dropout", "1.5"])
    assert err.value.code == 2 and "--state-dropout" in capsys.readouterr().err


def test_grow_layers_trains_the_new_layers_and_saves_a_loadable_deeper_model(
        tmp_path, tiny_demos_and_init) -> None:
    """``--grow-layers`` on an ``--init-from`` checkpoint: the saved model has the extra
    decoder layers and their zero-initialised output projections moved; a negative count
    or a count without a checkpoint is one line and exit 2."""
    import torch

    from grounder.vla.minivla import load_minivla

    demos, init, model = tiny_demos_and_init(tmp_path, frames_per_episode=2, side=96)
    layers = model.config.text_config.num_hidden_layers
    common = ["--demos", str(demos), "--image-size", "96", "--steps", "2", "--batch-size", "4",
              "--warmup", "1", "--threads", "1", "--bf16", "false"]
    assert main([*common, "--out", str(tmp_path / "out"), "--init-from", str(init),
                 "--grow-layers", "1"]) == 0
    trained = load_minivla(tmp_path / "out" / "final").model
    assert trained.config.text_config.num_hidden_layers == layers + 1
    o_proj = trained.language_model.model.layers[layers].self_attn.o_proj.weight
    assert o_proj.abs().sum() > 0  # zero at init, moved by training
    assert torch.isfinite(o_proj).all()
    for bad in (["--init-from", str(init), "--grow-layers", "-1"], ["--grow-layers", "1"]):
        with pytest.raises(SystemExit) as exc:
            main([*common, "--out", str(tmp_path / "bad"), *bad])
        assert exc.value.code == 2
    assert not (tmp_path / "bad").exists()


def test_freeze_init_trains_only_the_grown_layers(tmp_path, tiny_demos_and_init) -> None:
    """``--freeze-init`` with ``--grow-layers``: every weight the checkpoint had is
    bit-for-bit unchanged and the new layer moved; with nothing added it is one line and
    exit 2."""
    import json

    import torch

    from grounder.vla.minivla import load_minivla

    demos, init, model = tiny_demos_and_init(tmp_path, frames_per_episode=2, side=96)
    common = ["--demos", str(demos), "--image-size", "96", "--steps", "3", "--batch-size", "4",
              "--warmup", "1", "--threads", "1", "--bf16", "false", "--init-from", str(init)]
    assert main([*common, "--out", str(tmp_path / "out"), "--grow-layers", "1",
                 "--freeze-init", "true"]) == 0
    before = load_minivla(init).model.state_dict()
    after = load_minivla(tmp_path / "out" / "final").model.state_dict()
    assert set(before) < set(after)
    assert all(torch.equal(before[k], after[k]) for k in before)
    grown = [k for k in after if k not in before]
    assert grown and all(k.startswith("language_model.model.layers.") for k in grown)
    assert any(after[k].abs().sum() > 0 for k in grown if k.endswith("o_proj.weight"))
    saved = json.loads((tmp_path / "out" / "final" / "train_config.json").read_text())
    assert saved["trained_params"] == sum(after[k].numel() for k in grown)
    with pytest.raises(SystemExit) as exc:
        main([*common, "--out", str(tmp_path / "bad"), "--freeze-init", "true"])
    assert exc.value.code == 2
    assert not (tmp_path / "bad").exists()
