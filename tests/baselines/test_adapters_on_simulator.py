"""Both language-space adapters on the real simulator, the tiny random-init grounder as
reflection LM: a command and its measured success come back within the episode budget."""

from __future__ import annotations

import importlib

import pytest
from baseline_fakes import color_key

from grounder.baselines.common import EpisodeBudget, EpisodeScorer

BUDGETS = {"gepa": 5, "textgrad": 6}  # textgrad's loop pays a validation per proposal


@pytest.mark.slow
@pytest.mark.parametrize("method", sorted(BUDGETS))
def test_adapter_on_the_simulator_with_the_tiny_grounder(method, tmp_path):
    import torch

    torch.set_num_threads(1)
    from grounder.baselines.lm import make_reflection_lm
    from grounder.rollout import RolloutConfig, RolloutEngine
    from grounder.vla.base import make_vla

    optimize_key = importlib.import_module(f"grounder.baselines.{method}_adapter").optimize_key
    data = color_key(episodes=2, val=1)
    lm = make_reflection_lm("tiny", max_new_tokens=24)
    vla = make_vla("minivla", tiny=True)
    budget = EpisodeBudget(BUDGETS[method])
    with RolloutEngine(vla, RolloutConfig(workers=1, backend="inline", max_steps=5)) as eng:
        scorer = EpisodeScorer(eng.run, budget, key=data.key, val=data.val,
                               counter=lambda: eng.stats.misses)
        res = optimize_key(data, scorer, lm, minibatch=1, log_dir=tmp_path)
        requested = eng.stats.requested
    assert isinstance(res.text, str) and res.text
    assert 0.0 <= res.success <= 1.0 and 0.0 <= res.seed_success <= 1.0
    assert res.episodes_used == requested == budget.used <= BUDGETS[method]
    assert res.proposals >= 1 and res.iterations >= 1
    assert res.garbage_total + res.accepted + res.rejected == res.proposals
    if method == "textgrad":
        assert res.extra["lm_calls"] == 2 * res.proposals  # backward + step per iteration
