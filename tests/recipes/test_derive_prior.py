"""The failure-derived prior's recipe: rules from failures, instruction features, bad input."""

from __future__ import annotations

import pytest

from grounder.recipes.derive_prior import derive_rules, instruction_features


def test_derive_rules():
    rows = ([{"failure": "wrong_target", "abstract_symbol": True, "rare_object": False,
              "similar_items": False}] * 8
            + [{"failure": None, "abstract_symbol": False, "rare_object": False,
                "similar_items": False}] * 8)
    rules, evidence = derive_rules(rows)
    feats = [r["feature"] for r in rules]
    assert "abstract_symbol" in feats and "rare_object" not in feats
    assert "colour" in rules[0]["rule"] and rules[0]["dominant_failure"] == "wrong_target"
    assert evidence[0]["failure_rate"] == 1.0 and evidence[0]["failure_rate_without"] == 0.0


def test_instruction_features():
    from grounder.envs import sample_spec

    assert instruction_features(sample_spec("traffic", 1))["abstract_symbol"]
    assert not instruction_features(sample_spec("color", 1))["abstract_symbol"]
    assert instruction_features(sample_spec("pepper", 1))["rare_object"]


@pytest.mark.parametrize(("args", "needle"), [
    (["--tasks", "nope"], "unknown task 'nope'"),
    (["--checkpoint", "/no/ckpt"], "no VLA checkpoint at /no/ckpt"),
    (["--episodes", "0"], "--episodes must be >= 1"),
])
def test_derive_prior_bad_input(args, needle, tmp_path):
    import subprocess
    import sys

    out = tmp_path / "rules.json"
    proc = subprocess.run([sys.executable, "-m", "grounder.recipes.derive_prior", *args,
                           "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and needle in proc.stderr.strip().splitlines()[-1]
    assert "Traceback" not in proc.stderr and not out.exists()
