"""Phrasing splits: suite / train / heldout instructions of the same episode."""

from __future__ import annotations

import itertools
import re

import pytest

from grounder.envs import TASKS, VL_THINK, icons, objects, sample_spec, task_info
from grounder.envs.language import TEMPLATES as VLA_TRAINING_TEMPLATES
from grounder.envs.language import names_position
from grounder.envs.phrasing import (
    EVAL_PHRASINGS,
    INSTRUCTION_TEMPLATES,
    PHRASINGS,
    SPLIT_PHRASINGS,
    SYNONYMS,
    TARGET_NOUNS,
    TRAIN_PHRASINGS,
    UnknownPhrasingError,
    check_phrasing,
    names,
    phrase,
    phrase_spec,
    resolve,
    skeleton,
    suite_nouns,
    suite_templates,
    terms,
    vocabulary_of,
)

VOCABULARIES = (*VL_THINK, "object", "receptacle")
SEEDS = range(40)


def _spec(task: str, seed: int, split: str = "test"):
    return sample_spec(task, seed, split, task_info(task).default_start)


def _contains(longer: str, shorter: str) -> bool:
    return re.search(r"(?<![\w-])" + re.escape(shorter) + r"(?![\w-])", longer) is not None


@pytest.mark.parametrize("task", TASKS)
def test_same_episode_same_phrasing_gives_the_same_instruction(task):
    for p in PHRASINGS:
        assert phrase(_spec(task, 3), p) == phrase(_spec(task, 3), p)
    heldout = {phrase(_spec(task, s), "heldout").instruction for s in SEEDS}
    assert len(heldout) > 5  # the seed draws the wording


@pytest.mark.parametrize("task", TASKS)
def test_suite_is_the_benchmark_instruction_and_the_scene_never_changes(task):
    for split in ("train", "test"):
        spec = _spec(task, 5, split)
        assert phrase_spec(spec, "suite") is spec
        assert phrase(spec, "suite").instruction == spec.instruction
        for p in SPLIT_PHRASINGS:
            other = phrase_spec(spec, p)
            assert other.instruction == phrase(spec, p).instruction != spec.instruction
            assert {**other.to_dict(), "instruction": ""} == {**spec.to_dict(),
                                                               "instruction": ""}


def test_templates_of_the_splits_are_disjoint_and_heldout_is_not_the_vlas():
    suite = set(suite_templates())
    heldout = {skeleton(t) for t in INSTRUCTION_TEMPLATES["heldout"]}
    vla = {skeleton(t) for t in VLA_TRAINING_TEMPLATES}
    assert len(heldout) == len(INSTRUCTION_TEMPLATES["heldout"])
    for p in TRAIN_PHRASINGS:
        train = {skeleton(t) for t in INSTRUCTION_TEMPLATES[p]}
        assert len(train) == len(INSTRUCTION_TEMPLATES[p]), p
        assert not suite & train and not suite & heldout and not train & heldout, p
        assert not (train | heldout) & vla, p
        for t in (*train, *heldout):
            assert set(re.findall(r"\{(\w+)\}", t)) == {"object", "target"}, t


def test_train_wide_widens_train_and_keeps_it():
    assert set(INSTRUCTION_TEMPLATES["train"]) < set(INSTRUCTION_TEMPLATES["train_wide"])
    assert INSTRUCTION_TEMPLATES["train_wide"][:12] == INSTRUCTION_TEMPLATES["train"]
    assert len(INSTRUCTION_TEMPLATES["train_wide"]) >= 2 * len(INSTRUCTION_TEMPLATES["train"])
    for task in VL_THINK:
        wide, narrow = TARGET_NOUNS["train_wide"][task], TARGET_NOUNS["train"][task]
        assert wide[:len(narrow)] == narrow and len(wide) >= 5, task
    more = 0
    for v in VOCABULARIES:
        for name, ts in SYNONYMS["train"][v].items():
            wide = SYNONYMS["train_wide"][v][name]
            assert wide[:len(ts)] == ts
            more += len(wide) > len(ts)
    assert more >= 40
    # train draws stay what they were (the shipped grounders trained on them)
    spec = _spec("public_info", 7, "train")
    assert phrase(spec, "train").phrasing == "train"
    assert phrase(spec, "train").template in INSTRUCTION_TEMPLATES["train"]


def test_target_nouns_of_the_splits_are_disjoint():
    # "{c}" alone (a receptacle's name, the Color task's colour) is told apart by its terms
    by_split = {
        "suite": {skeleton(n) for t in TASKS for n in suite_nouns(t)},
        **{p: {skeleton(n) for ns in TARGET_NOUNS[p].values() for n in ns}
           for p in SPLIT_PHRASINGS}}
    for a, b in itertools.combinations(by_split, 2):
        if {a, b} == set(TRAIN_PHRASINGS):
            continue  # train_wide holds train
        shared = by_split[a] & by_split[b] - {"{c}"}
        assert not shared, (a, b, shared)


def test_synonyms_of_the_splits_are_disjoint_and_do_not_contain_each_other():
    suite = {n for v in VOCABULARIES for n in names(v)}
    split_terms = {p: {t for v in VOCABULARIES for ts in SYNONYMS[p][v].values() for t in ts}
                   for p in SPLIT_PHRASINGS}
    heldout = split_terms["heldout"]
    assert not heldout & suite
    for p in TRAIN_PHRASINGS:
        train = split_terms[p]
        assert not train & heldout and not train & suite, p
        for h, t in itertools.product(heldout, train):  # no train word inside a heldout one
            assert not _contains(h, t) and not _contains(t, h), (h, t)


@pytest.mark.parametrize("vocabulary", VOCABULARIES)
def test_every_name_is_covered_and_every_term_means_its_own_name_only(vocabulary):
    own = set(names(vocabulary))
    for p in SPLIT_PHRASINGS:
        assert set(SYNONYMS[p][vocabulary]) == own, (p, vocabulary)
        assert sum(bool(ts) for ts in SYNONYMS[p][vocabulary].values()) >= len(own) // 2
    for name in own:
        for p in PHRASINGS:
            for term in terms(p, vocabulary, name):
                assert resolve(f"the {term}", vocabulary) == {name}, (p, term)


def test_vocabularies_are_the_suites():
    for task in VL_THINK:
        assert names(task) == tuple(c.name for c in icons.VOCABULARY[task])
        assert task in TARGET_NOUNS["train"] and task in TARGET_NOUNS["heldout"]
    assert {o.name for o in objects.objects_for_split("test")} <= set(names("object"))
    assert set(names("receptacle")) == {p.name for p in objects.PLATES}


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("phrasing", SPLIT_PHRASINGS)
def test_the_phrasing_still_names_the_episodes_target_and_object(task, phrasing):
    for split, seed in itertools.product(("train", "test"), SEEDS):
        spec = _spec(task, seed, split)
        got = phrase(spec, phrasing)
        assert got.template in INSTRUCTION_TEMPLATES[phrasing]
        assert got.object_phrase in got.instruction and got.target_phrase in got.instruction
        assert resolve(got.target_phrase, vocabulary_of(task)) == {spec.target.name}, got
        assert resolve(got.object_phrase, "object") == {spec.source.name}, got
        assert got.target_term in terms(phrasing, vocabulary_of(task), spec.target.name)
        # no position word: the wording never points at a board by its place
        assert not names_position(got.instruction), got.instruction
        if task in VL_THINK:
            assert got.object_phrase == "the carrot"


@pytest.mark.parametrize("task", TASKS)
def test_heldout_uses_a_synonym_wherever_the_target_has_one(task):
    vocab = vocabulary_of(task)
    for seed in SEEDS:
        spec = _spec(task, seed)
        got = phrase(spec, "heldout")
        if SYNONYMS["heldout"][vocab][spec.target.name]:
            assert got.target_term != spec.target.name
            assert got.target_term in SYNONYMS["heldout"][vocab][spec.target.name]


def test_the_issues_example_and_resolve_prefers_the_longer_mention():
    assert "wireless" in terms("heldout", "public_info", "wifi")
    assert "could you set {object} down onto {target}" in INSTRUCTION_TEMPLATES["heldout"]
    assert resolve("the do not wash icon", "laundry") == {"do not wash"}
    assert resolve("the partly cloudy icon", "weather") == {"partly cloudy"}
    assert resolve("the blue plate", "receptacle") == {"blue plate"}


def test_unknown_phrasing_is_one_line():
    assert EVAL_PHRASINGS == ("suite", "heldout") and check_phrasing("heldout") == "heldout"
    with pytest.raises(UnknownPhrasingError) as err:
        phrase(_spec("color", 0), "foo")
    assert "\n" not in str(err.value) and "unknown phrasing 'foo'" in str(err.value)
    with pytest.raises(UnknownPhrasingError):
        check_phrasing("train", EVAL_PHRASINGS)
