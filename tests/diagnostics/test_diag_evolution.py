"""Prompt evolution: a known trend in a synthetic log is detected, a stationary one is not."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from diagnostics.dimensions import DimensionTagger, tag_frame
from diagnostics.evolution import PromptEvolution, step_bins
from diagnostics.logs import candidates, finish_frame, normalise_record
from diagnostics.synthetic import make_records


def _table(**kwargs):
    frame = finish_frame([normalise_record(r) for r in make_records(**kwargs)])
    table = candidates(frame)
    return table.join(tag_frame(table, tagger=DimensionTagger(count_tokens="approx").fit()))


@pytest.fixture(scope="module")
def trending():
    return PromptEvolution().fit(_table(steps=12, groups_per_step=5, group_size=4, seed=0))


def test_length_decreasing_with_step_is_detected(trending):
    assert trending.trend("words") == "decreasing"
    assert trending.trend("tokens") == "decreasing"
    row = trending.trends_.set_index("metric").loc["words"]
    assert row["rho"] < 0 and row["p"] < 0.05 and row["slope"] < 0 and row["last"] < row["first"]
    # The grounded styles take over: position cues and success rise.
    assert trending.trend("position_absolute") == "increasing"
    assert trending.trend("success") == "increasing"


def test_per_step_tables(trending):
    t = trending.table_
    assert t["step"].tolist() == list(range(12)) and (t["candidates"] == 20).all()
    assert {"words", "tokens", "colour", "success", "baseline_success"} <= set(t.columns)
    assert t["words"].iloc[:3].mean() > t["words"].iloc[-3:].mean()
    tasks = trending.tasks_
    assert set(tasks["role"]) == {"candidate", "baseline"}
    assert tasks["success"].between(0, 1).all()
    assert (tasks.groupby(["step", "task", "role"]).size() == 1).all()


def test_stationary_log_has_no_length_trend():
    evo = PromptEvolution().fit(_table(steps=12, groups_per_step=5, group_size=4, seed=0,
                                       trend=False))
    assert evo.trend("words") == "flat"
    with pytest.raises(KeyError, match="unknown metric"):
        evo.trend("nope")


def test_a_hand_made_trend():
    # Length 10, 9, ..., 1 over ten steps (two candidates each), success constant.
    rows = [{"step": s, "role": "candidate", "task": "t", "command": "x " * (10 - s),
             "is_rewrite": True, "success": 0.5, "rollouts": 2, "reward": 0.5,
             "words": 10 - s, "tokens": 10 - s,
             **{d: False for d in ("colour", "shape", "size", "material", "position_absolute",
                                   "position_relative", "visual_description",
                                   "object_name_kept", "object_name_replaced",
                                   "target_name_kept", "target_name_replaced",
                                   "distractor_named")}}
            for s in range(10) for _ in range(2)]
    evo = PromptEvolution().fit(pd.DataFrame(rows))
    assert evo.trend("words") == "decreasing" and evo.trend("success") == "flat"
    assert np.isclose(evo.trends_.set_index("metric").loc["words", "slope"], -1.0)


def test_step_bins():
    assert step_bins([0, 1, 2], max_points=5).tolist() == [0, 1, 2]
    b = step_bins(np.arange(100), max_points=10)
    assert len(set(b)) == 10 and b[0] == 0 and b[9] == 0 and b[10] == 10 and b[-1] == 90
