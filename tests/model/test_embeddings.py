"""Names to vectors: tokenisation (case, possessives, hyphens, digits, stop words), the fallbacks for
unknown words (the name's other words, then similarly spelled words) with the approximated names
reported, the one refusal (a name with no usable word, named), other embedding files, and the real
GloVe vectors in training."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest

from model.embeddings import (
    DEFAULT_SOURCE,
    OutOfVocabularyError,
    WordVectorEmbedder,
    embed_names,
    get_embedder,
    load_keyed_vectors,
    name_parts,
    tokenize,
    BACKENDS,
)
from model.checkpoint import WordVectorStore
from model.neatnet import NeatNetConfig
from model.train import TrainConfig, train
from sim_scenes.catalog import get_scene
from sim_scenes.simulated import simulate_dataset

WORDS = {
    "coffee": [1.0, 0.0, 0.0],
    "mug": [0.0, 1.0, 0.0],
    "cup": [0.0, 0.0, 1.0],
    "tea": [2.0, 2.0, 2.0],
    "Apple": [3.0, 0.0, 3.0],
    "rubik": [0.0, 3.0, 3.0],
    "cube": [1.0, 1.0, 1.0],
    "t-shirt": [4.0, 0.0, 0.0],
    "usb": [0.0, 4.0, 0.0],
    "cable": [0.0, 0.0, 4.0],
    "ps": [2.0, 0.0, 0.0],
    "5": [0.0, 2.0, 0.0],
}


@pytest.fixture
def embedder() -> WordVectorEmbedder:
    from gensim.models import KeyedVectors  # noqa: PLC0415 gensim (about 2 s) for the tests that run, not at collection

    vectors = KeyedVectors(3)
    vectors.add_vectors(list(WORDS), np.array(list(WORDS.values()), dtype=np.float32))
    return WordVectorEmbedder(vectors, "tiny.kv")


def vector(embedder: WordVectorEmbedder, name: str) -> np.ndarray:
    vectors, approximated = embedder.embed([name])
    assert name not in approximated, approximated
    return vectors[0]


def test_tokenisation():
    assert tokenize("Rubik's cube") == ["Rubik", "cube"]
    assert tokenize("kids’ toys") == ["kids", "toys"]  # typographic apostrophe, plural possessive
    assert tokenize("T-shirt (XL), 2") == ["T-shirt", "XL", "2"]
    assert tokenize("USB-C cable") == ["USB-C", "cable"]
    assert tokenize("  --  ") == []


def test_multi_word_name_is_the_mean_of_its_words(embedder):
    np.testing.assert_allclose(vector(embedder, "coffee mug"), [0.5, 0.5, 0.0])
    np.testing.assert_allclose(vector(embedder, "Coffee-Mug"), [0.5, 0.5, 0.0])  # case; parts of an unknown compound
    np.testing.assert_allclose(vector(embedder, "cup of tea"), [1.0, 1.0, 1.5])  # "of" dropped
    np.testing.assert_allclose(vector(embedder, "2 mug"), [0.0, 1.0, 0.0])  # a bare number dropped ...
    np.testing.assert_allclose(vector(embedder, "5"), [0.0, 2.0, 0.0])  # ... unless it is all there is
    np.testing.assert_allclose(vector(embedder, "Apple"), [3.0, 0.0, 3.0])  # exact case first ...
    np.testing.assert_allclose(vector(embedder, "MUG"), [0.0, 1.0, 0.0])  # ... then lower case


def test_a_name_in_parts_is_its_phrase_head_word_and_modifiers(embedder, monkeypatch):
    """With parts, "coffee mug" is [the phrase | "mug" | "coffee"]: the head word (the last content
    word) and its modifiers apart, zeros for a one-word name."""
    assert name_parts("red coffee mug") == ("mug", "red coffee")
    assert name_parts("cup of tea") == ("tea", "cup")
    assert name_parts("mug") == ("mug", "")
    monkeypatch.setitem(BACKENDS, "tiny-parts", lambda source, cache_dir: embedder)
    vectors = embed_names([("coffee mug", None), ("cup", None)], "tiny-parts", parts=True)
    np.testing.assert_allclose(vectors["coffee mug"], [0.5, 0.5, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(vectors["cup"], [0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(embed_names([("coffee mug", None)], "tiny-parts")["coffee mug"], [0.5, 0.5, 0.0])


def test_possessives_hyphens_and_digits(embedder):
    np.testing.assert_allclose(vector(embedder, "Rubik's cube"), [0.5, 2.0, 2.0])
    np.testing.assert_allclose(vector(embedder, "T-shirt"), [4.0, 0.0, 0.0])  # a known compound stays whole
    np.testing.assert_allclose(vector(embedder, "usb-cable"), [0.0, 2.0, 2.0])  # an unknown one splits
    np.testing.assert_allclose(vector(embedder, "PS5"), [1.0, 1.0, 0.0])  # letters | digits


def test_unknown_word_falls_back_to_the_names_other_words(embedder):
    vectors, approximated = embedder.embed(["coffee flibbertigibbet mug", "tea"])
    np.testing.assert_allclose(vectors[0], [0.5, 0.5, 0.0])
    assert set(approximated) == {"coffee flibbertigibbet mug"}
    a = approximated["coffee flibbertigibbet mug"]
    assert (a.unknown, a.used, a.fallback) == (("flibbertigibbet",), ("coffee", "mug"), "other words")


def test_a_name_of_unknown_words_is_stood_in_for_by_similarly_spelled_ones(embedder):
    vectors, approximated = embedder.embed(["cofee"])
    np.testing.assert_allclose(vectors[0], WORDS["coffee"])
    assert (approximated["cofee"].used, approximated["cofee"].fallback) == (("coffee",), "subword")


def test_only_a_name_without_any_usable_word_is_refused_and_named(embedder):
    with pytest.raises(OutOfVocabularyError) as err:
        embedder.embed(["mug", "qwxv zzkj"])
    message = str(err.value)
    assert "'qwxv zzkj'" in message and "no usable word" in message and "tiny.kv" in message
    assert err.value.phrase == "qwxv zzkj" and err.value.word == "qwxv"
    with pytest.raises(OutOfVocabularyError, match="no word at all"):
        embedder.embed(["  --  "])
    with pytest.raises(OutOfVocabularyError, match="'qwxv'.*dining/thing"):
        embed_names([("qwxv", "dining/thing")], str(_tiny_file(embedder)))


def _tiny_file(embedder: WordVectorEmbedder):
    path = Path(tempfile.mkdtemp()) / "tiny.txt"
    path.write_text("".join(f"{w} {' '.join(map(str, v))}\n" for w, v in WORDS.items()))
    return path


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
    with pytest.raises(OutOfVocabularyError, match="qwxv.*glove-6b-50d"):
        embed_names([("qwxv", "desk/x")], DEFAULT_SOURCE)


def test_glove_names_with_possessives_brands_and_typos():
    """With the real vectors: a possessive is its word; an unknown brand inside a name leaves the
    other words; a misspelt word is stood in for by the word it misspells."""
    vectors, approximated = get_embedder(DEFAULT_SOURCE).embed(["Rubik's cube", "airpods case", "cofee", "case", "coffee"])
    assert set(approximated) == {"airpods case", "cofee"}
    np.testing.assert_allclose(vectors[1], vectors[3])
    assert approximated["cofee"].used[0] == "coffee"
    cos = vectors[2] @ vectors[4] / np.linalg.norm(vectors[2]) / np.linalg.norm(vectors[4])
    assert cos > 0.9


def renamed_dining(name: str):
    dining = get_scene("dining")
    renamed = dining.model_copy(
        update={"objects": [o.model_copy(update={"name": name}) if o.id == "salt" else o for o in dining.objects]}
    )
    return simulate_dataset("oov", ["dining"], 4, seed=0, scenes={"dining": renamed})[0]


def test_training_runs_with_an_approximated_name(caplog):
    """An unknown brand name does not stop training: the name is embedded by its other words (and
    the log says so) and stored with the checkpoint, so inference uses the very same vector."""

    with caplog.at_level("WARNING", logger="tidysim.embeddings"):
        result = train(renamed_dining("nespressoo salt shaker"), TrainConfig(NeatNetConfig.preset("real", epochs=1)))
    assert any("'nespressoo salt shaker'" in r.getMessage() and "nespressoo" in r.getMessage() for r in caplog.records)
    stored = result.model.words.vectors["nespressoo salt shaker"]
    np.testing.assert_allclose(stored, embed_names([("salt shaker", None)])["salt shaker"], rtol=1e-6)


def test_training_stops_before_the_first_epoch_on_a_name_without_any_usable_word():
    with pytest.raises(OutOfVocabularyError, match="qwxv.*dining/salt"):
        train(renamed_dining("qwxv"), TrainConfig(NeatNetConfig.preset("real", epochs=1)))


def test_a_models_stored_vectors_keep_their_parts(embedder, monkeypatch):
    """A model trained on names in parts embeds a name it never saw in parts too, after a reload."""
    monkeypatch.setitem(BACKENDS, "tiny-parts", lambda source, cache_dir: embedder)
    store = WordVectorStore("tiny-parts", parts=True)
    store([("coffee mug", "s/o1")])
    loaded = WordVectorStore.from_dict(store.to_dict())
    np.testing.assert_allclose(loaded([("tea cup", "s/o2")])["tea cup"], [1.0, 1.0, 1.5, 0.0, 0.0, 1.0, 2.0, 2.0, 2.0])
    assert loaded.dim() == 9
