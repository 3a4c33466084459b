"""grounder.vla.teacher_forcing.named_checkpoints: the NAME=PATH lists comparisons take."""

from __future__ import annotations

import pytest

from grounder.vla.teacher_forcing import named_checkpoints


def test_named_checkpoints_keep_order_and_read_default_as_the_shipped_weights():
    assert named_checkpoints("old=/tmp/old,shipped=default") == [("old", "/tmp/old"),
                                                                 ("shipped", None)]


def test_an_entry_without_a_name_is_a_value_error():
    with pytest.raises(ValueError, match="NAME=PATH"):
        named_checkpoints("old=/tmp/old,/tmp/new")


def test_parse_comparison_turns_missing_demos_into_one_usage_error(tmp_path, capsys):
    from grounder.vla.teacher_forcing import comparison_parser, parse_comparison

    p = comparison_parser("x", demos=str(tmp_path / "none"))
    with pytest.raises(SystemExit) as err:
        parse_comparison(p, [])
    assert err.value.code == 2 and "error:" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse_comparison(p, ["--checkpoints", "just-a-path"])
