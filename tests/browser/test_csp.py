"""The 3D app's Content-Security-Policy (server/ui/csp.py) in headless Chromium: viser's page is
answered with it, a participant's scene loads and takes edits with no violation reported, the
dashboard's preview still shows in its frame, and the policy really holds: an injected inline
handler does not run, a websocket to another server is refused, another site cannot frame it."""

from __future__ import annotations

import httpx
import pytest
import viser

from server.ui import csp, viser_compat
from tests.kit.driver import HTTP_TIMEOUT, join_study, place_from_inventory, saved_on_server, ui, wait_for_scene, wait_until

pytestmark = pytest.mark.browser

# Every frame of the page records the violations it sees (the event fires in the document whose
# policy was violated), and console errors are kept too: Chromium logs each refusal there.
RECORD_VIOLATIONS = """
window.__violations = [];
document.addEventListener('securitypolicyviolation', (e) => window.__violations.push(
  {directive: e.effectiveDirective, blocked: e.blockedURI, sample: e.sample, source: e.sourceFile}));
"""


def watch(page) -> tuple[dict, list[str]]:
    """The headers of the 3D app's page as the browser got them, and the page's console errors."""
    headers: dict = {}
    errors: list[str] = []
    page.context.add_init_script(RECORD_VIOLATIONS)
    page.on(
        "response",
        lambda r: (
            headers.update(r.headers) if "websocket=" in r.url and r.request.resource_type in ("document", "iframe") else None
        ),
    )
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    return headers, errors


def violations(page) -> list[dict]:
    return [v for frame in page.frames for v in (frame.evaluate("() => window.__violations || []"))]


def test_the_3d_app_sends_the_policy_and_works_under_it(stack, page) -> None:
    headers, errors = watch(page)
    study = stack.create_study("csp", ["abstract_1"])
    participant_id = join_study(page, stack, study, "P-csp")
    view = wait_for_scene(page, stack, participant_id, "abstract_1")
    policy = headers.get("content-security-policy", "")
    for rule in (
        "object-src 'none'",
        "base-uri 'none'",
        "frame-src 'none'",
        "form-action 'none'",
        "connect-src 'self'",
        f"frame-ancestors 'self' {stack.api_url}",
        "'strict-dynamic'",
        "'unsafe-hashes'",
    ):
        assert rule in policy, (rule, policy)
    assert "'unsafe-inline'" not in policy.split("script-src")[1].split(";")[0]  # scripts: hashes only
    assert headers.get("x-content-type-options") == "nosniff" and headers.get("referrer-policy") == "no-referrer"

    for object_id in view.editor.scene.object_ids[:2]:  # the scene takes edits: the app works
        place_from_inventory(page, view, object_id)
    wait_until(lambda: saved_on_server(view), what="the autosave")
    assert ui(page).get_by_text("All changes saved").is_visible()
    assert violations(page) == [] and [e for e in errors if "Content Security Policy" in e] == []

    # The policy holds in the 3D app's frame: an inline handler it does not know never runs, and
    # its page cannot open a websocket to another server (one that would send it such handlers).
    frame = next(f for f in page.frames if "websocket=" in f.url)
    frame.evaluate("""() => { const d = document.createElement('div');
      d.innerHTML = '<img src="data:," onerror="window.__ran = true">'; document.body.append(d); }""")
    wait_until(
        lambda: any(v["directive"] == "script-src-attr" for v in frame.evaluate("() => window.__violations")),
        what="the injected handler refused",
    )
    assert frame.evaluate("() => window.__ran === undefined")
    frame.evaluate("() => { try { new WebSocket('ws://198.51.100.7:9/'); } catch (e) {} }")
    wait_until(
        lambda: any(
            v["directive"] == "connect-src" and "198.51.100.7" in v["blocked"]
            for v in frame.evaluate("() => window.__violations")
        ),
        what="the websocket refused",
    )


def test_the_dashboard_preview_loads_in_its_frame_and_other_sites_cannot_frame_the_app(stack, page, new_page) -> None:
    study = stack.create_study("csp-preview", ["abstract_1"])
    enrolled = httpx.post(f"{stack.api_url}/api/studies/{study}/enrol", json={"consent": True}, timeout=HTTP_TIMEOUT).json()
    token = {"Authorization": f"Bearer {enrolled['token']}"}
    scene = httpx.get(f"{stack.api_url}/api/participant/scenes/abstract_1", headers=token, timeout=HTTP_TIMEOUT).json()
    first = scene["scene"]["objects"][0]["id"]
    r = httpx.put(
        f"{stack.api_url}/api/participant/scenes/abstract_1/draft",
        headers=token,
        timeout=HTTP_TIMEOUT,
        json={"seq": 1, "placements": [{"object": first, "x": 0.0, "y": 0.0}]},
    )
    assert r.status_code == 200, r.text

    def preview_url() -> str:
        r = stack.http.post(
            f"/api/studies/{study}/participants/{enrolled['participant_id']}/preview", json={"scene": "abstract_1"}
        )
        assert r.status_code == 201, r.text
        return r.json()["url"]

    # As the dashboard embeds it: a sandboxed frame in a page of the REST app's origin.
    headers, errors = watch(page)
    page.goto(f"{stack.api_url}/dashboard")
    page.evaluate(
        """(url) => { const f = document.createElement('iframe'); f.id = 'preview';
      f.sandbox = 'allow-scripts allow-same-origin'; f.src = url; f.style = 'width:900px;height:600px';
      document.body.append(f); }""",
        preview_url(),
    )
    page.frame_locator("#preview").get_by_text("read-only").wait_for(timeout=60_000)
    assert "frame-ancestors" in headers.get("content-security-policy", "")
    assert [e for e in errors if "Content Security Policy" in e] == []
    assert [v for v in violations(page) if v["directive"] != "frame-ancestors"] == []

    # Another origin (the same server under another host name) may not frame it.
    other = new_page()
    other.goto(f"{stack.api_url.replace('127.0.0.1', 'localhost')}/dashboard")
    refusal = 'violates the following Content Security Policy directive: "frame-ancestors'  # "... has been blocked"
    with other.expect_console_message(lambda m: m.type == "error" and refusal in m.text):
        other.evaluate(
            "(url) => { const f = document.createElement('iframe'); f.src = url; document.body.append(f); }", f"{stack.ui.url}/"
        )


def test_a_link_naming_another_websocket_server_runs_nothing_of_it(stack, new_page) -> None:
    """viser's page connects to whatever server `?websocket=` names, and runs the inline handlers
    of the HTML that server sends (as the app's own ready signal does). An attacker's link thus
    ran the attacker's script in the 3D app's origin, where the participants' tokens are kept.
    Shown first with the headers turned off (the attack works), then with the policy."""

    rogue = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    connected: list[int] = []
    rogue.on_client_connect(
        lambda client: (
            connected.append(client.client_id),
            client.gui.add_html('<img alt="" src="data:," onerror="window.__stolen = Object.keys(localStorage).length">'),
        )
    )
    link = f"{stack.ui.url}/?websocket=ws://127.0.0.1:{rogue.get_port()}/"
    try:
        viser_compat.send_headers(lambda request: {}, stack.ui.get_port())  # as before the policy
        page = new_page()
        page.goto(link)
        page.wait_for_function("() => window.__stolen !== undefined", timeout=60_000)
        assert len(connected) == 1

        csp.install(stack.api_url, stack.settings.public_url, stack.ui.get_port())
        page = new_page()
        with page.expect_console_message(lambda m: f"Connecting to: ws://127.0.0.1:{rogue.get_port()}/" in m.text):
            page.goto(link)
        # The page runs on without its socket (viser's worker is refused the connection: its
        # blob: worker has the page's policy) and says so when it would send the camera.
        page.wait_for_event("console", lambda m: "websocket is not connected" in m.text)
        assert len(connected) == 1 and page.evaluate("() => window.__stolen") is None
    finally:
        csp.install(stack.api_url, stack.settings.public_url, stack.ui.get_port())
        rogue.stop()
