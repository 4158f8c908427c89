"""What a key holder can put in or learn from the server: mesh paths a scene may not name are
refused at import, `scenes add` and `scenes validate`; a mesh that does not load is drawn as its
shape; one id names one scene at import and validation; a scoped key meets no other study's
name; a deleted participant's resume link ends; external ids are trimmed."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import yaml
from fastapi.testclient import TestClient

from server import crud
from server.cli import main
from server.config import Settings
from server.db import session_scope
from server.ui.look import object_mesh
from sim_scenes.catalog import SCENES_DIR
from sim_scenes.schema import Mesh, SceneObject
from tests.kit.api import bearer
from tests.server.test_scenes import write_scene

JSON = {"Content-Type": "application/json"}


def exported(client: TestClient, admin: dict, study: str) -> dict:
    client.post(f"/api/studies/{study}/enrol", json={"consent": True})
    dataset = client.get(f"/api/studies/{study}/export", headers=admin).json()
    for i, participant in enumerate(dataset["participants"]):
        participant["id"] = f"p_copy{i:04d}"
    return dataset


@pytest.mark.parametrize("file", ["/etc/passwd", "../../../../etc/passwd"])
def test_an_import_naming_a_host_file_as_a_mesh_is_refused(client: TestClient, admin: dict, study: str, file: str) -> None:
    dataset = exported(client, admin, study)
    scene = next(s for s in dataset["scenes"] if s["id"] == "dining")
    scene["id"] = "lab_dining"
    scene["objects"][1]["mesh"] = {"file": file}
    dataset["study"]["scenes"] = ["abstract_1", "lab_dining"]
    for participant in dataset["participants"]:
        for arrangement in participant["arrangements"]:
            arrangement["scene"] = arrangement["scene"].replace("dining", "lab_dining")
    answer = client.post("/api/studies/copy/import", json=dataset, headers=admin)
    assert answer.status_code == 422, answer.text
    message = answer.json()["detail"][0]["msg"]
    assert f"scene 'lab_dining', object {scene['objects'][1]['id']!r}: mesh file {file!r}" in message
    assert client.get("/api/studies/copy", headers=admin).status_code == 404


def test_scenes_add_and_validate_refuse_a_mesh_path_out_of_the_folder(cli_env: Settings, tmp_path: Path, capsys) -> None:
    path = write_scene(tmp_path / "lab", "counter", objects=2)
    data = yaml.safe_load(path.read_text())
    data["objects"][1]["mesh"] = {"file": "../../../etc/passwd"}
    path.write_text(yaml.safe_dump(data))
    assert main(["scenes", "validate", str(path)]) == 1
    err = capsys.readouterr().err
    assert "objects.1.mesh.file: object 'thing_1': mesh file '../../../etc/passwd' leaves the scene's folder" in err
    assert main(["scenes", "add", str(path)]) != 0
    assert "object 'thing_1'" in capsys.readouterr().err
    with session_scope(cli_env) as session:
        assert "counter" not in crud.catalogue(session).entries


def test_scenes_validate_refuses_a_folder_scene_with_a_bundled_id(cli_env: Settings, tmp_path: Path, capsys) -> None:
    clash = write_scene(tmp_path / "lab", "dining", objects=2)  # a lab's own "dining", another scene
    assert main(["scenes", "validate", str(clash)]) == 1
    err = capsys.readouterr().err
    assert "id: scene id 'dining' has two different definitions (bundled; " in err
    bundled_copy = tmp_path / "copy" / "dining.yaml"
    bundled_copy.parent.mkdir()
    bundled_copy.write_text((Path(SCENES_DIR) / "dining.yaml").read_text())
    assert main(["scenes", "validate", str(bundled_copy)]) == 0  # the bundled definition itself


def test_an_import_may_not_give_a_catalogue_id_to_another_scene(client: TestClient, admin: dict, study: str) -> None:
    dataset = exported(client, admin, study)
    same = client.post("/api/studies/copy/import", json=dataset, headers=admin)
    assert same.status_code == 201, same.text  # the catalogue's own definition: imported
    other = exported(client, admin, study)
    for i, participant in enumerate(other["participants"]):
        participant["id"] = f"p_other{i:04d}"
    next(s for s in other["scenes"] if s["id"] == "dining")["title"] = "Another dining table"
    clash = client.post("/api/studies/other/import", json=other, headers=admin)
    assert clash.status_code == 422
    assert "scene 'dining' differs from the bundled scene of that id" in clash.json()["detail"][0]["msg"]


def test_a_mesh_that_does_not_load_is_drawn_as_its_shape_and_logged(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    (tmp_path / "broken.stl").write_bytes(b"\x00\x01garbage" * 100)
    monkeypatch.setenv("TIDYSIM_MESH_DIRS", str(tmp_path))
    for file in ("broken.stl", "/etc/passwd", "missing.stl"):
        obj = SceneObject(id="mug", name="mug", label="Mug", mesh=Mesh(file=file), size=(0.1, 0.08, 0.12), shape="cylinder")
        with caplog.at_level(logging.WARNING, logger="server.ui.look"):
            mesh = object_mesh(obj)
        assert np.allclose(mesh.bounds[1] - mesh.bounds[0], (0.08, 0.08, 0.12), atol=1e-3), file  # a cylinder of its size
        assert any("object 'mug' drawn as its shape (cylinder)" in r.getMessage() for r in caplog.records), file
        caplog.clear()


def test_a_scoped_key_meets_no_other_study_in_an_answer(client: TestClient, admin: dict, settings: Settings, study: str) -> None:
    dataset = exported(client, admin, study)
    assert client.post("/api/studies/first/import", json=dataset, headers=admin).status_code == 201
    with session_scope(settings) as session:
        scoped = bearer(crud.create_api_key(session, "collaborator", studies=["mine"]))
    dataset["study"]["name"] = "mine"
    taken = client.post("/api/studies/mine/import", json=dataset, headers=scoped)  # the same participant ids
    assert taken.status_code == 409
    assert "another study" not in taken.text and "first" not in taken.text and study not in taken.text
    assert "is taken" in taken.json()["detail"]
    for url in ("/api/studies/first", "/api/studies/first/participants", "/api/studies/first/export"):
        answer = client.get(url, headers=scoped)
        assert answer.status_code == 404 and "first" in answer.text  # the name it asked for, nothing more
        assert study not in answer.text


def test_deleting_a_participant_ends_their_resume_links(client: TestClient, admin: dict, study: str) -> None:
    enrolled = client.post(f"/api/studies/{study}/enrol", json={"consent": True, "external_id": "P77"}).json()
    links = [
        client.post(f"/api/studies/{study}/participants/{enrolled['participant_id']}/resume-link", headers=admin).json()
        for _ in range(2)
    ]
    first = links[0]["url"].split("resume=")[1]
    assert client.post("/api/handoff/redeem", json={"kind": "resume", "ticket": first}).status_code == 200
    assert client.delete(f"/api/studies/{study}/participants/{enrolled['participant_id']}", headers=admin).status_code == 204
    second = links[1]["url"].split("resume=")[1]
    answer = client.post("/api/handoff/redeem", json={"kind": "resume", "ticket": second})
    assert answer.status_code == 404 and "token" not in answer.json()


def test_external_ids_are_trimmed_and_compared_exactly(client: TestClient, admin: dict, study: str) -> None:
    padded = client.post(f"/api/studies/{study}/enrol", json={"consent": True, "external_id": "  P01\t"})
    assert padded.status_code == 201
    again = client.post(f"/api/studies/{study}/enrol", json={"consent": True, "external_id": "P01"})
    assert again.status_code == 409  # the same id: its token is needed
    other_case = client.post(f"/api/studies/{study}/enrol", json={"consent": True, "external_id": "p01"})
    assert other_case.status_code == 201  # case-sensitive: another participant
    assert client.post(f"/api/studies/{study}/enrol", json={"consent": True, "external_id": "   "}).status_code == 422
    listed = {p["external_id"] for p in client.get(f"/api/studies/{study}/participants", headers=admin).json()}
    assert listed == {"P01", "p01"}
