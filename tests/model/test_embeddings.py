"""Word vectors for object names: multi-word names, case, stop words, out-of-vocabulary words
reported clearly (never a silent zero vector), other embedding files, and the real GloVe vectors."""

from __future__ import annotations

import numpy as np
import pytest
from gensim.models import KeyedVectors

from model.embeddings import DEFAULT_SOURCE, OutOfVocabularyError, embed_names, load_keyed_vectors, phrase_vector, tokenize

WORDS = {"coffee": [1.0, 0.0, 0.0], "mug": [0.0, 1.0, 0.0], "cup": [0.0, 0.0, 1.0], "tea": [2.0, 2.0, 2.0], "Apple": [3.0, 0.0, 3.0]}


@pytest.fixture
def kv() -> KeyedVectors:
    vectors = KeyedVectors(3)
    vectors.add_vectors(list(WORDS), np.array(list(WORDS.values()), dtype=np.float32))
    return vectors


def test_multi_word_name_is_the_mean_of_its_words(kv):
    np.testing.assert_allclose(phrase_vector(kv, "coffee mug"), [0.5, 0.5, 0.0])
    np.testing.assert_allclose(phrase_vector(kv, "Coffee-Mug"), [0.5, 0.5, 0.0])  # case and hyphens
    np.testing.assert_allclose(phrase_vector(kv, "cup of tea"), [1.0, 1.0, 1.5])  # "of" dropped
    np.testing.assert_allclose(phrase_vector(kv, "Apple"), [3.0, 0.0, 3.0])  # exact case first ...
    np.testing.assert_allclose(phrase_vector(kv, "MUG"), [0.0, 1.0, 0.0])  # ... then lower case
    assert tokenize("mug (large), 2") == ["mug", "large", "2"]


def test_out_of_vocabulary_word_is_reported_never_zero(kv):
    with pytest.raises(OutOfVocabularyError) as err:
        phrase_vector(kv, "coffee flibbertigibbet", source="tiny.kv", object_ref="dining/thing")
    message = str(err.value)
    assert "'flibbertigibbet'" in message and "'coffee flibbertigibbet'" in message
    assert "dining/thing" in message and "tiny.kv" in message
    assert err.value.word == "flibbertigibbet" and err.value.object_ref == "dining/thing"
    with pytest.raises(OutOfVocabularyError):
        phrase_vector(kv, "  --  ")  # no word at all


def test_any_word2vec_or_glove_text_file(tmp_path):
    with_header = tmp_path / "vectors.txt"
    with_header.write_text("2 3\nsalt 1 0 0\npepper 0 1 0\n")
    glove_style = tmp_path / "glove.txt"
    glove_style.write_text("salt 1 0 0\npepper 0 1 0\n")
    for path in (with_header, glove_style):
        vectors = embed_names([("salt pepper", "x/y")], source=str(path))
        np.testing.assert_allclose(vectors["salt pepper"], [0.5, 0.5, 0.0])
    with pytest.raises(FileNotFoundError, match="not found"):
        load_keyed_vectors(str(tmp_path / "missing.bin"))


def test_glove_vectors_relate_similar_objects():
    vectors = embed_names([("salt shaker", None), ("pepper shaker", None), ("computer keyboard", None), ("fork", None)])
    assert all(v.shape == (50,) and np.abs(v).sum() > 0 for v in vectors.values())

    def cos(a: str, b: str) -> float:
        x, y = vectors[a], vectors[b]
        return float(x @ y / np.linalg.norm(x) / np.linalg.norm(y))

    assert cos("salt shaker", "pepper shaker") > cos("salt shaker", "computer keyboard")
    with pytest.raises(OutOfVocabularyError, match="flibbertigibbet.*glove-6b-50d"):
        embed_names([("flibbertigibbet", "desk/x")], DEFAULT_SOURCE)


def test_training_stops_before_the_first_epoch_on_an_unknown_name():
    from model.neatnet import NeatNetConfig
    from model.train import TrainConfig, train
    from sim_scenes.catalog import get_scene
    from sim_scenes.simulated import simulate_dataset

    dining = get_scene("dining")
    renamed = dining.model_copy(update={"objects": [o.model_copy(update={"name": "flibbertigibbet"}) if o.id == "salt" else o
                                                    for o in dining.objects]})
    dataset, _ = simulate_dataset("oov", ["dining"], 4, seed=0, scenes={"dining": renamed})
    with pytest.raises(OutOfVocabularyError, match="flibbertigibbet.*dining/salt"):
        train(dataset, TrainConfig(NeatNetConfig.preset("real", epochs=1)))
