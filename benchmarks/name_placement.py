"""Which name embeddings place household objects better: about 200 objects, each with the room and
the place a person would put it (benchmarks/data/household_objects.csv), and each placed where its
nearest neighbour among the other objects (cosine of the name vectors) belongs. Scored as the share
of objects whose neighbour is in the same room, and in the same room and place.

    .venv/bin/python benchmarks/name_placement.py    # both backends; Markdown table on stdout
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from model import embeddings

DATA = Path(__file__).resolve().parent / "data" / "household_objects.csv"
BACKENDS = ["glove-6b-50d", "all-minilm-l6-v2"]


def load_objects(path: Path = DATA) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def placement_scores(vectors: np.ndarray, rooms: list[str], places: list[str]) -> tuple[float, float]:
    """(room accuracy, room + place accuracy) of nearest-neighbour placement (leave one out)."""
    unit = vectors / np.linalg.norm(vectors, axis=1, keepdims=True).clip(min=1e-12)
    similarity = unit @ unit.T
    np.fill_diagonal(similarity, -np.inf)
    neighbour = similarity.argmax(axis=1)
    room = np.array(rooms)
    spot = np.array([f"{r}/{p}" for r, p in zip(rooms, places)])
    return float((room[neighbour] == room).mean()), float((spot[neighbour] == spot).mean())


def main() -> int:
    objects = load_objects()
    names, rooms, places = [o["name"] for o in objects], [o["room"] for o in objects], [o["place"] for o in objects]
    print(f"{len(objects)} objects, {len(set(rooms))} rooms, {len(set(zip(rooms, places)))} places\n")
    print("| embeddings | dim | same room | same room and place | approximated names | load + embed |")
    print("|---|---|---|---|---|---|")
    for source in BACKENDS:
        start = time.perf_counter()
        vectors, approximated = embeddings.get_embedder(source).embed(names)
        seconds = time.perf_counter() - start
        room, spot = placement_scores(vectors, rooms, places)
        print(f"| {source} | {vectors.shape[1]} | {room:.1%} | {spot:.1%} | {len(approximated)} | {seconds:.1f} s |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
