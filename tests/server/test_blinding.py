"""A rater plays the attacker. With the public source (the generation order of
server/ratings.py, the old seeded shuffle) and everything the rater API shows (order, item ids,
scenes), they recover the method behind an item no more often than chance.

The round is stored through ratings._store_round with arrangements that are identical for every
method, so only the channels under test (order and ids) could carry the method."""

from __future__ import annotations

import random
from collections import Counter

from fastapi.testclient import TestClient

from server import crud, ratings
from server import models as m
from server.db import session_scope
from server.schemas import RatingRoundIn
from sim_scenes.dataset import Placement
from tests.kit.api import bearer

RATERS = 20
SCENES = ["abstract_1", "dining"]
METHODS = ratings.METHODS["known-scene"]
GENERATION_ORDER = [(scene, method) for scene in SCENES for method in METHODS]  # as ratings.generate makes them
CHANCE = 1 / len(METHODS)


def _round(settings) -> tuple[list[str], dict[str, dict[str, str]]]:
    """A round of RATERS raters with every (scene, method) once: (tokens, item id -> method)."""
    with session_scope(settings) as session:
        study = crud.get_study(session, "pilot")
        pids = [crud.enrol(session, study, None)[0].public_id for _ in range(RATERS)]
        version = m.ModelVersion(study_id=study.id, version=1, method="NeatNet", checkpoint_path="-", checkpoint_sha256="0" * 64)
        session.add(version)
        session.flush()
        pose = Placement(object="x", x=0.0, y=0.0)
        generated = {pid: [("known-scene", scene, method, {"x": pose}) for scene, method in GENERATION_ORDER] for pid in pids}
        out = ratings._store_round(session, study, version, RatingRoundIn(name="blind"), pids, generated)
        truth = {item.public_id: item.method for item in session.query(m.RatingItem)}
    return [r.token for r in out.raters], truth


def seeded_attack(scenes_seen: list[str], seeds: range = range(50)) -> list[str]:
    """Invert the old order `random.Random(f"{seed}/{index}")`: the first (seed, index) whose
    shuffle of the generation order shows the scenes in the order seen gives every method."""
    for seed in seeds:
        for index in range(RATERS):
            order = list(GENERATION_ORDER)
            random.Random(f"{seed}/{index}").shuffle(order)
            if [scene for scene, _ in order] == scenes_seen:
                return [method for _, method in order]
    return [METHODS[-1]] * len(scenes_seen)  # no fit: a fixed guess


def id_order_attack(item_ids: list[str], scenes_seen: list[str]) -> list[str]:
    """Ids handed out in generation order would sort into it: per scene, the k-th smallest id
    would be the k-th method."""
    rank = {scene: sorted(i for i, s in zip(item_ids, scenes_seen) if s == scene) for scene in SCENES}
    return [METHODS[rank[s].index(i)] for i, s in zip(item_ids, scenes_seen)]


def test_the_attacks_work_on_the_old_order() -> None:
    """The attacker is competent: against the seeded order the round used before, every method."""
    hits = total = 0
    for index in range(RATERS):
        order = list(GENERATION_ORDER)
        random.Random(f"0/{index}").shuffle(order)
        guessed = seeded_attack([scene for scene, _ in order])
        hits += sum(g == method for g, (_, method) in zip(guessed, order))
        total += len(order)
    assert hits / total > 0.9


def test_a_rater_recovers_no_more_than_chance(client: TestClient, settings, study: str) -> None:
    tokens, truth = _round(settings)
    scores: Counter[str] = Counter()
    total = 0
    for token in tokens:
        answer = client.get("/api/rater/items", headers=bearer(token))
        assert not any(method in answer.text for method in METHODS)  # nothing names it
        seen = answer.json()
        ids = [item["item_id"] for item in seen["items"]]
        scenes_seen = [item["scene"]["id"] for item in seen["items"]]
        actual = [truth[i] for i in ids]
        for name, guess in (
            ("seeded order", seeded_attack(scenes_seen)),
            ("id order", id_order_attack(ids, scenes_seen)),
            ("position", [METHODS[p % len(METHODS)] for p in range(len(ids))]),
        ):
            scores[name] += sum(g == a for g, a in zip(guess, actual))
        total += len(ids)
    # 200 guesses: chance is 0.2 with a standard deviation of 0.028; 0.35 is over 5 of them.
    rates = {name: hits / total for name, hits in scores.items()}
    assert total == RATERS * len(GENERATION_ORDER) and all(rate < CHANCE + 0.15 for rate in rates.values()), rates
