"""Study links and sessions in the browser: consent declined, bad links, two participants at
once, coming back later, the API going away, the 3D server restarting."""

from __future__ import annotations

import httpx
import pytest
from playwright.sync_api import expect

from server.ui import viser_compat

from tests.kit.driver import (
    join_study,
    place_from_inventory,
    saved_on_server,
    ui,
    wait_for_scene,
    wait_until,
)

pytestmark = pytest.mark.browser


def test_declining_consent_stores_nothing(stack, page) -> None:
    study = stack.create_study("declined", ["abstract_1"], consent_text="Please read this consent text.")
    page.goto(f"{stack.api_url}/study/{study}?PROLIFIC_PID=P-decline")
    expect(page.get_by_text("Please read this consent text.")).to_be_visible()
    page.get_by_role("button", name="I do not agree").click()
    expect(page.get_by_text("Nothing about you has been stored")).to_be_visible()
    assert stack.participants(study) == []
    assert page.evaluate("() => Object.keys(localStorage)") == []


def test_bad_and_closed_links_give_clear_pages(stack, page) -> None:
    response = page.goto(f"{stack.api_url}/study/no-such-study")
    assert response.status == 404
    expect(page.get_by_role("heading", name="Study link not valid")).to_be_visible()
    assert "Traceback" not in page.content()

    closed = stack.create_study("closed-study", ["abstract_1"], status="closed")
    response = page.goto(f"{stack.api_url}/study/{closed}")
    assert response.status == 410
    expect(page.get_by_role("heading", name="Study closed")).to_be_visible()

    # The 3D app opened without a study link (or with a used-up ticket) says what to do.
    page.goto(f"{stack.ui.url}/?websocket=ws://127.0.0.1:{stack.ui.get_port()}/%3Fhandoff%3Dx.expired")
    expect(page.get_by_text("Please open your study link")).to_be_visible(timeout=60_000)


def test_two_participants_are_isolated_and_a_dropped_connection_resumes(stack, new_page) -> None:
    """Two people at once never see each other's objects. Then Alice's websocket drops mid-scene
    (Wi-Fi gone); viser's client reconnects by itself and she finds her scene as the server
    stored it, while Bob carries on untouched. (Playwright's set_offline leaves open localhost
    websockets alone and viser's socket lives in a worker that page routing does not see, so
    the connection is cut from the server side.)"""
    study = stack.create_study("pair", ["dining"])
    alice_page, bob_page = new_page(), new_page()
    alice = join_study(alice_page, stack, study, "P-alice")
    alice_view = wait_for_scene(alice_page, stack, alice, "dining")
    bob = join_study(bob_page, stack, study, "P-bob")
    bob_view = wait_for_scene(bob_page, stack, bob, "dining")
    assert alice != bob and alice_view.client.client_id != bob_view.client.client_id

    plate = alice_view.editor.scene.object("plate").label
    place_from_inventory(alice_page, alice_view, "plate")
    expect(ui(alice_page).get_by_role("button", name=plate, exact=True)).to_be_hidden()
    # Bob still has the plate in his inventory and nothing on his table.
    expect(ui(bob_page).get_by_role("button", name=plate, exact=True)).to_be_visible()
    assert bob_view.editor.layout.poses == {}
    place_from_inventory(bob_page, bob_view, "fork")
    assert set(alice_view.editor.layout.poses) == {"plate"} and set(bob_view.editor.layout.poses) == {"fork"}
    wait_until(
        lambda: _stored_objects(alice_view) == {"plate"} and _stored_objects(bob_view) == {"fork"},
        what="each participant's own draft stored",
    )

    wait_until(lambda: saved_on_server(alice_view), what="Alice's last pose stored before the drop")
    poses, old_client = dict(alice_view.editor.layout.poses), alice_view.client.client_id
    assert viser_compat.drop_connection(stack.ui.server, alice_view.client)
    wait_until(lambda: alice_view.closed, what="the server to notice the lost connection")
    alice_view = wait_for_scene(alice_page, stack, alice, "dining", timeout=60)
    assert alice_view.client.client_id != old_client and alice_view.editor.layout.poses == poses
    assert not bob_view.closed and set(bob_view.editor.layout.poses) == {"fork"}
    place_from_inventory(alice_page, alice_view, "knife")  # and she carries on
    wait_until(lambda: _stored_objects(alice_view) == {"plate", "knife"}, what="work after the reconnect stored")
    assert _stored_objects(bob_view) == {"fork"}


def _stored_objects(view) -> set[str]:
    placements = view.api.scene(view.editor.scene.id)["arrangement"]["placements"]
    return {p["object"] for p in placements if p["placed"]}


def test_study_link_again_resumes_without_second_consent(stack, new_page) -> None:
    study = stack.create_study("comeback", ["abstract_1", "dining"])
    first = new_page()
    participant = join_study(first, stack, study, "P-back")
    view = wait_for_scene(first, stack, participant, "abstract_1")
    place_from_inventory(first, view, view.editor.scene.object_ids[0])
    wait_until(lambda: _stored_objects(view) == {view.editor.scene.object_ids[0]}, what="draft stored")
    poses = dict(view.editor.layout.poses)
    context = first.context
    first.close()  # the participant closes the tab ...

    again = context.new_page()  # ... and opens the study link later in the same browser
    again.goto(f"{stack.api_url}/study/{study}?PROLIFIC_PID=P-back")
    again.wait_for_url("**/3d")  # straight to the scene: no consent page
    # The closed tab's view stays live until the server sees its socket close: not that one.
    view = wait_for_scene(again, stack, participant, "abstract_1", old=view)
    assert view.editor.layout.poses == poses
    assert len(stack.participants(study)) == 1


def test_a_study_closed_after_taking_part_says_the_work_is_kept(stack, page) -> None:
    """The closed page's "nothing about you has been stored" is for newcomers: a participant who
    saved work before the study closed reads that it is kept."""
    study = stack.create_study("closes-later", ["abstract_1"])
    participant = join_study(page, stack, study, "P-closes")
    view = wait_for_scene(page, stack, participant, "abstract_1")
    place_from_inventory(page, view, view.editor.scene.object_ids[0])
    wait_until(lambda: _stored_objects(view) == {view.editor.scene.object_ids[0]}, what="draft stored")
    assert stack.http.patch(f"/api/studies/{study}", json={"status": "closed"}).status_code == 200
    response = page.goto(f"{stack.api_url}/study/{study}?PROLIFIC_PID=P-closes")
    assert response.status == 410
    expect(page.get_by_text("What you saved before it closed has been kept")).to_be_visible()
    expect(page.get_by_text("Nothing about you has been stored")).to_have_count(0)


def test_other_device_needs_a_resume_link_and_is_not_asked_to_consent_again(stack, new_page) -> None:
    """The same study link with the same id on another device gets a
    clear answer instead of the first device's session; the researcher's resume link then opens
    the stored scene there, without a second consent."""
    study = stack.create_study("new-device", ["abstract_1"])
    laptop = new_page()
    participant = join_study(laptop, stack, study, "P-move")
    view = wait_for_scene(laptop, stack, participant, "abstract_1")
    place_from_inventory(laptop, view, view.editor.scene.object_ids[0])
    wait_until(lambda: _stored_objects(view) == {view.editor.scene.object_ids[0]}, what="draft stored")
    poses = dict(view.editor.layout.poses)

    phone = new_page()  # another browser: its own localStorage
    phone.goto(f"{stack.api_url}/study/{study}?PROLIFIC_PID=P-move")
    # Told before any consent is asked for, in sentences.
    expect(phone.get_by_role("heading", name="You have already started this study")).to_be_visible()
    refusal = phone.locator(".notice", has_text="ask the researcher for a resume link")
    expect(refusal).to_be_visible()
    text = refusal.inner_text()
    assert text[0].isupper() and text.endswith("."), text
    expect(phone.get_by_role("button", name="I agree")).to_have_count(0)
    assert len(stack.participants(study)) == 1

    link = stack.http.post(f"/api/studies/{study}/participants/{participant}/resume-link")
    assert link.status_code == 201, link.text
    phone.goto(link.json()["url"])
    phone.wait_for_url("**/3d")  # straight to the scene: no consent page on the way
    assert "resume=" not in phone.url
    # The laptop's view stays live until the phone's tab takes over: the phone's, not that one.
    wait_for_scene(phone, stack, participant, "abstract_1", old=view)

    def resumed() -> bool:  # the phone's live view (a reconnect may replace the first one)
        editor = wait_for_scene(phone, stack, participant, "abstract_1", old=view).editor
        return editor is not None and editor.layout.poses == poses

    wait_until(resumed, what="the draft shown on the other device")

    used = new_page()  # the link works once
    used.goto(link.json()["url"])
    expect(used.get_by_role("heading", name="This resume link cannot be used")).to_be_visible()


class _Switchable(httpx.BaseTransport):
    """An HTTP transport that answers 503 while `down` is set (for requests whose path ends with
    `down_for`, default all), like a restarting API."""

    def __init__(self) -> None:
        self.inner = httpx.HTTPTransport()
        self.down = False
        self.down_for = ""

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        if self.down and request.url.path.endswith(self.down_for):
            return httpx.Response(503, json={"detail": "the database is unavailable"})
        return self.inner.handle_request(request)


def test_api_outage_shows_reconnecting_and_loses_nothing(stack, page) -> None:
    study = stack.create_study("outage", ["abstract_1"], completion_code="OUTAGE-CODE")
    transport = _Switchable()
    original = stack.study_ui.http
    # The app's own timeouts (httpx's 5 s default would turn a slow save on a busy machine into an outage).
    stack.study_ui.http = httpx.Client(base_url=stack.api_url, transport=transport, timeout=original.timeout)
    try:
        participant = join_study(page, stack, study, "P-outage")
        view = wait_for_scene(page, stack, participant, "abstract_1")
        ids = view.editor.scene.object_ids
        transport.down = True
        place_from_inventory(page, view, ids[0])
        place_from_inventory(page, view, ids[1])
        expect(ui(page).get_by_text("reconnecting").first).to_be_visible()
        transport.down = False
        expect(ui(page).get_by_text("All changes saved")).to_be_visible()
        wait_until(lambda: _stored_objects(view) == {ids[0], ids[1]}, what="the changes made during the outage")

        # The completion code appears only once the server has confirmed the finish.
        for object_id in ids[2:]:  # (placing by clicks is the journey test's subject)
            view.editor.place(object_id)
        expect(ui(page).get_by_role("button", name="Finish")).to_be_enabled()
        transport.down, transport.down_for = True, "/finish"
        ui(page).get_by_role("button", name="Finish").click()
        expect(ui(page).get_by_text("Reconnecting…")).to_be_visible()
        expect(ui(page).get_by_text("OUTAGE-CODE")).to_have_count(0)
        assert stack.participants(study)[0]["state"] != "finished"
        transport.down = False
        expect(ui(page).get_by_text("OUTAGE-CODE")).to_be_visible()
        assert stack.participants(study)[0]["state"] == "finished"
    finally:
        stack.study_ui.http = original


def test_ui_server_restart_resumes_the_same_scene(stack, page) -> None:
    study = stack.create_study("restart", ["abstract_1"])
    participant = join_study(page, stack, study, "P-restart")
    view = wait_for_scene(page, stack, participant, "abstract_1")
    for object_id in view.editor.scene.object_ids[:3]:
        place_from_inventory(page, view, object_id)
    wait_until(lambda: saved_on_server(view), what="drafts stored")
    poses = dict(view.editor.layout.poses)

    stack.restart_ui()  # the browser's websocket drops; viser's client reconnects by itself
    view = wait_for_scene(page, stack, participant, "abstract_1", timeout=60)
    assert view.editor.layout.poses == poses


def test_a_consent_changed_while_the_page_is_open_is_read_again_before_enrolling(stack, page) -> None:
    """The page sends the consent version it showed: agreeing to a text the researcher has since
    changed enrols nobody and shows the new text; agreeing to that one enrols with its version."""
    study = stack.create_study("consent-edit", ["abstract_1"], consent_text="We keep your arrangements.")
    page.goto(f"{stack.api_url}/study/{study}?PROLIFIC_PID=P-reader")
    expect(page.get_by_text("We keep your arrangements.")).to_be_visible()
    changed = stack.http.patch(f"/api/studies/{study}", json={"consent_text": "We keep your arrangements and your id."})
    assert changed.status_code == 200, changed.text

    page.get_by_role("button", name="I agree").click()
    expect(page.get_by_role("heading", name="The consent has changed")).to_be_visible()
    assert stack.participants(study) == []
    page.get_by_role("button", name="Read it again").click()
    expect(page.get_by_text("We keep your arrangements and your id.")).to_be_visible()
    page.get_by_role("button", name="I agree").click()
    expect(page.get_by_role("heading", name="How it works")).to_be_visible()
    versions = {p["external_id"]: p["consent_version"] for p in stack.export(study)["participants"]}
    assert versions == {"P-reader": 2}
