"""A study of 100 authored scenes, end to end: scene folder, `tidysim studies create`, participants
through the participant API, export, import, and a short NeatNet training run on the import."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from fastapi.testclient import TestClient

from server.cli import main
from server.config import get_settings
from tests.kit.api import bearer

SCENES = 100
PARTICIPANTS = 4
WORDS = ["cup", "book", "plate", "lamp", "phone", "pen", "bottle", "clock", "bowl", "towel"]


def author_scenes(folder: Path) -> list[str]:
    """Scene k: three objects (names from WORDS) on a 0.8 x 0.5 m table."""
    folder.mkdir()
    ids = []
    for k in range(SCENES):
        scene_id = f"table_{k:03d}"
        names = [WORDS[(k + j) % len(WORDS)] for j in range(3)]
        definition = {
            "id": scene_id,
            "title": f"Table {k}",
            "kind": "real",
            "instructions": "Tidy up.",
            "surface": {"width": 0.8, "depth": 0.5},
            "objects": [
                {"id": name, "name": name, "label": name.title(), "mesh": {"builder": "box"}, "size": [0.08, 0.08, 0.08]}
                for name in names
            ],
        }
        (folder / f"{scene_id}.yaml").write_text(yaml.safe_dump(definition))
        ids.append(scene_id)
    return ids


def take_part(client: TestClient, study: str, index: int) -> None:
    """One participant: a draft and a submit per scene, each person with their own offset."""
    token = client.post(f"/api/studies/{study}/enrol", json={"consent": True, "external_id": f"P{index}"}).json()["token"]
    me = bearer(token)
    for seq in range(1, SCENES + 1):
        served = client.get("/api/participant/scenes/next", headers=me).json()
        scene = served["scene"]
        assert served["position"] == seq - 1 and served["total"] == SCENES
        placements = [
            {"object": o["id"], "x": -0.25 + 0.2 * j + 0.02 * index, "y": 0.1 - 0.05 * index, "yaw": 0.0}
            for j, o in enumerate(scene["objects"])
        ]
        draft = client.put(
            f"/api/participant/scenes/{scene['id']}/draft", json={"seq": 2 * seq - 1, "placements": placements[:1]}, headers=me
        )
        assert draft.status_code == 200 and draft.json()["applied"]
        submit = client.post(
            f"/api/participant/scenes/{scene['id']}/submit", json={"seq": 2 * seq, "placements": placements}, headers=me
        )
        assert submit.status_code == 200, submit.text
    assert client.post("/api/participant/finish", headers=me).status_code == 200


@pytest.mark.slow
def test_a_study_of_100_authored_scenes_end_to_end(cli_env, client: TestClient, admin: dict, tmp_path: Path, monkeypatch) -> None:
    ids = author_scenes(tmp_path / "scenes")
    monkeypatch.setenv("TIDYSIM_SCENE_DIRS", str(tmp_path / "scenes"))
    get_settings.cache_clear()
    assert main(["studies", "create", "hundred", "--scenes", ",".join(ids), "--completion-code", "DONE"]) == 0
    assert client.get("/api/studies/hundred", headers=admin).json()["scenes"] == ids

    for index in range(PARTICIPANTS):
        take_part(client, "hundred", index)
    exported = client.get("/api/studies/hundred/export", headers=admin).json()
    assert [s["id"] for s in exported["scenes"]] == ids
    submitted = [len([a for a in p["arrangements"] if a["state"] == "submitted"]) for p in exported["participants"]]
    assert submitted == [SCENES] * PARTICIPANTS

    dataset = tmp_path / "hundred.json"
    dataset.write_text(json.dumps(exported).replace('"p_', '"q_'))
    assert main(["import", str(dataset), "--study", "hundred_copy"]) == 0
    copy = client.get("/api/studies/hundred_copy/export", headers=admin).json()
    assert copy["scenes"] == exported["scenes"]
    assert [p["arrangements"] for p in copy["participants"]] == [
        p["arrangements"] for p in json.loads(dataset.read_text())["participants"]
    ]

    out = tmp_path / "run"
    assert main(["train", "--study", "hundred_copy", "--epochs", "1", "--n-test", "1", "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["epochs"] == 1 and summary["scenes"] == ids and summary["train_users"] == PARTICIPANTS - 1
    assert (out / "checkpoint.pt").stat().st_size > 0
