"""The dashboard's REST endpoints (server/summaries.py, server/api/dashboard.py): study summary,
paged participant list, one participant's arrangements, a scene's overlay, scoped keys, and the
page itself. On SQLite and PostgreSQL (the aggregates are SQL)."""

from __future__ import annotations

import json
from datetime import datetime, timedelta, timezone
from urllib.parse import parse_qs, unquote, urlsplit

import numpy as np
from fastapi.testclient import TestClient
from sqlalchemy import select, text, update

from server import crud
from server import models as m
from server.cli import main
from server.config import Settings
from server.db import session_scope
from tests.kit.api import bearer

T0 = datetime(2026, 3, 2, 9, 0, tzinfo=timezone.utc)


def minutes(n: float) -> timedelta:
    return timedelta(minutes=n)


def enrol(client: TestClient, study: str, external_id: str) -> tuple[str, dict]:
    answer = client.post(f"/api/studies/{study}/enrol", json={"external_id": external_id, "consent": True})
    assert answer.status_code == 201, answer.text
    return answer.json()["participant_id"], bearer(answer.json()["token"])


def placements_of(scene: dict, dx: float) -> list[dict]:
    return [
        {"object": o["id"], "x": round(-0.3 + 0.05 * i + dx, 3), "y": 0.05, "yaw": 0.5} for i, o in enumerate(scene["objects"])
    ]


def submit_next(client: TestClient, token: dict, dx: float) -> str:
    scene = client.get("/api/participant/scenes/next", headers=token).json()["scene"]
    answer = client.post(
        f"/api/participant/scenes/{scene['id']}/submit", json={"seq": 1, "placements": placements_of(scene, dx)}, headers=token
    )
    assert answer.status_code == 200, answer.text
    return scene["id"]


def people(client: TestClient, study: str) -> dict[str, str]:
    """Four participants of the two-scene study: a finished, one stopped after scene 1, one at
    scene 1 with a draft, one who has only enrolled. Returns external id -> participant id."""
    ids = {}
    for n, ext in enumerate(["done", "half", "draft", "new"]):
        pid, token = enrol(client, study, ext)
        ids[ext] = pid
        if ext in ("done", "half"):
            submit_next(client, token, dx=0.01 * n)
        if ext == "done":
            submit_next(client, token, dx=0.01 * n)
            assert client.post("/api/participant/finish", headers=token).status_code == 200
        if ext == "draft":
            scene = client.get("/api/participant/scenes/next", headers=token).json()["scene"]
            client.put(
                f"/api/participant/scenes/{scene['id']}/draft",
                json={"seq": 1, "placements": placements_of(scene, 0.0)[:2]},
                headers=token,
            )
    return ids


def set_times(
    settings: Settings, ids: dict[str, str], started: dict[str, timedelta], saved: dict[tuple[str, int], timedelta]
) -> None:
    """Put enrolment and save times where the test wants them (scene position -> offset from T0)."""
    with session_scope(settings) as session:
        for ext, offset in started.items():
            session.execute(update(m.ParticipantRow).where(m.ParticipantRow.public_id == ids[ext]).values(started_at=T0 + offset))
        for (ext, position), offset in saved.items():
            participant = session.query(m.ParticipantRow).filter_by(public_id=ids[ext]).one()
            scene_pk = participant.study.scene_links[position].scene_pk
            session.execute(
                update(m.ArrangementRow)
                .where(m.ArrangementRow.participant_id == participant.id, m.ArrangementRow.scene_pk == scene_pk)
                .values(updated_at=T0 + offset)
            )


def test_the_summary_counts_progress_times_and_drop_out_in_sql(
    client: TestClient, admin: dict, study: str, settings: Settings
) -> None:
    ids = people(client, study)
    # done: enrolled at 0, scene 1 at 3 min, scene 2 at 10 min; half: enrolled at 0, scene 1 at 5 min.
    set_times(
        settings,
        ids,
        {"done": minutes(0), "half": minutes(0), "draft": minutes(1), "new": minutes(2)},
        {("done", 0): minutes(3), ("done", 1): minutes(10), ("half", 0): minutes(5), ("draft", 0): minutes(1)},
    )
    summary = client.get(f"/api/studies/{study}/summary", headers=admin, params={"idle_minutes": 60})
    assert summary.status_code == 200, summary.text
    s = summary.json()
    assert (s["enrolled"], s["consented"], s["finished"]) == (4, 4, 1)
    assert s["by_state"] == {"finished": 1, "started": 3}
    first, second = s["scenes"]
    assert (first["scene"], first["submitted"], first["drafts"]) == ("abstract_1", 2, 1)
    assert (second["scene"], second["submitted"], second["drafts"]) == ("dining", 1, 0)
    assert first["median_seconds"] == 240.0  # 3 and 5 minutes
    assert second["median_seconds"] == 420.0  # 10 - 3 minutes
    # Not past scene 1: draft and new; not past scene 2: half. All idle since 2026 (an hour is long past).
    assert (first["stopped_here"], first["dropped_here"]) == (2, 2)
    assert (second["stopped_here"], second["dropped_here"]) == (1, 1)
    assert s["enrolment"][-1]["total_enrolled"] == 4 and s["enrolment"][-1]["total_finished"] == 1
    assert sum(b["enrolled"] for b in s["enrolment"]) == 4


def test_recent_activity_is_in_progress_not_dropped(client: TestClient, admin: dict, study: str) -> None:
    people(client, study)
    first, second = client.get(f"/api/studies/{study}/summary", headers=admin).json()["scenes"]
    assert (first["stopped_here"], first["dropped_here"], second["stopped_here"], second["dropped_here"]) == (2, 0, 1, 0)


def test_the_participant_list_pages_and_searches_on_the_server(client: TestClient, admin: dict, study: str) -> None:
    ids = people(client, study)
    everyone = client.get(f"/api/studies/{study}/participants", headers=admin)
    assert everyone.headers["X-Total-Count"] == "4"
    assert [p["external_id"] for p in everyone.json()] == ["done", "half", "draft", "new"]
    page = client.get(f"/api/studies/{study}/participants", headers=admin, params={"offset": 1, "limit": 2})
    assert page.headers["X-Total-Count"] == "4" and [p["external_id"] for p in page.json()] == ["half", "draft"]
    found = client.get(f"/api/studies/{study}/participants", headers=admin, params={"q": "HAL"})
    assert found.headers["X-Total-Count"] == "1" and found.json()[0]["participant_id"] == ids["half"]
    by_id = client.get(f"/api/studies/{study}/participants", headers=admin, params={"q": ids["new"][2:]})
    assert [p["external_id"] for p in by_id.json()] == ["new"]
    assert client.get(f"/api/studies/{study}/participants", headers=admin, params={"q": "%"}).headers["X-Total-Count"] == "0"
    finished = client.get(f"/api/studies/{study}/participants", headers=admin, params={"state": "finished"}).json()
    assert [(p["external_id"], p["scenes_submitted"]) for p in finished] == [("done", 2)]
    rows = {p["external_id"]: p for p in everyone.json()}
    assert rows["new"]["last_saved_at"] is None and rows["half"]["last_saved_at"] is not None
    assert client.get(f"/api/studies/{study}/participants", headers=admin, params={"limit": 0}).status_code == 422


def test_one_participants_arrangements(client: TestClient, admin: dict, study: str) -> None:
    ids = people(client, study)
    detail = client.get(f"/api/studies/{study}/participants/{ids['done']}", headers=admin)
    assert detail.status_code == 200, detail.text
    body = detail.json()
    assert body["participant"]["external_id"] == "done"
    assert [(a["scene"], a["state"]) for a in body["arrangements"]] == [("abstract_1", "submitted"), ("dining", "submitted")]
    assert all(p["yaw"] == 0.5 for a in body["arrangements"] for p in a["placements"])
    assert client.get(f"/api/studies/{study}/participants/p_nobody", headers=admin).status_code == 404
    scenes = client.get(f"/api/studies/{study}/scenes", headers=admin).json()
    assert [s["id"] for s in scenes] == ["abstract_1", "dining"] and scenes[0]["objects"][0]["size"]


def test_the_overlay_has_a_point_per_participant_per_object_means_and_ideals(
    client: TestClient, admin: dict, study: str, settings: Settings
) -> None:
    ids = people(client, study)
    truth_dir = settings.data_dir / "truth"
    truth_dir.mkdir(parents=True)
    ideal = [{"object": "box_red_s", "x": 0.1, "y": -0.1, "yaw": 0.0}]
    (truth_dir / f"{study}.json").write_text(
        json.dumps(
            {
                "format": "tidysim-truth",
                "version": 2,
                "study": study,
                "participants": [
                    {"participant_id": ids["done"], "ideal": {"abstract_1": ideal}},
                    {"external_id": "half", "ideal": {"abstract_1": ideal}},
                ],
            }
        )
    )
    answer = client.get(f"/api/studies/{study}/scenes/abstract_1/overlay", headers=admin)
    assert answer.status_code == 200, answer.text
    overlay = answer.json()
    assert overlay["participants"] == 2 and overlay["has_ideals"]
    scene_objects = [o["id"] for o in overlay["scene"]["objects"]]
    assert [o["object"] for o in overlay["objects"]] == scene_objects
    for i, o in enumerate(overlay["objects"]):
        assert sorted(o["participants"]) == sorted([ids["done"], ids["half"]])
        expected_x = [round(-0.3 + 0.05 * i + dx, 3) for dx in (0.0, 0.01)]
        assert np.allclose(sorted(o["x"]), expected_x) and o["mean"] == [round(float(np.mean(expected_x)), 4), 0.05, 0.5]
    red = next(o for o in overlay["objects"] if o["object"] == "box_red_s")
    assert red["ideal_x"] == [0.1, 0.1] and red["ideal_mean"] == [0.1, -0.1, 0.0]
    with_drafts = client.get(f"/api/studies/{study}/scenes/abstract_1/overlay", headers=admin, params={"drafts": True}).json()
    assert (
        with_drafts["participants"] == 3 and len(with_drafts["objects"][0]["x"]) == 3 and len(with_drafts["objects"][5]["x"]) == 2
    )
    assert client.get(f"/api/studies/{study}/scenes/office/overlay", headers=admin).status_code == 404


def test_a_scoped_key_reaches_only_its_studies(client: TestClient, admin: dict, study: str, settings: Settings) -> None:
    ids = people(client, study)
    with session_scope(settings) as session:
        other = bearer(crud.create_api_key(session, "other", ["other-study"]))
        own = bearer(crud.create_api_key(session, "own", [study]))
    for path in (
        f"/api/studies/{study}/summary",
        f"/api/studies/{study}/scenes",
        f"/api/studies/{study}/participants/{ids['done']}",
        f"/api/studies/{study}/scenes/dining/overlay",
    ):
        assert client.get(path, headers=other).status_code == 404, path
        assert client.get(path, headers=own).status_code == 200, path
        assert client.get(path).status_code == 401, path


def test_the_page_and_its_libraries_are_served_with_a_script_policy(client: TestClient) -> None:
    page = client.get("/dashboard")
    assert page.status_code == 200 and 'src="/dashboard/app.js"' in page.text
    assert "script-src 'self'" in page.headers["Content-Security-Policy"]
    assert client.get("/dashboard/app.js").headers["content-type"].startswith("text/javascript")
    assert client.get("/static/vendor/chart.js/chart.umd.min.js").status_code == 200
    for outside in ("/dashboard/..%2F..%2Fserver%2Fconfig.py", "/static/vendor/../../server/config.py", "/dashboard/nothing.js"):
        assert client.get(outside).status_code == 404, outside


def test_a_preview_ticket_shows_one_arrangement_once(client: TestClient, admin: dict, study: str, settings: Settings) -> None:
    ids = people(client, study)
    preview = f"/api/studies/{study}/participants/{ids['half']}/preview"
    issued = client.post(preview, json={"scene": "abstract_1"}, headers=admin)
    assert issued.status_code == 201, issued.text
    websocket = unquote(parse_qs(urlsplit(issued.json()["url"]).query)["websocket"][0])
    ticket = parse_qs(urlsplit(websocket).query)["preview"][0]
    shown = client.post("/api/preview/redeem", json={"ticket": ticket})
    assert shown.status_code == 200, shown.text
    body = shown.json()
    assert (body["study"], body["participant_id"], body["scene"]["id"]) == (study, ids["half"], "abstract_1")
    assert body["arrangement"]["state"] == "submitted" and len(body["arrangement"]["placements"]) == len(body["scene"]["objects"])
    assert "token" not in body and ticket not in shown.text
    assert client.post("/api/preview/redeem", json={"ticket": ticket}).status_code == 404  # one-time
    # No arrangement of a scene not yet saved; another study's key, a missing key: as if absent.
    assert client.post(preview, json={"scene": "dining"}, headers=admin).status_code == 404
    with session_scope(settings) as session:
        other = bearer(crud.create_api_key(session, "other", ["other-study"]))
    assert client.post(preview, json={"scene": "abstract_1"}, headers=other).status_code == 404
    assert client.post(preview, json={"scene": "abstract_1"}).status_code == 401
    # A preview ticket is no participant ticket, and the reverse.
    again = client.post(preview, json={"scene": "abstract_1"}, headers=admin).json()["url"]
    ticket = parse_qs(urlsplit(unquote(parse_qs(urlsplit(again).query)["websocket"][0])).query)["preview"][0]
    assert client.post("/api/handoff/redeem", json={"kind": "participant", "ticket": ticket}).status_code == 404
    assert client.post("/api/preview/redeem", json={"ticket": ticket}).status_code == 200


# --- sorting and exporting a selection --------------------------------------------------------

SORTED_BY = {  # the API's `sort` -> the ORDER BY expression of the test's own query
    "participant_id": "p.public_id",
    "external_id": "p.external_id",
    "state": "p.state",
    "started_at": "p.started_at",
    "finished_at": "p.finished_at",
    "last_saved_at": "a.last_saved",
    "scenes_submitted": "COALESCE(a.submitted, 0)",
}


def sql_order(settings: Settings, study: str, sort: str, descending: bool) -> list[str]:
    """Participant ids in the order of the database's own ORDER BY on the column (missing values
    last, ties in enrolment order)."""

    taken = (
        "julianday(p.finished_at) - julianday(p.started_at)"
        if settings.database_url.startswith("sqlite")
        else "EXTRACT(EPOCH FROM p.finished_at - p.started_at)"
    )
    expression = SORTED_BY.get(sort, taken)
    query = text(f"""
        SELECT p.public_id FROM participants p JOIN studies s ON s.id = p.study_id
        LEFT JOIN (SELECT participant_id, SUM(CASE WHEN state = 'submitted' THEN 1 ELSE 0 END) AS submitted,
                          MAX(CASE WHEN revision > 0 THEN updated_at END) AS last_saved
                   FROM arrangements GROUP BY participant_id) a ON a.participant_id = p.id
        WHERE s.name = :study ORDER BY {expression} {"DESC" if descending else "ASC"} NULLS LAST, p.id""")
    with session_scope(settings) as session:
        return list(session.scalars(query, {"study": study}))


def varied_people(client: TestClient, study: str, settings: Settings) -> dict[str, str]:
    """people() and three more (no external id, mixed case), with times and states that tie and
    differ: external id -> participant id (None's under 'none-1', 'none-2')."""
    ids = people(client, study)
    ids["Alpha"] = enrol(client, study, "Alpha")[0]
    for name in ("none-1", "none-2"):
        answer = client.post(f"/api/studies/{study}/enrol", json={"consent": True})
        ids[name] = answer.json()["participant_id"]
    set_times(
        settings,
        ids,
        {
            "done": minutes(0),
            "half": minutes(4),
            "draft": minutes(1),
            "new": minutes(4),
            "Alpha": minutes(2),
            "none-1": minutes(3),
            "none-2": minutes(1),
        },
        {("done", 0): minutes(3), ("done", 1): minutes(10), ("half", 0): minutes(5), ("draft", 0): minutes(1)},
    )
    with session_scope(settings) as session:
        finish = {"done": minutes(10), "Alpha": minutes(12), "none-1": minutes(11)}  # took 10, 10 (a tie) and 8 minutes
        for ext, at in finish.items():
            session.execute(
                update(m.ParticipantRow)
                .where(m.ParticipantRow.public_id == ids[ext])
                .values(state="finished", finished_at=T0 + at)
            )
        session.execute(update(m.ParticipantRow).where(m.ParticipantRow.public_id == ids["new"]).values(state="abandoned"))
    return ids


def test_the_participant_list_sorts_by_every_column_as_sql_does(
    client: TestClient, admin: dict, study: str, settings: Settings
) -> None:
    varied_people(client, study, settings)
    url = f"/api/studies/{study}/participants"
    for sort in [*SORTED_BY, "time_taken"]:
        for order in ("asc", "desc"):
            expected = sql_order(settings, study, sort, order == "desc")
            answer = client.get(url, headers=admin, params={"sort": sort, "order": order})
            assert answer.status_code == 200, answer.text
            assert [p["participant_id"] for p in answer.json()] == expected, (sort, order)
            # Pages of the sorted list are slices of the one order.
            paged = [
                p["participant_id"]
                for offset in (0, 3, 6)
                for p in client.get(
                    url, headers=admin, params={"sort": sort, "order": order, "offset": offset, "limit": 3}
                ).json()
            ]
            assert paged == expected, (sort, order)
    # The orders differ from enrolment order (the test's data would catch a sort left out).
    enrolment = [p["participant_id"] for p in client.get(url, headers=admin).json()]
    assert sql_order(settings, study, "time_taken", False) != enrolment != sql_order(settings, study, "state", True)
    assert client.get(url, headers=admin, params={"sort": "token_hash"}).status_code == 422
    assert client.get(url, headers=admin, params={"sort": "state", "order": "sideways"}).status_code == 422


def test_an_export_of_the_selected_equals_the_full_export_filtered(
    client: TestClient, admin: dict, study: str, settings: Settings
) -> None:
    ids = people(client, study)
    chosen = [ids["new"], ids["done"]]
    full = client.get(f"/api/studies/{study}/export", headers=admin).json()
    expected = {**full, "participants": [p for p in full["participants"] if p["id"] in chosen]}
    by_query = client.get(f"/api/studies/{study}/export", headers=admin, params={"participants": ",".join(chosen)})
    by_body = client.post(f"/api/studies/{study}/export", headers=admin, json={"participants": chosen})
    assert by_query.status_code == by_body.status_code == 200, (by_query.text, by_body.text)
    assert by_query.json() == by_body.json() == expected and len(expected["participants"]) == 2
    full_csv = client.get(f"/api/studies/{study}/export", headers=admin, params={"format": "csv"}).text.splitlines()
    selected_csv = client.post(
        f"/api/studies/{study}/export", headers=admin, json={"participants": chosen, "format": "csv"}
    ).text.splitlines()
    assert selected_csv == [full_csv[0], *(row for row in full_csv[1:] if row.split(",")[1] in chosen)] and len(selected_csv) > 1
    finished = client.post(f"/api/studies/{study}/export", headers=admin, json={"state": "finished"}).json()
    assert [p["id"] for p in finished["participants"]] == [ids["done"]]
    # An id not in the study is named, and nothing is exported or audited for it.
    with session_scope(settings) as session:
        exports_before = session.query(m.AuditEvent).filter(m.AuditEvent.action.like("export_%")).count()
    refused = client.post(f"/api/studies/{study}/export", headers=admin, json={"participants": [ids["done"], "p_nobody"]})
    assert (
        refused.status_code == 422
        and "p_nobody" in refused.text
        and refused.json()["detail"][0]["loc"] == ["body", "participants"]
    )
    assert client.get(f"/api/studies/{study}/export", headers=admin, params={"participants": "p_nobody"}).status_code == 422
    assert client.post(f"/api/studies/{study}/export", headers=admin, json={"participants": []}).status_code == 422
    with session_scope(settings) as session:
        assert session.query(m.AuditEvent).filter(m.AuditEvent.action.like("export_%")).count() == exports_before


def test_the_cli_exports_the_selected_participants(cli_env, client: TestClient, admin: dict, study: str, tmp_path) -> None:
    ids = people(client, study)
    out = tmp_path / "selected.json"
    assert main(["export", "--study", study, "--participants", f"{ids['half']},{ids['draft']}", "--out", str(out)]) == 0
    posted = client.post(f"/api/studies/{study}/export", headers=admin, json={"participants": [ids["draft"], ids["half"]]})
    assert out.read_text() == posted.text
    assert [p["external_id"] for p in json.loads(out.read_text())["participants"]] == ["half", "draft"]
    assert main(["export", "--study", study, "--participants", "p_nobody"]) == 2


# --- test runs ---------------------------------------------------------------------------------


def new_test_link(client: TestClient, study: str, key: dict) -> tuple[str, str]:
    """Try the study: the test run's id to be and its link's ticket."""

    made = client.post(f"/api/studies/{study}/test-runs", headers=key)
    assert made.status_code == 201, made.text
    link = urlsplit(made.json()["url"])
    assert link.path == f"/study/{study}" and set(parse_qs(link.query)) == {"test_run"}
    return made.json()["participant_id"], parse_qs(link.query)["test_run"][0]


def page_config(page: str) -> dict:
    """The landing page's configuration for static/study.js."""
    return json.loads(page.split('<script id="study-config" type="application/json">')[1].split("</script>")[0])


def start_test_run(client: TestClient, study: str, admin: dict) -> tuple[str, dict]:
    """Try the study as the browser does: the link's page shows the consent, agreeing enrols the
    test run. Its id and its token."""
    test_id, ticket = new_test_link(client, study, admin)
    page = client.get(f"/study/{study}", params={"test_run": ticket})
    assert page.status_code == 200 and page_config(page.text)["test_run"] is True, page.text
    enrolled = client.post(f"/api/studies/{study}/enrol", json={"consent": True, "test_run_ticket": ticket})
    assert enrolled.status_code == 201, enrolled.text
    assert enrolled.json()["participant_id"] == test_id
    return test_id, bearer(enrolled.json()["token"])


def test_a_test_run_is_marked_and_left_out_unless_asked_for(
    client: TestClient, admin: dict, study: str, settings: Settings
) -> None:
    ids = people(client, study)
    test_id, token = start_test_run(client, study, admin)
    assert client.get("/api/participant/me", headers=token).json()["participant_id"] == test_id
    submit_next(client, token, dx=0.2)
    submit_next(client, token, dx=0.2)
    assert client.post("/api/participant/finish", headers=token).status_code == 200
    # Marked in the participant list, which shows everyone (or only / no test runs).
    listed = {p["participant_id"]: p["test_run"] for p in client.get(f"/api/studies/{study}/participants", headers=admin).json()}
    assert listed == {**{pid: False for pid in ids.values()}, test_id: True}
    only = client.get(f"/api/studies/{study}/participants", headers=admin, params={"test_run": True}).json()
    assert [p["participant_id"] for p in only] == [test_id]
    # The summary, the overlay and the export leave it out ...
    summary = client.get(f"/api/studies/{study}/summary", headers=admin).json()
    assert (summary["enrolled"], summary["finished"], summary["test_runs"], summary["tests_included"]) == (4, 1, 1, False)
    assert [s["submitted"] for s in summary["scenes"]] == [2, 1]
    overlay = client.get(f"/api/studies/{study}/scenes/abstract_1/overlay", headers=admin).json()
    assert overlay["participants"] == 2 and test_id not in overlay["objects"][0]["participants"]
    exported = client.get(f"/api/studies/{study}/export", headers=admin).json()
    assert test_id not in {p["id"] for p in exported["participants"]} and len(exported["participants"]) == 4
    assert test_id not in client.get(f"/api/studies/{study}/export", headers=admin, params={"format": "csv"}).text
    # ... and take it in when asked.
    summary = client.get(f"/api/studies/{study}/summary", headers=admin, params={"include_tests": True}).json()
    assert (summary["enrolled"], summary["finished"], summary["tests_included"]) == (5, 2, True)
    assert [s["submitted"] for s in summary["scenes"]] == [3, 2]
    overlay = client.get(f"/api/studies/{study}/scenes/abstract_1/overlay", headers=admin, params={"include_tests": True}).json()
    assert overlay["participants"] == 3 and test_id in overlay["objects"][0]["participants"]
    with_tests = client.get(f"/api/studies/{study}/export", headers=admin, params={"include_tests": True}).json()
    assert {p["id"]: p["test_run"] for p in with_tests["participants"]} == {**{pid: False for pid in ids.values()}, test_id: True}
    assert with_tests["participants"][:4] == exported["participants"]
    # Named in a selection, a test run needs include_tests too.
    refused = client.post(f"/api/studies/{study}/export", headers=admin, json={"participants": [test_id]})
    assert refused.status_code == 422 and test_id in refused.text and "test run" in refused.text
    chosen = client.post(
        f"/api/studies/{study}/export", headers=admin, json={"participants": [test_id], "include_tests": True}
    ).json()
    assert [p["id"] for p in chosen["participants"]] == [test_id]
    # Deleted as any participant.
    assert client.delete(f"/api/studies/{study}/participants/{test_id}", headers=admin).status_code == 204
    assert client.get(f"/api/studies/{study}/export", headers=admin, params={"include_tests": True}).json() == exported


def test_the_studies_list_counts_participants_without_test_runs(
    client: TestClient, admin: dict, study: str, settings: Settings, cli_env, capsys
) -> None:
    other = client.post("/api/studies", json={"name": "counted-other", "scenes": ["office"]}, headers=admin).json()
    assert (other["participants"], other["test_runs"]) == (0, 0)
    ids = people(client, study)
    test_id, token = start_test_run(client, study, admin)
    submit_next(client, token, dx=0.2)
    start_test_run(client, study, admin)
    enrol(client, "counted-other", "solo")
    listed = {s["name"]: (s["participants"], s["test_runs"]) for s in client.get("/api/studies", headers=admin).json()}
    assert listed == {study: (4, 2), "counted-other": (1, 0)}
    one = client.get(f"/api/studies/{study}", headers=admin).json()
    assert (one["participants"], one["test_runs"]) == (4, 2)
    # Every other figure of the study leaves them out too: its summary, its consent versions ...
    summary = client.get(f"/api/studies/{study}/summary", headers=admin).json()
    assert (summary["enrolled"], summary["consented"], summary["test_runs"]) == (4, 4, 2)
    assert sum(summary["by_state"].values()) == 4 and [s["submitted"] for s in summary["scenes"]] == [2, 1]
    assert sum(b["enrolled"] for b in summary["enrolment"]) == 4 and summary["enrolment"][-1]["total_enrolled"] == 4
    assert sum(s["stopped_here"] for s in summary["scenes"]) == 3  # half, draft, new: not the test runs
    assert [v["participants"] for v in client.get(f"/api/studies/{study}/consent-versions", headers=admin).json()] == [4]
    # ... and the CLI's list.
    capsys.readouterr()
    assert main(["studies", "list"]) == 0
    line = next(row for row in capsys.readouterr().out.splitlines() if row.startswith(study + " "))
    assert "    4 participants" in line
    # Deleting the test runs leaves the participants as they were.
    for run in client.get(f"/api/studies/{study}/participants", headers=admin, params={"test_run": True}).json():
        assert client.delete(f"/api/studies/{study}/participants/{run['participant_id']}", headers=admin).status_code == 204
    one = client.get(f"/api/studies/{study}", headers=admin).json()
    assert (one["participants"], one["test_runs"]) == (len(ids), 0) and test_id


def test_a_study_not_open_is_tried_with_its_consent_and_refuses_participants(
    client: TestClient, admin: dict, study: str, settings: Settings
) -> None:
    consent = "We keep your arrangements."
    patched = client.patch(f"/api/studies/{study}", json={"status": "closed", "consent_text": consent}, headers=admin)
    assert patched.status_code == 200
    # Participants are refused: the link shows "Study closed", an enrolment is a 409.
    closed = client.get(f"/study/{study}")
    assert closed.status_code == 410 and "Study closed" in closed.text and consent not in closed.text
    assert page_config(closed.text)["closed"] is True  # static/study.js goes on only for a test run it holds
    refused = client.post(f"/api/studies/{study}/enrol", json={"consent": True})
    assert refused.status_code == 409 and "closed" in refused.json()["detail"]
    # A key of another study does not reach it; a key of this study (which may edit it) tries it.
    with session_scope(settings) as session:
        other = bearer(crud.create_api_key(session, "other", ["not-this-one"]))
        own = bearer(crud.create_api_key(session, "own", [study]))
    assert client.post(f"/api/studies/{study}/test-runs", headers=other).status_code == 404
    test_id, ticket = new_test_link(client, study, own)
    # The test link shows the study as a participant sees it, consent first; nothing is stored yet.
    page = client.get(f"/study/{study}", params={"test_run": ticket})
    assert page.status_code == 200, page.text
    config = page_config(page.text)
    assert (config["test_run"], config["consent_text"], config["consent_version"]) == (True, consent, 2)
    assert client.get(f"/api/studies/{study}/participants", headers=admin).json() == []
    # Agreeing to a consent that changed since is refused as for anyone, and leaves the link usable.
    stale = client.post(f"/api/studies/{study}/enrol", json={"consent": True, "consent_version": 1, "test_run_ticket": ticket})
    assert stale.status_code == 409 and "read it again" in stale.json()["detail"]
    enrolled = client.post(f"/api/studies/{study}/enrol", json={"consent": True, "consent_version": 2, "test_run_ticket": ticket})
    assert enrolled.status_code == 201 and enrolled.json()["participant_id"] == test_id, enrolled.text
    token = bearer(enrolled.json()["token"])
    assert client.get("/api/participant/me", headers=token).json()["test_run"] is True
    listed = client.get(f"/api/studies/{study}/participants", headers=admin).json()
    assert [(p["participant_id"], p["test_run"]) for p in listed] == [(test_id, True)]
    with session_scope(settings) as session:
        stored = session.scalar(select(m.ParticipantRow).where(m.ParticipantRow.public_id == test_id))
        assert (stored.consent_version, stored.external_id, stored.simulated) == (2, None, False)
    # The test run goes through the study; the link is used up (an enrolment, a page saying so).
    submit_next(client, token, dx=0.1)
    submit_next(client, token, dx=0.1)
    assert client.post("/api/participant/finish", headers=token).status_code == 200
    again = client.post(f"/api/studies/{study}/enrol", json={"consent": True, "test_run_ticket": ticket})
    assert again.status_code == 404 and "Try the study" in again.json()["detail"]
    used = client.get(f"/study/{study}", params={"test_run": ticket})
    assert used.status_code == 404 and "This test link cannot be used" in used.text and consent not in used.text
    # A made-up ticket is no way in either, and participants are still refused.
    assert client.get(f"/study/{study}", params={"test_run": "x" * 32}).status_code == 404
    assert client.post(f"/api/studies/{study}/enrol", json={"consent": True, "test_run_ticket": "x" * 32}).status_code == 404
    assert client.post(f"/api/studies/{study}/enrol", json={"consent": True}).status_code == 409
    assert client.get(f"/study/{study}").status_code == 410
    summary = client.get(f"/api/studies/{study}/summary", headers=admin).json()
    assert (summary["enrolled"], summary["test_runs"]) == (0, 1)
    assert client.get(f"/api/studies/{study}", headers=admin).json()["test_runs"] == 1


def test_a_test_link_opens_only_its_own_study(client: TestClient, admin: dict, study: str) -> None:
    assert client.post("/api/studies", json={"name": "tried-other", "scenes": ["office"]}, headers=admin).status_code == 201
    _, ticket = new_test_link(client, study, admin)
    assert client.get("/study/tried-other", params={"test_run": ticket}).status_code == 404
    wrong = client.post("/api/studies/tried-other/enrol", json={"consent": True, "test_run_ticket": ticket})
    assert wrong.status_code == 404
    assert client.get("/api/studies/tried-other/participants", headers=admin).json() == []
    # Declining stores nothing: the link still enrols once agreed to, in its own study.
    tried = client.post(f"/api/studies/{study}/enrol", json={"consent": True, "test_run_ticket": ticket})
    assert (
        tried.status_code == 201 and client.get("/api/participant/me", headers=bearer(tried.json()["token"])).json()["test_run"]
    )
    _, real = enrol(client, study, "real")
    assert client.get("/api/participant/me", headers=real).json()["test_run"] is False


# --- consent versions ------------------------------------------------------------------------


def test_editing_the_consent_makes_a_version_and_the_export_carries_each_participants(
    client: TestClient, admin: dict, study: str, settings: Settings
) -> None:
    first = client.patch(f"/api/studies/{study}", json={"consent_text": "We keep your arrangements."}, headers=admin).json()
    alice, _ = enrol(client, study, "alice")
    edited = client.patch(
        f"/api/studies/{study}", json={"consent_text": "We keep your arrangements and your Prolific id."}, headers=admin
    ).json()
    assert (first["consent_version"], edited["consent_version"]) == (2, 3)  # 1: the study's empty consent at creation
    # Saving other fields, or the same text again, makes no new version.
    again = client.patch(
        f"/api/studies/{study}", json={"consent_text": edited["consent_text"], "completion_code": "NEW1"}, headers=admin
    )
    assert again.json()["consent_version"] == 3 and again.json()["completion_code"] == "NEW1"
    bob, _ = enrol(client, study, "bob")
    # A page showing the old text cannot enrol: the participant reads the new one first.
    stale = client.post(f"/api/studies/{study}/enrol", json={"external_id": "carol", "consent": True, "consent_version": 2})
    assert stale.status_code == 409 and "read it again" in stale.json()["detail"]
    current = client.post(f"/api/studies/{study}/enrol", json={"external_id": "dave", "consent": True, "consent_version": 3})
    assert current.status_code == 201, current.text
    exported = client.get(f"/api/studies/{study}/export", headers=admin).json()
    assert {p["external_id"]: p["consent_version"] for p in exported["participants"]} == {"alice": 2, "bob": 3, "dave": 3}
    assert [(c["version"], c["text"]) for c in exported["study"]["consent_versions"]] == [
        (1, ""),
        (2, "We keep your arrangements."),
        (3, "We keep your arrangements and your Prolific id."),
    ]
    # no placements yet: the header only
    rows = client.get(f"/api/studies/{study}/export", headers=admin, params={"format": "csv"}).text
    assert rows.splitlines()[0].endswith(",test_run,consent_version")
    versions = client.get(f"/api/studies/{study}/consent-versions", headers=admin).json()
    assert [(v["version"], v["participants"]) for v in versions] == [(1, 0), (2, 1), (3, 2)]
    listed = {
        p["external_id"]: p["consent_version"] for p in client.get(f"/api/studies/{study}/participants", headers=admin).json()
    }
    assert listed == {"alice": 2, "bob": 3, "dave": 3}
    # An import keeps the versions and who agreed to which.
    for p in exported["participants"]:
        p["id"] = p["id"].replace("p_", "q_")
    assert client.post("/api/studies/copy/import", json=exported, headers=admin).status_code == 201
    copied = client.get("/api/studies/copy/export", headers=admin).json()
    assert copied["study"]["consent_versions"] == exported["study"]["consent_versions"]
    assert copied["participants"] == exported["participants"]
    assert (
        client.get("/api/studies/copy", headers=admin).json()["consent_text"] == "We keep your arrangements and your Prolific id."
    )
    wrong = {**exported, "participants": [{**exported["participants"][0], "consent_version": 7}]}
    assert client.post("/api/studies/copy2/import", json=wrong, headers=admin).status_code == 422
