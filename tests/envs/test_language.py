"""Training instructions: grounded words only, and position-free ones on request."""

from __future__ import annotations

import numpy as np

from grounder.envs import sample_spec
from grounder.envs.language import names_position, target_phrases, training_instruction


def test_names_position_reads_whole_words() -> None:
    assert names_position("the blue board on the middle")
    assert names_position("the left board")
    assert not names_position("the blue leftover board")
    assert not names_position("the blue arrow")


def test_position_free_instructions_drop_position_words_where_the_scene_allows() -> None:
    rng = np.random.default_rng(0)
    spec = next(s for s in (sample_spec("color", i, "train", "grasped") for i in range(50))
                if any(not names_position(p) for p in target_phrases(s)))
    free = {training_instruction(spec, rng, position_free=True) for _ in range(40)}
    assert not any(names_position(c) for c in free)
    assert all(spec.target.colour in c for c in free)
    mixed = {training_instruction(spec, rng) for _ in range(40)}
    assert any(names_position(c) for c in mixed)


def test_position_free_falls_back_when_only_position_identifies_the_target() -> None:
    rng = np.random.default_rng(0)
    spec = next((s for s in (sample_spec("shape", i, "train", "grasped") for i in range(200))
                 if all(names_position(p) for p in target_phrases(s))), None)
    assert spec is not None, "some shape scenes share the target's colour"
    assert names_position(training_instruction(spec, rng, position_free=True))
