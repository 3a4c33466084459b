"""Clustering separates rewrites built along two grounding dimensions."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from sklearn.metrics import adjusted_rand_score

from diagnostics.cluster import RewriteClusterer, describe_clusters, make_embedder, wilson
from diagnostics.dimensions import DimensionTagger


def two_dimension_set(n: int = 40, seed: int = 0):
    """Colour-only vs position-only commands, each with its scene (the source object named
    in it); objects, verbs and nouns vary freely so the words the commands share are not
    what separates them."""
    rng = np.random.default_rng(seed)
    objects = ["carrot", "eggplant", "banana", "lemon", "cube", "sponge"]
    verbs = ["put", "place", "move", "set"]
    nouns = ["board", "sign", "plate", "icon", "bowl"]
    colours = ["red", "green", "blue", "yellow", "purple", "pink", "brown", "white"]
    where = ["on the left", "on the right", "in the middle", "in the center"]
    commands, truth, scenes = [], [], []
    for i in range(n):
        o, v, noun = (str(rng.choice(objects)), rng.choice(verbs), rng.choice(nouns))
        scenes.append(_scene(o))
        if i % 2 == 0:
            commands.append(f"{v} the {o} on the {rng.choice(colours)} {noun}")
        else:
            commands.append(f"{v} the {o} on the {noun} {rng.choice(where)}")
        truth.append(i % 2)
    return commands, truth, scenes


def _scene(source: str) -> dict:
    item = {"kind": "object", "name": source, "colour": "", "shape": ""}
    target = {"kind": "plate", "name": "towel", "colour": "", "shape": ""}
    return {"task": "multi_plate", "source": {**item, "role": "source"},
            "target": {**target, "role": "target"}, "items": []}


@pytest.fixture(scope="module")
def tagged():
    commands, truth, scenes = two_dimension_set()
    return commands, truth, DimensionTagger(count_tokens="approx").fit_transform(commands,
                                                                                 scenes)


@pytest.mark.parametrize("embedder", ["tfidf", "minilm"])
def test_two_dimensions_are_separated(tagged, embedder):
    import torch

    torch.set_num_threads(1)
    commands, truth, tags = tagged
    cl = RewriteClusterer(2, embedder, seed=0).fit(commands, tags)
    assert cl.embedder_ == embedder and cl.embedder_note_ == ""
    assert adjusted_rand_score(truth, cl.labels_) >= 0.9
    # 'auto' finds the two groups by silhouette.
    auto = RewriteClusterer("auto", embedder, seed=0, k_range=(2, 5)).fit(commands, tags)
    assert auto.n_clusters_ == 2 and adjusted_rand_score(truth, auto.labels_) >= 0.9


def test_delexicalised_embeddings_alone_separate_them(tagged):
    commands, truth, tags = tagged
    cl = RewriteClusterer(2, "tfidf", tag_weight=0.0, seed=0).fit(commands, tags)
    assert adjusted_rand_score(truth, cl.labels_) >= 0.8
    # Raw words do not: the commands share most of them.
    raw = RewriteClusterer(2, "tfidf", tag_weight=0.0, delexicalise=False, seed=0).fit(
        commands, tags)
    assert adjusted_rand_score(truth, raw.labels_) < adjusted_rand_score(truth, cl.labels_)


def test_seeded_and_labelled_by_size(tagged):
    commands, _, tags = tagged
    a = RewriteClusterer(3, "tfidf", seed=5).fit(commands, tags).labels_
    b = RewriteClusterer(3, "tfidf", seed=5).fit(commands, tags).labels_
    assert (a == b).all()
    sizes = np.bincount(a)
    assert (np.diff(sizes) <= 0).all()


def test_minilm_failure_falls_back_to_tfidf(tagged, tmp_path):
    commands, truth, tags = tagged
    emb, note = make_embedder("minilm", model_path=str(tmp_path / "missing"))
    assert emb.name == "tfidf" and "MiniLM embedder unavailable" in note
    cl = RewriteClusterer(2, "minilm", model_path=str(tmp_path / "missing")).fit(commands, tags)
    assert cl.embedder_ == "tfidf" and "using TF-IDF" in cl.embedder_note_
    assert adjusted_rand_score(truth, cl.labels_) >= 0.9
    with pytest.raises(ValueError, match="unknown embedder"):
        make_embedder("word2vec")


def test_k_is_capped_by_distinct_commands():
    tags = DimensionTagger(count_tokens=None).fit_transform(["go left", "go left", "go right"])
    cl = RewriteClusterer(5, "tfidf").fit(["go left", "go left", "go right"], tags)
    assert cl.n_clusters_ == 1 or cl.n_clusters_ == 2
    assert len(set(cl.labels_)) == cl.n_clusters_


def test_cluster_descriptions(tagged):
    commands, truth, tags = tagged
    cl = RewriteClusterer(2, "tfidf", seed=0).fit(commands, tags)
    # Colour commands succeed on both rollouts, position commands on none of two.
    table = tags.assign(command=commands, task="color", reward=0.0, rollouts=2,
                        successes=[2 if t == 0 else 0 for t in truth])
    desc = describe_clusters(table, cl.labels_, cl.centrality_)
    assert list(desc.columns[:6]) == ["cluster", "size", "commands", "rollouts", "success",
                                      "success_lo"]
    colour = desc[desc["dominant"].str.contains("colour")].iloc[0]
    position = desc[desc["dominant"].str.contains("abs. position")].iloc[0]
    assert colour["success"] == 1.0 and position["success"] == 0.0
    assert colour["share_colour"] == 1.0 and position["share_position_absolute"] == 1.0
    assert "abs. position" not in colour["dominant"]
    assert len(colour["examples"].split(" | ")) == 3
    assert 0 < colour["success_lo"] < 1 == colour["success_hi"]


def test_wilson_interval():
    lo, hi = wilson(5, 10)
    assert lo < 0.5 < hi and wilson(0, 0) != wilson(0, 0)  # nan for no data
    assert pd.notna(wilson(0, 4)[1])
