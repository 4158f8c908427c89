"""50 participants autosaving and submitting at once, over HTTP: every acknowledged write is in
the export, nothing is duplicated."""

from __future__ import annotations

import random
from concurrent.futures import ThreadPoolExecutor

import httpx
from fastapi.testclient import TestClient

from sim_scenes.catalog import get_scene
from tests.kit.api import bearer

PARTICIPANTS = 50
DRAFTS = 6


def one_participant(base_url: str, index: int) -> dict:
    """Enrol, save drafts (with a replayed one out of order), submit both scenes; return the poses
    that the server acknowledged as final."""
    rng = random.Random(index)
    acknowledged = {}
    with httpx.Client(base_url=base_url, timeout=30) as http:
        r = http.post("/api/studies/pilot/enrol", json={"consent": True, "external_id": f"w{index}"})
        r.raise_for_status()
        headers = bearer(r.json()["token"])
        for scene_id in ["abstract_1", "dining"]:
            scene = get_scene(scene_id)
            half_w, half_d = scene.surface.width / 2 - 0.01, scene.surface.depth / 2 - 0.01
            for seq in range(1, DRAFTS + 1):
                poses = [
                    {
                        "object": o.id,
                        "x": rng.uniform(-half_w, half_w),
                        "y": rng.uniform(-half_d, half_d),
                        "yaw": rng.uniform(-3, 3),
                    }
                    for o in scene.objects
                ]
                r = http.put(f"/api/participant/scenes/{scene_id}/draft", json={"seq": seq, "placements": poses}, headers=headers)
                assert r.status_code == 200 and r.json()["applied"], r.text
            stale = http.put(f"/api/participant/scenes/{scene_id}/draft", json={"seq": 2, "placements": []}, headers=headers)
            assert stale.json()["applied"] is False
            r = http.post(
                f"/api/participant/scenes/{scene_id}/submit", json={"seq": DRAFTS + 1, "placements": poses}, headers=headers
            )
            assert r.status_code == 200, r.text
            acknowledged[scene_id] = {p["object"]: (p["x"], p["y"], p["yaw"]) for p in poses}
        assert http.post("/api/participant/finish", headers=headers).status_code == 200
    return {"external_id": f"w{index}", "scenes": acknowledged}


def test_parallel_participants_lose_nothing(live_server, client: TestClient, admin: dict, study: str) -> None:
    with ThreadPoolExecutor(max_workers=16) as pool:
        results = list(pool.map(lambda i: one_participant(live_server.url, i), range(PARTICIPANTS)))
    data = client.get(f"/api/studies/{study}/export", headers=admin).json()
    by_external = {p["external_id"]: p for p in data["participants"]}
    assert len(data["participants"]) == len(by_external) == PARTICIPANTS
    for result in results:
        participant = by_external[result["external_id"]]
        assert participant["state"] == "finished"
        assert [a["scene"] for a in participant["arrangements"]] == ["abstract_1", "dining"]
        for arrangement in participant["arrangements"]:
            assert arrangement["state"] == "submitted" and arrangement["revision"] == DRAFTS + 1
            stored = {p["object"]: (p["x"], p["y"], p["yaw"]) for p in arrangement["placements"]}
            assert len(arrangement["placements"]) == len(stored)  # no duplicated placements
            assert stored == result["scenes"][arrangement["scene"]]
