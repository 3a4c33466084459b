"""The ``<answer>`` contract: parse, validate, fall back — never crash, always count."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grounder.policy.contract import (
    FALLBACK_KINDS,
    FallbackCounter,
    is_well_formed,
    limit_length,
    parse_completion,
    token_limit,
)

INSTR = "put carrot on stop sign"


@pytest.mark.parametrize(("text", "command", "fallback"), [
    ("<think>it is red</think>\n\n<answer>put carrot on the red board</answer>",
     "put carrot on the red board", None),
    ("<answer>a</answer> noise <answer>put carrot left</answer>", "put carrot left", None),
    ("<answer>outer <answer>inner board</answer>", "inner board", None),
    ("<answer>put carrot on the left board", "put carrot on the left board",
     "unclosed_answer"),
    ("<think>hmm</think> put carrot on the blue board", "put carrot on the blue board",
     "after_think"),
    ("put carrot on the blue board", "put carrot on the blue board", "tail"),
    ("", INSTR, "instruction"),
    ("<answer></answer>", INSTR, "instruction"),
    ("<answer>  !!! ... </answer>", INSTR, "instruction"),
    ("<|im_end|><|endoftext|>", INSTR, "instruction"),
    ("<ANSWER>Put Carrot Right</ANSWER>", "Put Carrot Right", None),
])
def test_parse_cases(text, command, fallback):
    parsed = parse_completion(text, INSTR)
    assert (parsed.command, parsed.fallback) == (command, fallback)


def test_tail_lengths_train_vs_eval():
    text = "x" * 1000 + " " + "word " * 100
    ev = parse_completion(text, INSTR, mode="eval")
    tr = parse_completion(text, INSTR, mode="train")
    assert ev.fallback == tr.fallback == "tail"
    assert len(ev.command) <= 150 and len(tr.command) <= 200 and len(tr.command) > 150


def test_pi0_length_limit_truncates_and_counts():
    long = "<answer>" + " ".join(f"w{i}" for i in range(100)) + "</answer>"
    parsed = parse_completion(long, INSTR, max_tokens=token_limit("pi0"))
    assert token_limit("pi0") == 48 and parsed.truncated and parsed.fallback is None
    assert len(parsed.command.split()) == 48
    counter = FallbackCounter()
    counter.add(parsed)
    assert counter.counts["truncated"] == 1 and counter.fallbacks == 0
    cut, was = limit_length("a b c d", 2, count=lambda s: len(s.split()))
    assert (cut, was) == ("a b", True)


def test_well_formed_format_reward():
    assert is_well_formed("<think>x</think>\n\n<answer>go</answer>", thinking=True)
    assert not is_well_formed("<answer>go</answer>", thinking=True)
    assert is_well_formed("<answer>go</answer>", thinking=False)
    assert not is_well_formed("<answer>a<answer>b</answer>", thinking=False)


_pieces = st.sampled_from(["<answer>", "</answer>", "<think>", "</think>", "<|im_end|>",
                           "<answer", "answer>", "\n", "  ", "put carrot", "é", "🥕",
                           "\x00", "\u202e", "Ⅻ", "<", ">", "/"])
completions = st.one_of(
    st.text(max_size=300),
    st.lists(st.one_of(_pieces, st.text(max_size=20)), max_size=40).map("".join),
    st.integers(0, 20_000).map(lambda n: "<think>" + "a " * n + "</think>"),
    st.just(""), st.none(),
)


@settings(max_examples=400, deadline=None)
@given(completions, st.sampled_from(["eval", "train"]), st.sampled_from([None, 48, 5]))
def test_fuzz_never_crashes_and_always_counts(text, mode, max_tokens):
    counter = FallbackCounter()
    parsed = counter.add(parse_completion(text, INSTR, mode=mode, max_tokens=max_tokens))
    assert isinstance(parsed.command, str) and parsed.command.strip()
    assert any(ch.isalpha() for ch in parsed.command)
    assert "<answer>" not in parsed.command.lower() and "</think>" not in parsed.command
    assert "\n" not in parsed.command and len(parsed.command) <= 400
    assert parsed.fallback in (None, *FALLBACK_KINDS)
    assert counter.counts["total"] == 1
    assert counter.fallbacks == (parsed.fallback is not None)


def test_huge_completion_is_fast():
    import time

    text = "<think>" + "<answer>" * 50_000 + "x" * 500_000
    t0 = time.perf_counter()
    parsed = parse_completion(text, INSTR)
    assert time.perf_counter() - t0 < 2.0
    assert parsed.command


def test_counter_summary():
    c = FallbackCounter()
    for text in ["", "<answer>go left</answer>", "plain text"]:
        c.add(parse_completion(text, INSTR))
    assert c.summary() == "fallbacks 2/3 (tail 1, instruction 1)"
