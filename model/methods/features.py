"""Object descriptors for the similarity baselines (Nearest-Neighbour, Weighted-kNN-Regression,
kNN-Scene-Projection): word vectors of the object's name for real objects, the paper's feature
vector (size, RGB, shape one-hot; `sim_scenes.schema.semantic_features`) for abstract ones.

Word vectors are L2-normalised, so Euclidean distance orders neighbours as cosine similarity does.
Unknown words follow model.embeddings' fallbacks; only a name with no usable word raises
model.embeddings.OutOfVocabularyError (never a silent zero vector).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from model.embeddings import embed_names
from sim_scenes.schema import Scene, semantic_features

WordVectors = Callable[[list[str]], np.ndarray]  # object names -> (n, d) array


def default_word_vectors() -> WordVectors:
    """The configured word embeddings (`model.embeddings.configure`, default GloVe 6B 50-d)
    through NeatNet's `model.embeddings`, so baselines and NeatNet see the same vectors."""

    def phrase_vectors(names: list[str]) -> np.ndarray:
        table = embed_names([(n, None) for n in names])
        return np.stack([table[n] for n in names]).astype(float)

    return phrase_vectors


class ObjectDescriptors:
    """descriptors(scene, object_ids) -> (n, d) array; one row per object."""

    def __init__(self, word_vectors: WordVectors | None = None) -> None:
        self._word_vectors = word_vectors

    def __call__(self, scene: Scene, object_ids: Sequence[str]) -> np.ndarray:
        objects = [scene.object(o) for o in object_ids]
        if scene.kind == "abstract":
            return np.asarray([semantic_features(o) for o in objects], dtype=float).reshape(len(objects), -1)
        word_vectors = self._word_vectors or default_word_vectors()
        vectors = np.asarray(word_vectors([o.name for o in objects]), dtype=float)
        norms = np.linalg.norm(vectors, axis=1, keepdims=True)
        return vectors / np.where(norms > 0, norms, 1.0)


def pairwise_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) Euclidean distances."""
    return np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
