"""The shared dataclass -> argparse builder: types, optionals, every bool spelling, errors."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from grounder.cli import dataclass_parser


@dataclass
class _Config:
    steps: int = 3
    lr: float = 0.5
    name: str = "x"
    cap: int | None = None
    resume: bool = True


def test_fields_become_typed_options():
    a = dataclass_parser(_Config, "prog").parse_args(["--steps", "7", "--lr", "1e-3",
                                                      "--cap", "4"])
    assert (a.steps, a.lr, a.name, a.cap, a.resume) == (7, 1e-3, "x", 4, True)
    assert dataclass_parser(_Config, "prog").parse_args([]).cap is None


@pytest.mark.parametrize("args, value", [(["--resume"], True), (["--resume", "false"], False),
                                         (["--no-resume"], False), (["--resume", "yes"], True)])
def test_bool_spellings(args, value):
    assert dataclass_parser(_Config, "prog").parse_args(args).resume is value


@pytest.mark.parametrize("args", [["--steps", "many"], ["--resume", "maybe"], ["--nope", "1"]])
def test_bad_values_exit_2_with_one_line(args, capsys):
    with pytest.raises(SystemExit) as err:
        dataclass_parser(_Config, "prog").parse_args(args)
    assert err.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-1].startswith("prog: error:")
