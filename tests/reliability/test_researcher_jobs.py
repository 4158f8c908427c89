"""Researcher jobs never stall participants: while a rating round is being generated (which fits
every compared baseline: seconds to minutes), a participant's autosave is stored at once, on
both databases. The round's own write is a short transaction after the generation."""

from __future__ import annotations

import threading

from fastapi.testclient import TestClient

from server import ratings
from tests.server.test_participant_api import full_placements
from tests.server.test_ratings import KNOWN, served, trained  # noqa: F401 - fixtures

WAIT = 120  # seconds; only reached when something is stuck


def test_a_participant_saves_while_a_rating_round_is_generated(
    client: TestClient,
    admin: dict,
    served: dict,  # noqa: F811
    monkeypatch,
) -> None:
    generating, release = threading.Event(), threading.Event()
    real_generate = ratings.generate

    def held(*args):  # the generation, held open until the participant has saved
        generating.set()
        assert release.wait(WAIT)
        return real_generate(*args)

    monkeypatch.setattr(ratings, "generate", held)
    token = client.post("/api/studies/sim/enrol", json={"consent": True}).json()["token"]
    me = {"Authorization": f"Bearer {token}"}
    scene = client.get("/api/participant/scenes/next", headers=me).json()["scene"]["id"]
    created: dict = {}
    creator = threading.Thread(
        target=lambda: created.update(
            answer=client.post("/api/studies/sim/rating-rounds", json={"name": "r1", "experiments": KNOWN}, headers=admin)
        )
    )
    creator.start()
    try:
        assert generating.wait(WAIT)
        saved: dict = {}
        saver = threading.Thread(
            target=lambda: saved.update(
                answer=client.put(
                    f"/api/participant/scenes/{scene}/draft", json={"seq": 1, "placements": full_placements(scene)}, headers=me
                )
            )
        )
        saver.start()
        saver.join(WAIT)
        assert not saver.is_alive(), "the participant's save waited for the rating round"
        assert saved["answer"].status_code == 200 and saved["answer"].json()["applied"]
        assert creator.is_alive()  # the round was still being generated meanwhile
    finally:
        release.set()
        creator.join(WAIT)
    assert created["answer"].status_code == 201, created["answer"].text
