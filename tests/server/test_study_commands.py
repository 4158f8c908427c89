"""`tidysim studies create/show/update/close`: the same studies, and the same refusals, as REST."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.cli import main
from server.config import get_settings
from tests.server.test_participant_api import enrol
from tests.server.test_scenes import write_scene


def studies(client: TestClient, admin: dict) -> list[str]:
    return [s["name"] for s in client.get("/api/studies", headers=admin).json()]


def test_create_with_every_option_is_the_study_rest_shows(
    cli_env, client: TestClient, admin: dict, tmp_path: Path, capsys
) -> None:
    (tmp_path / "consent.md").write_text("We record where you put things.\n")
    (tmp_path / "instructions.md").write_text("Tidy each scene.\n")
    argv = ["studies", "create", "kitchen", "--scenes", "dining,abstract_1", "--title", "Kitchen study"]
    argv += ["--consent", str(tmp_path / "consent.md"), "--instructions", str(tmp_path / "instructions.md")]
    argv += ["--completion-code", "C0DE", "--redirect-url", "https://app.prolific.com/submissions/complete?cc=C0DE"]
    assert main(argv) == 0
    assert "participant link: http://127.0.0.1:8000/study/kitchen" in capsys.readouterr().err
    rest = client.get("/api/studies/kitchen", headers=admin).json()
    assert rest["scenes"] == ["dining", "abstract_1"] and rest["consent_text"] == "We record where you put things.\n"
    assert rest["instructions"] == "Tidy each scene.\n" and rest["completion_code"] == "C0DE" and rest["status"] == "open"
    assert main(["studies", "show", "kitchen", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == rest
    assert main(["studies", "show", "kitchen"]) == 0
    shown = capsys.readouterr().out
    assert "scenes:          2: dining, abstract_1" in shown and "completion code: C0DE" in shown


def test_create_from_a_yaml_file_with_options_overriding_it(cli_env, client: TestClient, admin: dict, tmp_path: Path) -> None:
    (tmp_path / "study.yaml").write_text(
        "name: pilot\ntitle: From the file\nscenes: [office, dining]\nconsent_text: |\n  Consent in the file.\n"
        "completion_code: FILE1\n"
    )
    assert main(["studies", "create", "--from", str(tmp_path / "study.yaml"), "--title", "From the command line"]) == 0
    rest = client.get("/api/studies/pilot", headers=admin).json()
    assert rest["title"] == "From the command line" and rest["scenes"] == ["office", "dining"]
    assert rest["consent_text"] == "Consent in the file.\n" and rest["completion_code"] == "FILE1"
    assert main(["studies", "create", "renamed", "--from", str(tmp_path / "study.yaml")]) == 0
    assert studies(client, admin) == ["pilot", "renamed"]


@pytest.mark.parametrize(
    ("argv", "body", "message"),
    [
        (["Bad Name", "--scenes", "dining"], {"name": "Bad Name", "scenes": ["dining"]}, "name: String should match pattern"),
        (["s1"], {"name": "s1"}, "scenes: Field required"),
        (
            ["s1", "--scenes", "dining,garage"],
            {"name": "s1", "scenes": ["dining", "garage"]},
            "scene 'garage' is not in the catalogue",
        ),
        (["s1", "--scenes", "dining,dining"], {"name": "s1", "scenes": ["dining", "dining"]}, "a scene appears twice"),
        (
            ["s1", "--scenes", "dining", "--redirect-url", "not a url"],
            {"name": "s1", "scenes": ["dining"], "redirect_url": "not a url"},
            "redirect_url: Input should be a valid URL",
        ),
        (
            ["s1", "--scenes", "dining", "--title", "t" * 201],
            {"name": "s1", "scenes": ["dining"], "title": "t" * 201},
            "title: String should have at most 200 characters",
        ),
    ],
)
def test_create_refuses_what_rest_refuses_and_stores_nothing(
    cli_env, client: TestClient, admin: dict, capsys, argv: list[str], body: dict, message: str
) -> None:
    assert main(["studies", "create", *argv]) == 2
    assert message in capsys.readouterr().err
    assert client.post("/api/studies", json=body, headers=admin).status_code == 422
    assert studies(client, admin) == []


def test_create_refuses_a_name_taken_and_unreadable_files(
    cli_env, client: TestClient, admin: dict, tmp_path: Path, capsys
) -> None:
    assert main(["studies", "create", "pilot", "--scenes", "dining"]) == 0
    assert main(["studies", "create", "pilot", "--scenes", "office"]) == 2
    assert "a study named 'pilot' already exists" in capsys.readouterr().err
    assert main(["studies", "create", "other", "--scenes", "dining", "--consent", str(tmp_path / "missing.md")]) == 2
    assert f"--consent {tmp_path / 'missing.md'}: cannot read file" in capsys.readouterr().err
    (tmp_path / "list.yaml").write_text("- just\n- a list\n")
    assert main(["studies", "create", "--from", str(tmp_path / "list.yaml")]) == 2
    assert "expected a mapping of study fields" in capsys.readouterr().err
    assert studies(client, admin) == ["pilot"]


def test_update_and_close(cli_env, client: TestClient, admin: dict, capsys) -> None:
    assert main(["studies", "create", "pilot", "--scenes", "dining", "--completion-code", "C0DE"]) == 0
    assert main(["studies", "update", "pilot", "--title", "Renamed", "--scenes", "office,dining", "--clear-completion-code"]) == 0
    rest = client.get("/api/studies/pilot", headers=admin).json()
    assert (rest["title"], rest["scenes"], rest["completion_code"]) == ("Renamed", ["office", "dining"], None)
    assert main(["studies", "update", "pilot"]) == 2
    assert "nothing to change" in capsys.readouterr().err
    enrol(client, "pilot", "P1")
    assert main(["studies", "update", "pilot", "--scenes", "dining"]) == 2
    assert "cannot change once participants have enrolled" in capsys.readouterr().err
    assert main(["studies", "close", "pilot"]) == 0
    assert client.post("/api/studies/pilot/enrol", json={"consent": True}).status_code == 409
    assert main(["studies", "update", "pilot", "--status", "open"]) == 0
    assert client.post("/api/studies/pilot/enrol", json={"consent": True}).status_code == 201
    assert main(["studies", "close", "nosuch"]) == 2
    assert "no study named 'nosuch'" in capsys.readouterr().err


def test_a_study_of_folder_scenes(cli_env, client: TestClient, admin: dict, tmp_path: Path, monkeypatch, capsys) -> None:
    write_scene(tmp_path / "lab", "kitchen")
    assert main(["studies", "create", "lab", "--scenes", "kitchen"]) == 2
    assert "scene 'kitchen' is not in the catalogue" in capsys.readouterr().err
    monkeypatch.setenv("TIDYSIM_SCENE_DIRS", str(tmp_path / "lab"))
    get_settings.cache_clear()
    assert main(["studies", "create", "lab", "--scenes", "kitchen,dining"]) == 0
    assert client.get("/api/studies/lab", headers=admin).json()["scenes"] == ["kitchen", "dining"]
    assert main(["studies"]) == 0 and "lab" in capsys.readouterr().out


def test_listing_studies_where_there_is_no_database_says_so_and_creates_none(tmp_path: Path, monkeypatch, capsys) -> None:
    missing = tmp_path / "elsewhere" / "tidysim.db"
    monkeypatch.setenv("TIDYSIM_DATABASE_URL", f"sqlite:///{missing}")
    get_settings.cache_clear()
    try:
        for argv in (["studies"], ["studies", "list"], ["studies", "show", "kitchen"], ["studies", "close", "kitchen"]):
            assert main(argv) == 2, argv
            assert f"no database at {missing}" in capsys.readouterr().err
        assert not missing.exists() and not missing.parent.exists()
    finally:
        get_settings.cache_clear()


def test_ask_for_computer_is_set_shown_exported_and_imported(cli_env, client: TestClient, admin: dict, capsys) -> None:
    """The study setting "ask for a computer": off by default; on and off from the CLI and REST;
    shown by `studies show`, sent to the landing page, kept by export and import."""
    assert main(["studies", "create", "lab", "--scenes", "dining", "--ask-for-computer"]) == 0
    assert client.get("/api/studies/lab", headers=admin).json()["ask_for_computer"] is True
    assert main(["studies", "show", "lab"]) == 0
    assert "devices:         computers only" in capsys.readouterr().out
    assert '"ask_for_computer": true' in client.get("/study/lab").text  # the landing page's config

    exported = client.get("/api/studies/lab/export", headers=admin).json()
    assert exported["study"]["ask_for_computer"] is True
    assert client.post("/api/studies/copy/import", json=exported, headers=admin).status_code == 201
    assert client.get("/api/studies/copy", headers=admin).json()["ask_for_computer"] is True

    assert main(["studies", "update", "lab", "--no-ask-for-computer"]) == 0
    assert "devices:         any" in capsys.readouterr().out
    assert client.get("/api/studies/lab", headers=admin).json()["ask_for_computer"] is False
    assert client.get("/api/studies/lab/export", headers=admin).json()["study"]["ask_for_computer"] is False
    assert '"ask_for_computer": false' in client.get("/study/lab").text

    r = client.patch("/api/studies/lab", json={"ask_for_computer": True}, headers=admin)
    assert r.status_code == 200 and r.json()["ask_for_computer"] is True
    for value in (None, "yes", 1):  # no null, no coerced values: a 422 naming the field, nothing changed
        r = client.patch("/api/studies/lab", json={"ask_for_computer": value}, headers=admin)
        assert r.status_code == 422 and "ask_for_computer" in r.text, (value, r.text)
    assert client.get("/api/studies/lab", headers=admin).json()["ask_for_computer"] is True

    r = client.post("/api/studies", json={"name": "plain", "scenes": ["dining"]}, headers=admin)
    assert r.status_code == 201 and r.json()["ask_for_computer"] is False
    r = client.post("/api/studies", json={"name": "desk", "scenes": ["dining"], "ask_for_computer": True}, headers=admin)
    assert r.status_code == 201 and r.json()["ask_for_computer"] is True
    assert main(["studies", "show", "plain"]) == 0
    assert "devices:         any" in capsys.readouterr().out
