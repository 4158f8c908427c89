"""The phrase backends (all-MiniLM-L6-v2 from its PyPI package, all-mpnet-base-v2 from five):
selected by the embeddings setting, loaded offline from the packages' own weights (a split model
joined and its digest checked), one vector per whole name, cached per name, and the one refusal
(a name with no word); NeatNet trains and predicts with them."""

from __future__ import annotations

import hashlib
import zipfile

import numpy as np
import pytest

from model import embeddings, phrase_embeddings
from model.checkpoint import predict_positions
from model.data import Example, Target
from model.phrase_embeddings import SOURCE, PackagedModel, PhraseEmbedder, model_folder
from model.train import TrainConfig, train
from sim_scenes.simulated import simulate_dataset


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("embeddings")


@pytest.fixture(scope="module")
def phrases(cache) -> PhraseEmbedder:
    mp = pytest.MonkeyPatch()
    mp.setenv("HF_HUB_OFFLINE", "1")  # the hub is never asked: the weights come from the package
    try:
        yield PhraseEmbedder(SOURCE, cache)
    finally:
        mp.undo()


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    return float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))


def test_the_setting_selects_the_phrase_backend(cache, monkeypatch):
    monkeypatch.setattr(embeddings, "SETTINGS", embeddings.EmbeddingSettings(SOURCE, cache))
    embeddings._embedder.cache_clear()
    try:
        assert isinstance(embeddings.get_embedder(), PhraseEmbedder)
        assert isinstance(embeddings.get_embedder("glove-6b-50d"), embeddings.WordVectorEmbedder)  # the other stays
    finally:
        embeddings._embedder.cache_clear()


def test_weights_are_extracted_once_from_the_package(phrases, cache):
    folder = model_folder(cache)
    assert (folder / "model.safetensors").stat().st_size > 80e6  # real weights, not a pointer
    assert model_folder(cache) == folder and not [p for p in cache.iterdir() if p.name.startswith(".")]  # no staging left


def test_whole_names_are_embedded_unit_length_and_related_by_meaning(phrases):
    names = ["laptop", "notebook computer", "ketchup", "charging cable", "phone charger", "Tom's mug", "coffee mug"]
    vectors, approximated = phrases.embed(names)
    assert vectors.shape == (7, 384) and vectors.dtype == np.float32 and approximated == {}
    np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 1.0, atol=1e-5)
    v = dict(zip(names, vectors))
    assert cosine(v["laptop"], v["notebook computer"]) > cosine(v["laptop"], v["ketchup"]) + 0.3
    assert cosine(v["charging cable"], v["phone charger"]) > cosine(v["charging cable"], v["coffee mug"])
    assert cosine(v["Tom's mug"], v["coffee mug"]) > cosine(v["Tom's mug"], v["charging cable"])  # possessive


def test_vectors_are_cached_per_name(phrases, monkeypatch):
    first, _ = phrases.embed(["desk lamp", "stapler"])
    encoded: list[list[str]] = []
    encode = phrases.model.encode
    monkeypatch.setattr(phrases.model, "encode", lambda names, **kw: encoded.append(list(names)) or encode(names, **kw))
    again, _ = phrases.embed(["stapler", "desk lamp", "hole punch", "hole punch"])
    assert encoded == [["hole punch"]]  # only the new name, once
    np.testing.assert_array_equal(again[:2], first[::-1])


def test_a_name_without_any_word_is_refused_and_named(phrases):
    with pytest.raises(embeddings.OutOfVocabularyError, match="'--'.*has no word at all"):
        phrases.embed(["mug", "--"])


def test_neatnet_trains_and_predicts_with_phrase_vectors(phrases, cache, monkeypatch):
    monkeypatch.setattr(embeddings, "SETTINGS", embeddings.EmbeddingSettings("glove-6b-50d", cache))
    embeddings._embedder.cache_clear()
    try:
        dataset = simulate_dataset("phrases", ["dining"], 6, seed=0)[0]
        result = train(dataset, TrainConfig(epochs=3, n_test=1, embeddings=SOURCE))
    finally:
        embeddings._embedder.cache_clear()
    trained = result.model
    assert trained.config.word_dim == 384 and trained.words.source == SOURCE
    scene = dataset.scene("dining")
    placements = dataset.participants[0].arrangements[0].placements
    poses = predict_positions(trained, [Example(scene, placements)], [Target(scene)])[0]
    assert set(poses) == {o.id for o in scene.objects} and all(np.isfinite([p.x, p.y]).all() for p in poses.values())


def test_a_model_split_in_parts_is_joined_checked_and_extracted_once(tmp_path, monkeypatch):
    """The packaging of the larger phrase model: one zip in pieces; a wrong digest is refused and
    leaves nothing behind."""
    archive = tmp_path / "whole.zip"
    with zipfile.ZipFile(archive, "w") as out:
        out.writestr("inner/modules.json", "[]")
        out.writestr("inner/model.safetensors", b"\0" * 5000)
    data = archive.read_bytes()
    pieces = [tmp_path / "zip.001", tmp_path / "zip.002"]
    pieces[0].write_bytes(data[:2000])
    pieces[1].write_bytes(data[2000:])
    digest = hashlib.sha256(data).hexdigest()
    monkeypatch.setattr(phrase_embeddings, "packaged_parts", lambda source: pieces)
    cache = tmp_path / "cache"
    for wrong in (True, False):
        spec = PackagedModel(
            "split", (("a", "zip.001"), ("b", "zip.002")), "pip install split", "inner", "0" * 64 if wrong else digest
        )
        monkeypatch.setitem(phrase_embeddings.MODELS, "split", spec)
        if wrong:
            with pytest.raises(RuntimeError, match="SHA-256 is .*reinstall its packages"):
                model_folder(cache, "split")
            assert not [p for p in cache.iterdir()]  # no staging, no half a model
    folder = model_folder(cache, "split")
    assert (folder / "modules.json").read_text() == "[]" and (folder / "model.safetensors").stat().st_size == 5000
    assert sorted(p.name for p in cache.iterdir()) == ["split"]


def test_a_model_whose_packages_are_missing_says_how_to_install_them(monkeypatch):
    spec = PackagedModel("absent", (("no-such-distribution-xyz", "x.zip"),), "pip install absent-model")
    monkeypatch.setitem(phrase_embeddings.MODELS, "absent", spec)
    with pytest.raises(RuntimeError, match="'absent' need the model's packages: pip install absent-model"):
        phrase_embeddings.packaged_parts("absent")


@pytest.mark.slow
def test_the_larger_phrase_model_loads_from_its_packages(cache, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    large = PhraseEmbedder("all-mpnet-base-v2", cache)
    assert (model_folder(cache, "all-mpnet-base-v2") / "model.safetensors").stat().st_size > 400e6
    names = ["laptop", "notebook computer", "ketchup", "whisk", "spatula", "hammer"]
    vectors, approximated = large.embed(names)
    assert vectors.shape == (6, 768) and approximated == {}
    v = dict(zip(names, vectors))
    assert cosine(v["laptop"], v["notebook computer"]) > cosine(v["laptop"], v["ketchup"]) + 0.3
    assert cosine(v["whisk"], v["spatula"]) > cosine(v["whisk"], v["hammer"])
    assert isinstance(embeddings.get_embedder("all-mpnet-base-v2"), PhraseEmbedder)
