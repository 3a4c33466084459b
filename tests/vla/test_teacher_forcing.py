"""grounder.vla.teacher_forcing: the NAME=PATH lists comparisons take, the demo shard reader."""

from __future__ import annotations

import numpy as np
import pytest

from grounder.vla.teacher_forcing import named_checkpoints


def test_named_checkpoints_keep_order_and_read_default_as_the_shipped_weights():
    assert named_checkpoints("old=/tmp/old,shipped=default") == [("old", "/tmp/old"),
                                                                 ("shipped", None)]


def test_an_entry_without_a_name_is_a_value_error():
    with pytest.raises(ValueError, match="NAME=PATH"):
        named_checkpoints("old=/tmp/old,/tmp/new")


def test_parse_comparison_turns_bad_input_into_one_line_exit_2(tmp_path, capsys):
    from dataclasses import dataclass

    from grounder.args import arg, with_default
    from grounder.vla.teacher_forcing import ComparisonArgs, parse_comparison

    @dataclass
    class Config(ComparisonArgs):
        demos: str = with_default(ComparisonArgs, "demos", str(tmp_path / "none"))
        steps: int = arg(4, "first frames of each episode")

    for argv, needle in (([], "no demonstration shards"),
                         (["--demos", str(tmp_path), "--checkpoints", "just-a-path"],
                          "NAME=PATH"),
                         (["--no-such-flag", "1"], "unrecognized arguments: --no-such-flag")):
        with pytest.raises(SystemExit) as err:
            parse_comparison(Config, [*argv, "--out", str(tmp_path / "out")], "cmp")
        lines = capsys.readouterr().err.strip().splitlines()
        assert err.value.code == 2 and len(lines) == 1
        assert lines[0].startswith("cmp: error: ") and needle in lines[0], lines
    assert not (tmp_path / "out").exists()


def test_load_demos_concatenates_folders_with_global_episode_ids(tmp_path) -> None:
    import json

    from grounder.envs import sample_spec
    from grounder.vla.teacher_forcing import load_demos

    for k, folder in enumerate(("a", "b")):
        d = tmp_path / folder
        d.mkdir()
        np.savez(d / "color_grasped.npz", frames=np.full((3, 4, 4, 3), k, np.uint8),
                 actions=np.zeros((3, 7), np.float32), episode=np.array([0, 0, 1]),
                 step=np.array([0, 1, 0]))
        specs = [sample_spec("color", s, "train", "grasped") for s in (2 * k, 2 * k + 1)]
        (d / "color_grasped.jsonl").write_text(
            "".join(json.dumps(s.to_dict()) + "\n" for s in specs))
    data, specs = load_demos(f"{tmp_path / 'a'},{tmp_path / 'b'}")
    np.testing.assert_array_equal(data["episode"], [0, 0, 1, 2, 2, 3])
    np.testing.assert_array_equal(data["frames"][:, 0, 0, 0], [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(data["folder"], [0, 0, 0, 1, 1, 1])
    assert [s.seed for s in specs] == [0, 1, 2, 3]
