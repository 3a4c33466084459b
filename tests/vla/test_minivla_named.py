"""grounder.vla.minivla.named_checkpoints: the NAME=PATH lists comparisons take."""

from __future__ import annotations

import pytest

from grounder.vla.minivla import named_checkpoints


def test_named_checkpoints_keep_order_and_read_default_as_the_shipped_weights():
    assert named_checkpoints("old=/tmp/old,shipped=default") == [("old", "/tmp/old"),
                                                                 ("shipped", None)]


def test_an_entry_without_a_name_is_a_value_error():
    with pytest.raises(ValueError, match="NAME=PATH"):
        named_checkpoints("old=/tmp/old,/tmp/new")
