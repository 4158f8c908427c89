"""A lab's own scenes: scene folders, `tidysim scenes add` (the database's catalogue, seen by every
server on it), versions assigned on storing, and clear answers when an id is taken."""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from fastapi.testclient import TestClient

from server.cli import main
from server.config import Settings, get_settings
from server.main import create_app
from sim_scenes.catalog import SCENES_DIR, catalog
from tests.kit.api import bearer
from tests.server.test_research_api import finish_participant


def scene_data(scene_id: str, objects: int = 3, **changes: object) -> dict:
    """A small authored scene: `objects` boxes on a 1 x 0.6 m counter."""
    return {
        "id": scene_id,
        "title": f"Scene {scene_id}",
        "kind": "real",
        "instructions": "Tidy up.",
        "surface": {"width": 1.0, "depth": 0.6, "legs": False},
        "objects": [
            {"id": f"thing_{i}", "name": "box", "label": f"Thing {i}", "mesh": {"builder": "box"}, "size": [0.1, 0.1, 0.05]}
            for i in range(objects)
        ],
    } | changes


def write_scene(folder: Path, scene_id: str, **changes: object) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{scene_id}.yaml"
    path.write_text(yaml.safe_dump(scene_data(scene_id, **changes)))
    return path


def other_host(settings: Settings, **changes: object) -> TestClient:
    """A second server on the same database, without this host's scene folders."""

    return TestClient(create_app(settings.model_copy(update={"scene_dirs": [], **changes})))


def scene_rows(client: TestClient, admin: dict) -> dict[str, dict]:
    return {s["id"]: s for s in client.get("/api/scenes", headers=admin).json()}


def test_added_scenes_reach_a_server_on_another_host(cli_env: Settings, admin: dict, tmp_path: Path, capsys) -> None:
    paths = [write_scene(tmp_path / "lab", "kitchen"), write_scene(tmp_path / "lab", "bedside", objects=2)]
    assert main(["scenes", "add", *map(str, paths)]) == 0
    assert "added kitchen v1" in capsys.readouterr().out
    with other_host(cli_env) as remote:
        listed = scene_rows(remote, admin)
        assert listed["kitchen"]["source"] == "database v1" and listed["dining"]["source"] == "bundled"
        created = remote.post("/api/studies", json={"name": "lab", "scenes": ["kitchen", "bedside", "dining"]}, headers=admin)
        assert created.status_code == 201, created.text
        token = remote.post("/api/studies/lab/enrol", json={"consent": True}).json()["token"]
        served = remote.get("/api/participant/scenes/next", headers=bearer(token)).json()  # what the 3D app loads
        assert served["scene"]["id"] == "kitchen" and len(served["scene"]["objects"]) == 3
        exported = remote.get("/api/studies/lab/export", headers=admin).json()
    assert [s["id"] for s in exported["scenes"]] == ["kitchen", "bedside", "dining"]
    dataset = tmp_path / "lab.json"
    dataset.write_text(json.dumps(exported).replace('"p_', '"q_'))
    assert main(["import", str(dataset), "--study", "lab_copy"]) == 0


def test_adding_a_bundled_id_with_another_definition_is_refused_and_stores_nothing(
    cli_env: Settings, admin: dict, client: TestClient, tmp_path: Path, capsys
) -> None:
    ours = yaml.safe_load((SCENES_DIR / "bathroom_shelf.yaml").read_text()) | {"title": "Our bathroom shelf"}
    (tmp_path / "bathroom_shelf.yaml").write_text(yaml.safe_dump(ours))
    good = write_scene(tmp_path, "kitchen")
    assert main(["scenes", "add", str(good), str(tmp_path / "bathroom_shelf.yaml")]) == 2
    err = capsys.readouterr().err
    assert "'bathroom_shelf' has two different definitions (bundled; " in err and "'mylab_bathroom_shelf'" in err
    listed = scene_rows(client, admin)
    assert "kitchen" not in listed and listed["bathroom_shelf"]["title"] == "Bathroom shelf"  # all or nothing


def test_an_invalid_file_is_named_and_nothing_is_added(
    cli_env: Settings, admin: dict, client: TestClient, tmp_path: Path, capsys
) -> None:
    good = write_scene(tmp_path, "kitchen")
    bad = write_scene(tmp_path, "bad", objects=0)
    assert main(["scenes", "add", str(good), str(bad)]) == 2
    assert f"{bad}: objects: List should have at least 1 item" in capsys.readouterr().err
    other = write_scene(tmp_path / "other", "kitchen", title="Another kitchen")
    assert main(["scenes", "add", str(good), str(other)]) == 2
    assert "nothing added: more than one file defines kitchen" in capsys.readouterr().err
    assert "kitchen" not in scene_rows(client, admin)


def test_versions_are_assigned_and_studies_keep_theirs(
    cli_env: Settings, admin: dict, client: TestClient, tmp_path: Path, capsys
) -> None:
    path = write_scene(tmp_path, "kitchen")
    assert main(["scenes", "add", str(path)]) == 0
    assert client.post("/api/studies", json={"name": "before", "scenes": ["kitchen"]}, headers=admin).status_code == 201
    path.write_text(yaml.safe_dump(scene_data("kitchen", objects=4)))  # edited, same typed version 1
    assert main(["scenes", "add", str(path)]) == 0
    assert "added kitchen v2" in capsys.readouterr().out and scene_rows(client, admin)["kitchen"]["objects"] == 4
    assert client.post("/api/studies", json={"name": "after", "scenes": ["kitchen"]}, headers=admin).status_code == 201
    versions = {
        name: client.get(f"/api/studies/{name}/export", headers=admin).json()["scenes"][0] for name in ("before", "after")
    }
    assert (versions["before"]["version"], len(versions["before"]["objects"])) == (1, 3)
    assert (versions["after"]["version"], len(versions["after"]["objects"])) == (2, 4)
    path.write_text(yaml.safe_dump(scene_data("kitchen")))  # back to the first definition: its row again, no v3
    assert main(["scenes", "add", str(path)]) == 0
    assert scene_rows(client, admin)["kitchen"]["version"] == 1


def test_import_of_a_bundled_id_with_another_definition_is_refused(
    cli_env: Settings, admin: dict, client: TestClient, tmp_path: Path, capsys
) -> None:
    body = {"name": "paper", "scenes": ["abstract_1", "dining"]}
    assert client.post("/api/studies", json=body, headers=admin).status_code == 201
    finish_participant(client, "paper", "A")
    theirs = client.get("/api/studies/paper/export", headers=admin).json()
    dining = next(s for s in theirs["scenes"] if s["id"] == "dining")
    dining["title"] = "Their dining table"  # same id and version 1 as the bundled scene, another definition
    path = tmp_path / "theirs.json"
    path.write_text(json.dumps(theirs).replace('"p_', '"q_'))
    assert main(["import", str(path), "--study", "theirs"]) == 2  # one id names one scene
    assert "scene 'dining' differs from the bundled scene of that id" in capsys.readouterr().err
    assert client.get("/api/studies/theirs", headers=admin).status_code == 404
    paper = client.get("/api/studies/paper/export", headers=admin).json()
    assert next(s for s in paper["scenes"] if s["id"] == "dining") == catalog()["dining"].model_dump(mode="json")
    assert scene_rows(client, admin)["dining"]["title"] == catalog()["dining"].title  # the catalogue keeps ours


def test_folder_scenes_serve_studies_and_a_conflict_is_a_clear_422(settings: Settings, admin: dict, tmp_path: Path) -> None:
    folder = tmp_path / "lab"
    write_scene(folder, "kitchen")
    write_scene(folder, "office")  # a bundled id with another definition
    with other_host(settings, scene_dirs=[folder]) as lab:
        listed = scene_rows(lab, admin)
        assert listed["kitchen"]["source"] == str(folder) and "office" not in listed
        assert lab.post("/api/studies", json={"name": "lab", "scenes": ["kitchen"]}, headers=admin).status_code == 201
        refused = lab.post("/api/studies", json={"name": "lab2", "scenes": ["kitchen", "office"]}, headers=admin)
        assert refused.status_code == 422
        detail = refused.json()["detail"][0]
        assert detail["loc"] == ["body", "scenes", 1] and "'office' has two different definitions" in detail["msg"]
    with other_host(settings) as elsewhere:  # another host has no folder, but the study holds its scenes
        assert elsewhere.get("/api/studies/lab/export", headers=admin).json()["scenes"][0]["id"] == "kitchen"
        assert "kitchen" not in scene_rows(elsewhere, admin)


def test_list_shows_every_source_and_names_problems(cli_env: Settings, tmp_path: Path, monkeypatch, capsys) -> None:
    assert main(["scenes", "add", str(write_scene(tmp_path / "added", "bedside"))]) == 0
    write_scene(tmp_path / "lab", "kitchen")
    write_scene(tmp_path / "lab", "broken", surface={"width": 0, "depth": 1})
    monkeypatch.setenv("TIDYSIM_SCENE_DIRS", f"{tmp_path / 'lab'}:{tmp_path / 'missing'}")
    get_settings.cache_clear()
    capsys.readouterr()
    assert main(["scenes", "list"]) == 1
    captured = capsys.readouterr()
    lines = {line.split()[0]: line for line in captured.out.splitlines()}
    assert lines["dining"].endswith("[bundled]") and lines["kitchen"].endswith(f"[{tmp_path / 'lab'}]")
    assert lines["bedside"].endswith("[database v1]") and "held out: laptop" in lines["office"]
    assert "broken.yaml: surface.width: Input should be greater than 0" in captured.err
    assert f"scene folder {tmp_path / 'missing'} does not exist" in captured.err


def test_validate_checks_the_bundled_files_the_folders_or_the_files_given(
    cli_env: Settings, tmp_path: Path, monkeypatch, capsys
) -> None:
    assert main(["scenes", "validate"]) == 0
    assert f"{len(catalog())} of {len(catalog())} scene file(s) valid" in capsys.readouterr().out
    bad = write_scene(tmp_path, "bad_builder", objects=2)
    data = yaml.safe_load(bad.read_text())
    data["objects"][1]["mesh"] = {"builder": "forkk"}
    bad.write_text(yaml.safe_dump(data))
    assert main(["scenes", "validate", str(bad), str(SCENES_DIR / "office.yaml")]) == 1
    captured = capsys.readouterr()
    assert f"{bad}: objects.1.mesh.builder: unknown builder 'forkk'" in captured.err
    assert "1 of 2 scene file(s) valid" in captured.out
    monkeypatch.setenv("TIDYSIM_SCENE_DIRS", str(tmp_path))
    get_settings.cache_clear()
    assert main(["scenes", "validate"]) == 1
    assert f"{len(catalog())} of {len(catalog()) + 1} scene file(s) valid" in capsys.readouterr().out
