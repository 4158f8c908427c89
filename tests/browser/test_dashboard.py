"""The researcher dashboard in Chromium, on a 75-participant simulated study: what each page shows
equals the database, signed-out and scoped access see nothing else, no console errors."""

from __future__ import annotations

import json
from decimal import ROUND_HALF_UP, Decimal

import httpx
from playwright.sync_api import expect
from sqlalchemy import func, select

from server import crud
from server import models as m
from server.config import Settings
from server.db import session_scope
from tests.browser.dashboard import KEY_STORAGE, ConsoleErrors, chart_data, sign_in
from tests.kit.driver import HTTP_TIMEOUT, Stack, wait_until


# The tick labels Chart.js drew on a chart's x axis.
TICK_LABELS = "(s) => Chart.getChart(document.querySelector(s)).scales.x.ticks.map(t => String(t.label ?? ''))"


def table_idle(page) -> bool:
    """The participant table has its rows and no request of Grid.js is under way."""
    return (
        page.locator("#participants-table .gridjs-container").count() == 1
        and page.locator("#participants-table .gridjs-loading").count() == 0
    )


def time_taken(stack: Stack, study: str, participant_id: str) -> str:
    """A participant's time from enrolling to finishing, read from the database and written as
    the dashboard writes it (app.js formatSeconds, of whole milliseconds as JavaScript's Date)."""
    with session_scope(stack.settings) as session:
        started, finished = session.execute(
            select(m.ParticipantRow.started_at, m.ParticipantRow.finished_at)
            .join(m.Study)
            .where(m.Study.name == study, m.ParticipantRow.public_id == participant_id)
        ).one()
    if finished is None:
        return "–"

    def ms(moment) -> int:
        return int(moment.timestamp()) * 1000 + moment.microsecond // 1000

    def fixed(value: float, digits: int) -> str:
        """JavaScript's toFixed: an exact tie rounds up (Python's format rounds it to even)."""
        return str(Decimal(value).quantize(Decimal(1).scaleb(-digits), rounding=ROUND_HALF_UP))

    seconds = (ms(finished) - ms(started)) / 1000
    if seconds < 10:
        return f"{fixed(seconds, 1)} s"
    if seconds < 90:
        return f"{fixed(seconds, 0)} s"
    return f"{fixed(seconds / 60, 1)} min" if seconds < 5400 else f"{fixed(seconds / 3600, 1)} h"


def db_states(stack: Stack, study: str) -> dict[str, str]:
    """participant id -> state, read from the database itself."""
    with session_scope(stack.settings) as session:
        rows = session.execute(
            select(m.ParticipantRow.public_id, m.ParticipantRow.state).join(m.Study).where(m.Study.name == study)
        ).all()
    return dict(rows)


def test_signed_out_the_dashboard_shows_only_the_sign_in(page, stack: Stack, simulated_study) -> None:
    errors = ConsoleErrors(page)
    page.goto(f"{stack.api_url}/")  # the server's own address leads to the dashboard
    page.locator("#sign-in").wait_for()
    assert page.url == f"{stack.api_url}/dashboard"
    page.goto(f"{stack.api_url}/dashboard#/studies/{simulated_study.name}/participants")
    page.locator("#sign-in").wait_for()
    assert page.locator("#participants-table").count() == 0 and simulated_study.name not in page.locator("main").inner_text()
    sign_out = page.get_by_role("button", name="Sign out")
    expect(sign_out).to_be_hidden()  # signed out, there is nothing to sign out of
    page.fill("#key", "tsk_not-a-key")
    page.get_by_role("button", name="Sign in").click()
    page.locator("#sign-in-error", has_text="unknown or revoked").wait_for()
    assert page.evaluate(f"sessionStorage.getItem('{KEY_STORAGE}')") is None
    page.fill("#key", stack.researcher_key)
    page.get_by_role("button", name="Sign in").click()
    page.locator("#participants-total", has_text=f"{simulated_study.participants} matching").wait_for()
    # The key is in this tab's sessionStorage only: never a cookie or the address.
    assert page.evaluate(f"sessionStorage.getItem('{KEY_STORAGE}')") == stack.researcher_key
    assert page.context.cookies() == [] and stack.researcher_key not in page.url
    sign_out.click()
    page.locator("#sign-in").wait_for()
    expect(sign_out).to_be_hidden()
    assert page.evaluate(f"sessionStorage.getItem('{KEY_STORAGE}')") is None
    assert [e for e in errors if "401" not in e] == []


def test_the_study_overview_equals_the_database_and_refreshes_itself(page, stack: Stack, simulated_study) -> None:
    errors = sign_in(page, stack)
    page.locator(f"#studies tr[data-study='{simulated_study.name}'] a").click()
    page.locator("#stat-enrolled b").wait_for()
    states = db_states(stack, simulated_study.name)
    assert page.locator("#stat-enrolled b").inner_text() == str(len(states)) == "75"
    assert page.locator("#stat-finished b").inner_text() == str(sum(s == "finished" for s in states.values()))
    with session_scope(stack.settings) as session:
        study = crud.get_study(session, simulated_study.name)
        submitted = dict(
            session.execute(
                select(m.SceneDefinition.scene_id, func.count())
                .join(m.ArrangementRow, m.ArrangementRow.scene_pk == m.SceneDefinition.id)
                .join(m.ParticipantRow)
                .where(m.ParticipantRow.study_id == study.id, m.ArrangementRow.state == "submitted")
                .group_by(m.SceneDefinition.scene_id)
            ).all()
        )
    shown = {
        row.get_attribute("data-scene"): int(row.locator("td.submitted").inner_text())
        for row in page.locator("#scene-stats tbody tr").all()
    }
    assert shown == submitted and len(shown) == 4
    enrolled = chart_data(page, "#enrolment-chart")[0]["points"]
    assert enrolled[0][1] == 0 and enrolled[-1][1] == 75
    # Every tick of the time axis says something of its own (a simulated study enrols within
    # seconds: ticks a few seconds apart once all read the same minute).
    labels = [t for t in page.evaluate(TICK_LABELS, "#enrolment-chart") if t]
    assert len(labels) >= 2 and len(set(labels)) == len(labels), labels
    # Times name their zone (the browser's: UTC in these tests).
    expect(page.locator("#page p.muted", has_text="created")).to_contain_text("UTC")
    link = page.locator("#participant-link").inner_text()
    assert link.startswith(f"{stack.api_url}/study/{simulated_study.name}?PROLIFIC_PID={{{{%PROLIFIC_PID%}}}}")

    # A study that runs: the overview follows an enrolment without a reload.
    stack.create_study("dash-live", ["office"])
    page.goto(f"{stack.api_url}/dashboard#/studies/dash-live")
    page.locator("#stat-enrolled b", has_text="0").wait_for()
    response = httpx.post(f"{stack.api_url}/api/studies/dash-live/enrol", json={"consent": True}, timeout=HTTP_TIMEOUT)
    assert response.status_code == 201
    page.locator("#stat-enrolled b", has_text="1").wait_for(timeout=60_000)  # a poll or two, slow when busy
    page.get_by_role("button", name="Close enrolment").click()
    page.locator("#study-status", has_text="closed").wait_for()
    assert stack.http.get("/api/studies/dash-live").json()["status"] == "closed"
    assert errors == []


def test_a_study_is_created_and_edited_with_catalogue_scenes(page, stack: Stack) -> None:
    errors = sign_in(page, stack, hash_="#/new-study")
    page.locator("#study-form").wait_for()
    catalogue = {s["id"] for s in stack.http.get("/api/scenes").json()}
    assert {box.get_attribute("value") for box in page.locator("#scene-choices input").all()} == catalogue
    page.fill("#f-name", "Dash Form!")  # refused by the API's name pattern: said in words, not as a regex
    page.get_by_role("button", name="Create study").click()
    refusal = page.locator("#form-error", has_text="Name: use only lower-case letters, digits, - and _")
    refusal.wait_for()
    assert "^[" not in refusal.inner_text() and "pattern" not in refusal.inner_text()
    page.fill("#f-name", "dash-form")
    page.fill("#f-title", "Made in the dashboard")
    page.check("#scene-choices input[value='dining']")
    page.check("#scene-choices input[value='office']")
    page.fill("#f-consent_text", "We store how you arrange objects.")
    page.fill("#f-completion_code", "DASH42")
    page.check("#f-ask_for_computer")
    page.get_by_role("button", name="Create study").click()
    page.locator("#stat-enrolled").wait_for()
    stored = stack.http.get("/api/studies/dash-form").json()
    assert (stored["title"], stored["scenes"], stored["completion_code"]) == (
        "Made in the dashboard",
        ["dining", "office"],
        "DASH42",
    )
    assert stored["ask_for_computer"] is True
    page.get_by_role("link", name="Edit study").click()
    page.fill("#f-title", "Renamed")
    assert page.is_checked("#f-ask_for_computer")
    page.uncheck("#f-ask_for_computer")
    page.uncheck("#scene-choices input[value='dining']")
    page.fill("#f-redirect_url", "ftp://example.org/done")  # a URL the browser accepts, the API does not
    page.get_by_role("button", name="Save").click()
    page.locator("#form-error", has_text="Redirect URL").wait_for()  # the API's 422 names the field
    page.fill("#f-redirect_url", "https://app.prolific.com/submissions/complete?cc=DASH42")
    page.get_by_role("button", name="Save").click()
    page.locator("#stat-enrolled").wait_for()
    stored = stack.http.get("/api/studies/dash-form").json()
    assert (stored["title"], stored["scenes"]) == ("Renamed", ["office"]) and stored["redirect_url"].startswith(
        "https://app.prolific.com/"
    )
    assert stored["ask_for_computer"] is False
    assert [e for e in errors if "422" not in e] == []


def test_the_participant_table_pages_and_searches_as_the_database_says(page, stack: Stack, simulated_study) -> None:
    errors = sign_in(page, stack, hash_=f"#/studies/{simulated_study.name}/participants")
    states = db_states(stack, simulated_study.name)
    page.locator("#participants-total", has_text=f"{len(states)} matching").wait_for()

    def rows() -> dict[str, str]:
        cells = page.locator("#participants-table tbody tr").all()
        return {
            row.locator("td").nth(1).inner_text(): row.locator("td").nth(3).inner_text()
            for row in cells
            if row.locator("td").count() > 3  # not Grid.js's one-cell "no records" row
        }

    first = rows()
    assert len(first) == 25 and all(states[pid] == state for pid, state in first.items())
    # Time taken: enrolling to finishing, as the database has them ('–' until finished).
    taken = {
        row.locator("td").nth(1).inner_text(): row.locator("td").nth(7).inner_text()
        for row in page.locator("#participants-table tbody tr").all()
    }
    assert taken == {pid: time_taken(stack, simulated_study.name, pid) for pid in first}
    wait_until(lambda: table_idle(page), what="the table loaded")  # as a person waits before paging on
    page.get_by_role("button", name="Next").click()
    wait_until(lambda: set(rows()) and not set(rows()) & set(first), what="the second page")
    second = rows()
    assert len(second) == 25 and all(states[pid] == state for pid, state in second.items())
    # Filtered by state, from the second page: the first page of exactly the database's
    # participants in that state.
    for state in ("finished", "abandoned", "started"):
        wanted = {pid for pid, s in states.items() if s == state}
        page.select_option("#state-filter", state)
        page.locator("#participants-total", has_text=f"{len(wanted)} matching").wait_for()
        wait_until(
            lambda wanted=wanted: set(rows()) <= wanted and len(rows()) == min(len(wanted), 25),
            what=lambda state=state: f"the {state} participants: {rows()}",
        )
        assert set(rows().values()) <= {state}
        if len(wanted) > 25:
            wait_until(lambda: table_idle(page), what="the table loaded")
            page.get_by_role("button", name="Next").click()
            wait_until(
                lambda wanted=wanted: len(rows()) == min(len(wanted) - 25, 25) and set(rows()) <= wanted,
                what="the second page of the filter",
            )
    page.select_option("#state-filter", "")
    page.locator("#participants-total", has_text=f"{len(states)} matching").wait_for()
    page.fill(".gridjs-search-input", "sim-0007")
    page.locator("#participants-total", has_text="1 matching").wait_for()
    wait_until(lambda: len(rows()) == 1, what="one search result")
    assert page.locator("#participants-table tbody td").nth(2).inner_text() == "sim-0007"
    assert errors == []


def test_a_participants_arrangements_plots_and_3d_view(page, stack: Stack, simulated_study) -> None:
    participant = stack.http.get(f"/api/studies/{simulated_study.name}/participants", params={"q": "sim-0003"}).json()[0]
    detail = stack.http.get(f"/api/studies/{simulated_study.name}/participants/{participant['participant_id']}").json()
    errors = sign_in(page, stack, hash_=f"#/studies/{simulated_study.name}/participants")
    page.locator("#participants-table tbody tr").first.wait_for()
    page.goto(f"{stack.api_url}/dashboard#/studies/{simulated_study.name}/participants/{participant['participant_id']}")
    page.locator("#arrangement-plots canvas").first.wait_for()
    assert page.locator("#arrangement-plots figure").count() == len(detail["arrangements"]) == 4
    for arrangement in detail["arrangements"]:
        canvas = f"figure[data-scene='{arrangement['scene']}'] canvas"
        footprints = page.evaluate("(s) => Chart.getChart(document.querySelector(s)).options.plugins.footprints.items", canvas)
        placed = [p for p in arrangement["placements"] if p["placed"]]
        assert [(f["x"], f["y"], f["yaw"]) for f in footprints] == [(p["x"], p["y"], p["yaw"]) for p in placed]
    page.locator("figure[data-scene='office']").get_by_role("button", name="View in 3D").click()
    view = page.frame_locator("#preview-3d iframe")
    view.get_by_text("read-only").wait_for(timeout=60_000)
    assert "Office desk" in view.locator("body").inner_text()
    # The browser's Back leaves the participant's page, and its 3D view with it.
    page.go_back()
    page.locator("#participants-table tbody tr").first.wait_for()
    expect(page.locator("dialog")).to_have_count(0)
    page.locator("#participants-table tbody tr a").first.click()  # the page under it takes clicks
    page.locator("#arrangement-plots").wait_for()
    assert errors == []


def test_a_resume_link_from_a_participants_page_resumes_them_elsewhere(page, new_page, stack: Stack) -> None:
    stack.create_study("dash-resume", ["abstract_1"])
    enrolled = httpx.post(
        f"{stack.api_url}/api/studies/dash-resume/enrol",
        json={"consent": True, "external_id": "P-new-phone"},
        timeout=HTTP_TIMEOUT,
    ).json()
    errors = sign_in(page, stack, hash_=f"#/studies/dash-resume/participants/{enrolled['participant_id']}")
    page.get_by_role("button", name="Resume link").click()
    link = page.locator("#resume-link-url").inner_text()
    assert link.startswith(f"{stack.api_url}/study/dash-resume?resume=")
    expect(page.locator("#resume-link-box")).to_contain_text("One use, valid until")
    # Another browser opens it: the participant (who had not started yet) goes on at the
    # instructions, with no second consent, and nobody new is enrolled.
    other = new_page()
    other.goto(link)
    expect(other.get_by_role("heading", name="How it works")).to_be_visible()
    expect(other.get_by_role("button", name="I agree")).to_have_count(0)
    assert [p["participant_id"] for p in stack.participants("dash-resume")] == [enrolled["participant_id"]]
    held = other.evaluate("() => JSON.parse(localStorage.getItem('tidysim:dash-resume')).token")
    me = httpx.get(f"{stack.api_url}/api/participant/me", headers={"Authorization": f"Bearer {held}"}, timeout=HTTP_TIMEOUT)
    assert me.status_code == 200 and me.json()["participant_id"] == enrolled["participant_id"]
    # The ticket is used up: a second browser gets the refusal, not the session.
    third = new_page()
    third.goto(link)
    expect(third.get_by_role("heading", name="This resume link cannot be used")).to_be_visible()
    assert errors == []


def test_the_table_sorts_as_the_database_and_exports_the_ticked(page, stack: Stack, simulated_study, tmp_path) -> None:
    errors = sign_in(page, stack, hash_=f"#/studies/{simulated_study.name}/participants")
    page.locator("#participants-total", has_text=f"{simulated_study.participants} matching").wait_for()

    def shown() -> list[str]:
        return [
            row.locator("td").nth(1).inner_text()
            for row in page.locator("#participants-table tbody tr").all()
            if row.locator("td").count() > 3
        ]

    def in_order(sort: str, order: str) -> list[str]:
        """The first page in the database's order (ORDER BY on the column: tests/server/test_dashboard_api.py)."""
        rows = stack.http.get(
            f"/api/studies/{simulated_study.name}/participants", params={"sort": sort, "order": order, "limit": 25}
        ).json()
        return [p["participant_id"] for p in rows]

    enrolment = shown()
    for heading, sort in (("Time taken", "time_taken"), ("State", "state"), ("Participant", "participant_id")):
        wait_until(lambda: table_idle(page), what="the table loaded")
        page.locator("#participants-table th", has_text=heading).click()
        ascending = in_order(sort, "asc")
        wait_until(lambda ascending=ascending: shown() == ascending, what=lambda: f"sorted by {sort}: {shown()}")
        wait_until(lambda: table_idle(page), what="the table loaded")
        page.locator("#participants-table th", has_text=heading).click()
        descending = in_order(sort, "desc")
        wait_until(lambda descending=descending: shown() == descending, what=lambda: f"sorted by {sort}, descending: {shown()}")
        assert ascending != descending or sort == "state"  # (every simulated participant may be in one state)
    assert shown() != enrolment
    # Two ticked participants (the last shown and one of the first page) are exported, and only they.
    chosen = [shown()[0], shown()[-1]]
    for pid in chosen:
        page.locator(f"input.select-participant[data-participant='{pid}']").check()
    expect(page.locator("#export-selected")).to_have_text("Export selected (2)")
    full = stack.export(simulated_study.name)
    with page.expect_download() as download:
        page.locator("#export-selected").click()
    saved = tmp_path / "selected.json"
    download.value.save_as(saved)
    assert download.value.suggested_filename == f"{simulated_study.name}-selected.json"
    exported = json.loads(saved.read_text())
    assert exported == {**full, "participants": [p for p in full["participants"] if p["id"] in chosen]}
    assert sorted(p["id"] for p in exported["participants"]) == sorted(chosen)
    page.select_option("#export-format", "csv")
    with page.expect_download() as download:
        page.locator("#export-selected").click()
    rows = download.value.path().read_text().splitlines()
    placements = sum(len(a["placements"]) for p in exported["participants"] for a in p["arrangements"])
    assert len(rows) == 1 + placements and {row.split(",")[1] for row in rows[1:]} == set(chosen)
    assert errors == []


def test_try_the_study_opens_a_test_run_marked_and_left_out(page, stack: Stack) -> None:
    stack.create_study("dash-try", ["office"], consent_text="We keep your arrangements.")
    response = httpx.post(f"{stack.api_url}/api/studies/dash-try/enrol", json={"consent": True}, timeout=HTTP_TIMEOUT)
    assert response.status_code == 201
    errors = sign_in(page, stack, hash_="#/studies/dash-try")
    page.locator("#stat-enrolled b", has_text="1").wait_for()
    expect(page.locator("#consent-current")).to_contain_text("version 1")
    with page.expect_popup() as popup:
        page.get_by_role("button", name="Try the study").click()
    tab = popup.value
    # The new tab is the study as a participant would see it, its consent first: nothing is
    # stored until the researcher agrees.
    expect(tab.locator(".consent-text")).to_have_text("We keep your arrangements.")
    assert len(stack.participants("dash-try")) == 1
    tab.get_by_role("button", name="I agree").click()
    expect(tab.get_by_role("heading", name="How it works")).to_be_visible()
    assert "test_run" not in tab.url  # the used link leaves the address bar
    runs = [p for p in stack.participants("dash-try") if p["test_run"]]
    assert len(runs) == 1 and len(stack.participants("dash-try")) == 2
    expect(page.locator("#test-run-box")).to_contain_text(runs[0]["participant_id"])
    # Left out of the figures unless counted, marked in the table.
    page.locator("#test-runs-note", has_text="1 test run").wait_for()
    expect(page.locator("#stat-enrolled b")).to_have_text("1")
    page.check("#include-tests")
    page.locator("#stat-enrolled b", has_text="2").wait_for()
    # The studies list counts the participant, and the test run apart.
    page.goto(f"{stack.api_url}/dashboard#/studies")
    expect(page.locator("#studies tr[data-study='dash-try'] td.participants")).to_have_text("1 + 1 test run")
    page.goto(f"{stack.api_url}/dashboard#/studies/dash-try/participants")
    page.locator("#participants-total", has_text="2 matching").wait_for()
    marked = page.locator(f"#participants-table tr:has(a:text-is('{runs[0]['participant_id']}')) .badge.test-run")
    expect(marked).to_have_text("test run")
    expect(page.locator("#participants-table .badge.test-run")).to_have_count(1)
    page.select_option("#state-filter", "test_run=false")
    page.locator("#participants-total", has_text="1 matching").wait_for()
    # The test run's arrangement is in the scene's overlay only when test runs are ticked.
    token = tab.evaluate("() => JSON.parse(localStorage.getItem('tidysim:dash-try')).token")
    auth = {"Authorization": f"Bearer {token}"}
    scene = httpx.get(f"{stack.api_url}/api/participant/scenes/next", headers=auth, timeout=HTTP_TIMEOUT).json()["scene"]
    placements = [{"object": o["id"], "x": 0.0, "y": 0.0} for o in scene["objects"]]
    response = httpx.post(
        f"{stack.api_url}/api/participant/scenes/office/submit",
        json={"seq": 1, "placements": placements},
        headers=auth,
        timeout=HTTP_TIMEOUT,
    )
    assert response.status_code == 200
    page.goto(f"{stack.api_url}/dashboard#/studies/dash-try/scenes/office")
    page.locator("#overlay-caption", has_text="0 participants").wait_for()
    page.check("#include-test-runs")
    page.locator("#overlay-caption", has_text="1 participants").wait_for()
    assert errors == []


def test_a_closed_study_is_tried_through_its_consent_and_refuses_participants(page, new_page, stack: Stack) -> None:
    stack.create_study("dash-try-closed", ["office"], consent_text="We keep your arrangements.\n\n- nothing else")
    errors = sign_in(page, stack, hash_="#/studies/dash-try-closed")
    page.get_by_role("button", name="Close enrolment").click()
    expect(page.locator("#study-status")).to_have_text("closed")
    # A participant's link: closed, no consent to agree to.
    participant = new_page()
    participant.goto(f"{stack.api_url}/study/dash-try-closed?PROLIFIC_PID=someone")
    participant.get_by_role("heading", name="Study closed").wait_for()
    expect(participant.get_by_role("button", name="I agree")).to_have_count(0)
    # The researcher's test run: the consent as a participant sees it, then the study.
    with page.expect_popup() as popup:
        page.get_by_role("button", name="Try the study").click()
    tab = popup.value
    expect(tab.locator(".consent-text p")).to_have_text("We keep your arrangements.")
    expect(tab.locator(".consent-text li")).to_have_text("nothing else")
    expect(tab.locator(".step")).to_have_text("Step 1 of 3 · Consent")
    assert stack.participants("dash-try-closed") == []
    tab.get_by_role("button", name="I agree").click()
    expect(tab.get_by_role("heading", name="How it works")).to_be_visible()
    runs = stack.participants("dash-try-closed")
    assert [p["test_run"] for p in runs] == [True]
    expect(page.locator("#test-run-box")).to_contain_text(runs[0]["participant_id"])
    # A reload resumes the same test run; the used link, opened again, says it cannot be used.
    tab.reload()
    expect(tab.get_by_role("heading", name="How it works")).to_be_visible()
    used = new_page()
    used.goto(page.locator("#test-run-link").get_attribute("href"))
    used.get_by_role("heading", name="This test link cannot be used").wait_for()
    assert len(stack.participants("dash-try-closed")) == 1
    # Participants are still refused, and the studies list counts the test run apart.
    participant.reload()
    participant.get_by_role("heading", name="Study closed").wait_for()
    page.goto(f"{stack.api_url}/dashboard#/studies")
    expect(page.locator("#studies tr[data-study='dash-try-closed'] td.participants")).to_have_text("0 + 1 test run")
    assert errors == []


def test_an_admin_key_makes_scopes_and_revokes_keys(page, new_page, stack: Stack) -> None:
    stack.create_study("dash-keys", ["office"])
    stack.create_study("dash-keys-two", ["office"])
    errors = sign_in(page, stack, hash_="#/keys")
    page.locator("#keys tbody tr").first.wait_for()
    before = {row.get_attribute("data-key") for row in page.locator("#keys tbody tr").all()}
    page.fill("#key-name", "Ana (dash-keys only)")
    page.check("#reach-some")
    page.get_by_role("button", name="Create key").click()
    page.locator("#key-error", has_text="Tick the studies").wait_for()  # scoped to nothing: said, nothing made
    page.check("#reach-study-choices input[value='dash-keys']")
    page.get_by_role("button", name="Create key").click()
    secret = page.locator("#new-key").inner_text()
    assert secret.startswith("tsk_")
    row = page.locator("#keys tbody tr[data-name='Ana (dash-keys only)']")
    expect(row).to_contain_text("dash-keys")
    stored = next(k for k in stack.http.get("/api/keys").json() if k["name"] == "Ana (dash-keys only)")
    assert stored["studies"] == ["dash-keys"] and str(stored["id"]) not in before
    expect(row.locator(".last-used")).to_have_text("never")
    # The holder signs in with it: their study only, and no key management.
    holder = new_page()
    holder_errors = sign_in(holder, stack, key=secret)
    holder.locator("#studies").wait_for()
    assert [r.get_attribute("data-study") for r in holder.locator("#studies tbody tr").all()] == ["dash-keys"]
    # Its use is listed, written as the page writes every date (with the time zone).
    used = next(k for k in stack.http.get("/api/keys").json() if k["name"] == "Ana (dash-keys only)")["last_used_at"]
    assert used is not None
    page.reload()
    shown = page.evaluate("async (iso) => (await import('/dashboard/app.js')).formatTime(iso)", used)
    created = page.evaluate("async (iso) => (await import('/dashboard/app.js')).formatTime(iso)", stored["created_at"])
    assert shown != "never" and shown.split()[-1] == created.split()[-1]  # the same time zone name
    expect(row.locator(".last-used")).to_have_text(shown)
    holder.goto(f"{stack.api_url}/dashboard#/keys")
    holder.locator("#keys-note", has_text="needs an admin key").wait_for()
    # Its reach changed to the other study: at once for its next request.
    row.get_by_role("button", name="Change reach").click()
    reach = page.locator("#change-reach")
    reach.locator("input[value='dash-keys']").uncheck()
    reach.get_by_role("button", name="Save").click()
    reach.get_by_text("Tick the studies").wait_for()  # nothing ticked: said, nothing changed
    reach.locator("input[value='dash-keys-two']").check()
    reach.get_by_role("button", name="Save").click()
    expect(row).to_contain_text("dash-keys-two")
    as_holder = {"Authorization": f"Bearer {secret}"}
    names = [s["name"] for s in httpx.get(f"{stack.api_url}/api/studies", headers=as_holder, timeout=HTTP_TIMEOUT).json()]
    assert names == ["dash-keys-two"]
    # the signed-in key cannot change its own reach
    own_row = page.locator("#keys tbody tr", has=page.locator(".badge", has_text="this key"))
    assert not own_row.get_by_role("button", name="Change reach").count()
    # Revoked (after asking): refused by the API, and its holder's dashboard signs out.
    row.get_by_role("button", name="Revoke").click()
    page.locator("#confirm-revoke").get_by_role("button", name="Cancel").click()
    response = httpx.get(f"{stack.api_url}/api/studies", headers={"Authorization": f"Bearer {secret}"}, timeout=HTTP_TIMEOUT)
    assert response.status_code == 200
    row.get_by_role("button", name="Revoke").click()
    page.locator("#confirm-revoke").get_by_role("button", name="Revoke").click()
    expect(row).to_contain_text("revoked")
    refused = httpx.get(f"{stack.api_url}/api/studies", headers={"Authorization": f"Bearer {secret}"}, timeout=HTTP_TIMEOUT)
    assert refused.status_code == 401
    holder.goto(f"{stack.api_url}/dashboard#/studies")
    holder.locator("#sign-in-error", has_text="revoked").wait_for()
    assert errors == [] and [e for e in holder_errors if "401" not in e and "403" not in e] == []


def test_a_consent_edited_in_the_dashboard_is_a_new_version_in_the_export(page, stack: Stack, tmp_path) -> None:
    stack.create_study("dash-consent", ["office"], consent_text="We keep your arrangements.")
    first = httpx.post(f"{stack.api_url}/api/studies/dash-consent/enrol", json={"consent": True}, timeout=HTTP_TIMEOUT).json()
    errors = sign_in(page, stack, hash_="#/studies/dash-consent/edit")
    page.locator("#study-form").wait_for()
    expect(page.locator("#study-form")).to_contain_text("Now version 1")
    page.fill("#f-consent_text", "We keep your arrangements and your Prolific id.")
    page.get_by_role("button", name="Save").click()
    page.locator("#consent-current", has_text="version 2").wait_for()
    agreed = {
        row.get_attribute("data-version"): row.locator("td").nth(2).inner_text()
        for row in page.locator("#consent-versions tbody tr").all()
    }
    assert agreed == {"1": "1", "2": "0"}
    second = httpx.post(f"{stack.api_url}/api/studies/dash-consent/enrol", json={"consent": True}, timeout=HTTP_TIMEOUT).json()
    page.goto(f"{stack.api_url}/dashboard#/studies/dash-consent/data")
    with page.expect_download() as download:
        page.get_by_role("button", name="Export JSON").click()
    saved = tmp_path / "consent.json"
    download.value.save_as(saved)
    exported = json.loads(saved.read_text())
    assert [(c["version"], c["text"]) for c in exported["study"]["consent_versions"]] == [
        (1, "We keep your arrangements."),
        (2, "We keep your arrangements and your Prolific id."),
    ]
    assert {p["id"]: p["consent_version"] for p in exported["participants"]} == {
        first["participant_id"]: 1,
        second["participant_id"]: 2,
    }
    assert errors == []


def test_ticked_participants_are_deleted_together_after_asking(page, stack: Stack) -> None:
    stack.create_study("dash-bulk", ["office"])
    enrolled = [
        httpx.post(
            f"{stack.api_url}/api/studies/dash-bulk/enrol",
            json={"consent": True, "external_id": f"P-bulk-{i}"},
            timeout=HTTP_TIMEOUT,
        ).json()
        for i in range(3)
    ]
    errors = sign_in(page, stack, hash_="#/studies/dash-bulk/participants")
    page.locator("#participants-total", has_text="3 matching").wait_for()
    doomed = [enrolled[0]["participant_id"], enrolled[2]["participant_id"]]
    delete = page.locator("#delete-selected")
    expect(delete).to_be_disabled()  # nothing ticked
    for pid in doomed:
        page.locator(f"input.select-participant[data-participant='{pid}']").check()
    expect(delete).to_have_text("Delete selected (2)")
    delete.click()
    page.locator("#confirm-delete-selected").get_by_role("button", name="Cancel").click()
    assert len(stack.participants("dash-bulk")) == 3
    delete.click()
    expect(page.locator("#confirm-delete-selected")).to_contain_text(", ".join(doomed))
    page.locator("#confirm-delete-selected").get_by_role("button", name="Delete").click()
    page.locator("#participants-total", has_text="1 matching").wait_for()
    assert [p["participant_id"] for p in stack.participants("dash-bulk")] == [enrolled[1]["participant_id"]]
    for gone in (enrolled[0], enrolled[2]):
        response = httpx.get(
            f"{stack.api_url}/api/participant/me", headers={"Authorization": f"Bearer {gone['token']}"}, timeout=HTTP_TIMEOUT
        )
        assert response.status_code == 401
    expect(delete).to_be_disabled()
    assert errors == []


def test_deleting_a_participant_asks_first_and_deletes_everywhere(page, stack: Stack) -> None:
    stack.create_study("dash-delete", ["office"])
    enrolled = httpx.post(f"{stack.api_url}/api/studies/dash-delete/enrol", json={"consent": True}, timeout=HTTP_TIMEOUT).json()
    errors = sign_in(page, stack, hash_=f"#/studies/dash-delete/participants/{enrolled['participant_id']}")
    page.get_by_role("button", name="Delete participant").click()
    page.locator("#confirm-delete").get_by_role("button", name="Cancel").click()
    assert len(stack.participants("dash-delete")) == 1
    page.get_by_role("button", name="Delete participant").click()
    page.locator("#confirm-delete").get_by_role("button", name="Delete").click()
    page.locator("#participants-total", has_text="0 matching").wait_for()
    assert stack.participants("dash-delete") == []
    response = httpx.get(
        f"{stack.api_url}/api/participant/me", headers={"Authorization": f"Bearer {enrolled['token']}"}, timeout=HTTP_TIMEOUT
    )
    assert response.status_code == 401
    assert errors == []


def test_a_scenes_overlay_has_a_point_per_participant_per_object(page, stack: Stack, simulated_study) -> None:
    errors = sign_in(page, stack, hash_=f"#/studies/{simulated_study.name}/scenes/office")
    page.locator("#mean-table tr[data-object]").first.wait_for()
    with session_scope(stack.settings) as session:
        study = crud.get_study(session, simulated_study.name)
        placed = dict(
            session.execute(
                select(m.PlacementRow.object_id, func.count())
                .join(m.ArrangementRow)
                .join(m.ParticipantRow)
                .join(m.SceneDefinition, m.ArrangementRow.scene_pk == m.SceneDefinition.id)
                .where(
                    m.ParticipantRow.study_id == study.id,
                    m.SceneDefinition.scene_id == "office",
                    m.ArrangementRow.state == "submitted",
                    m.PlacementRow.placed.is_(True),
                )
                .group_by(m.PlacementRow.object_id)
            ).all()
        )
    datasets = chart_data(page, "#overlay-chart")
    objects = [d for d in datasets if d["role"] is None]
    ideals = [d for d in datasets if d["role"] == "ideal"]
    assert {d["objectId"]: len(d["points"]) for d in objects} == placed and set(placed.values()) == {75}
    assert all(len({p[2] for p in d["points"]}) == 75 for d in objects)  # one point per participant
    assert {d["objectId"]: len(d["points"]) for d in ideals} == placed  # every participant's ideal, from the sidecar
    page.uncheck("#show-ideals")
    wait_until(lambda: all(d["role"] is None for d in chart_data(page, "#overlay-chart")), what="ideals hidden")
    assert errors == []


def test_the_data_page_exports_imports_and_shows_the_audit_log(page, stack: Stack, simulated_study, tmp_path) -> None:
    errors = sign_in(page, stack, hash_=f"#/studies/{simulated_study.name}/data")
    with page.expect_download() as download:
        page.get_by_role("button", name="Export JSON").click()
    exported = tmp_path / "dash75.json"
    download.value.save_as(exported)
    dataset = json.loads(exported.read_text())
    assert len(dataset["participants"]) == 75 and dataset["study"]["name"] == simulated_study.name
    with page.expect_download() as download:
        page.get_by_role("button", name="Export CSV").click()
    csv = tmp_path / "dash75.csv"
    download.value.save_as(csv)
    assert len(csv.read_text().splitlines()) == 1 + sum(
        len(a["placements"]) for p in dataset["participants"] for a in p["arrangements"]
    )
    page.locator("#audit-log td", has_text="export_csv").first.wait_for()
    # The whole study, over the body cap of other requests (an import with a researcher key may
    # be larger), as if from another server: other participant ids.
    for i, participant in enumerate(dataset["participants"]):
        participant["id"] = f"p_copy{i:06d}"
    whole = tmp_path / "dash75-copy.json"
    whole.write_text(json.dumps(dataset))
    assert whole.stat().st_size > Settings().max_body_bytes
    page.set_input_files("#import-file", str(whole))
    page.fill("#import-study", "dash-copy")
    page.get_by_role("button", name="Import dataset").click()
    page.locator("#import-result", has_text="Imported 75 participants").wait_for(timeout=300_000)
    assert len(stack.participants("dash-copy")) == 75
    page.fill("#import-study", "dash-imported")
    stack.create_study("dash-small", ["office"])
    for _ in range(2):
        response = httpx.post(f"{stack.api_url}/api/studies/dash-small/enrol", json={"consent": True}, timeout=HTTP_TIMEOUT)
        assert response.status_code == 201
    other_server = stack.export("dash-small")  # as if from another server: other participant ids
    for i, participant in enumerate(other_server["participants"]):
        participant["id"] = f"p_elsewhere{i:03d}"
    small = tmp_path / "dash-small.json"
    small.write_text(json.dumps(other_server))
    page.set_input_files("#import-file", str(small))
    page.get_by_role("button", name="Import dataset").click()
    page.locator("#import-result", has_text="Imported 2 participants").wait_for(timeout=60_000)
    assert len(stack.participants("dash-imported")) == 2
    # The same file again: the API refuses it (409), and the page says what the API said.
    refusal = stack.http.post(
        "/api/studies/dash-imported/import", content=small.read_bytes(), headers={"Content-Type": "application/json"}
    )
    assert refusal.status_code == 409, refusal.text
    detail = refusal.json()["detail"]
    page.get_by_role("button", name="Import dataset").click()
    page.locator("#import-result.error", has_text=detail[1:].rstrip(".")).wait_for()
    assert [e for e in errors if "409" not in e and "413" not in e] == []


def test_a_scoped_key_sees_only_its_study(page, stack: Stack, simulated_study) -> None:
    stack.create_study("dash-scoped", ["office"])
    with session_scope(stack.settings) as session:
        scoped = crud.create_api_key(session, "scoped", ["dash-scoped"])
    errors = sign_in(page, stack, key=scoped)
    page.locator("#studies").wait_for()
    assert [row.get_attribute("data-study") for row in page.locator("#studies tbody tr").all()] == ["dash-scoped"]
    for sub in ("", "/participants", "/scenes/office", "/data"):
        page.goto(f"{stack.api_url}/dashboard#/studies/{simulated_study.name}{sub}")
        page.locator("h1", has_text="Not found").wait_for()
        assert "sim-0" not in page.locator("main").inner_text()
    page.goto(f"{stack.api_url}/dashboard#/studies/dash-scoped/data")
    page.locator("#audit-note", has_text="needs an admin key").wait_for()
    assert [e for e in errors if "404" not in e and "403" not in e] == []
