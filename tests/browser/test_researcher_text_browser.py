"""Researcher text stays text in Debian's headless Chromium: a study and a scene whose title,
instructions, consent and object label carry script payloads (iframe srcdoc, img onerror, meta
refresh, javascript: links), seen through the landing page, the participant's 3D app and the
dashboard's sandboxed 3D preview. Nothing runs, nothing navigates, the words are shown.

(The rating view shows no researcher text: its question and scale are the app's own.)"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from server import crud
from server.db import session_scope
from sim_scenes.catalog import get_scene
from tests.kit.driver import (
    Stack,
    join_study,
    participant_id_in_page,
    place_from_inventory,
    saved_on_server,
    ui,
    wait_for_scene,
    wait_until,
)

pytestmark = pytest.mark.browser

PAYLOADS = (
    "<iframe srcdoc=\"<script>parent.__pwned = 'srcdoc'</script>\"></iframe> "
    "<img src=x onerror=\"window.__pwned = 'onerror'\"> "
    '<meta http-equiv="refresh" content="0;url=about:blank#pwned"> '
    "[Continue](javascript:window.__pwned='link') <a href=\"javascript:window.__pwned='a'\">Go</a>"
)
LABEL = "<img src=x onerror=\"window.__pwned = 'label'\">Mug"
# the payloads' elements (the 3D app's own ready signal is an <img onerror> of its own: chrome.py)
MARKUP = "iframe[srcdoc], img[src='x'], meta[http-equiv], a[href^='javascript'], a[href^='data']"
STUDY = "text-payloads"


@pytest.fixture(scope="module")
def text_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """A stack of its own: the payload scene stays out of the other browser tests' catalogue."""
    running = Stack(tmp_path_factory.mktemp("text-stack"))
    base = get_scene("abstract_1")
    objects = [base.objects[0].model_copy(update={"label": LABEL}), *base.objects[1:]]
    scene = base.model_copy(
        update={"id": "payload_scene", "title": f"Title {PAYLOADS}", "instructions": f"Do {PAYLOADS}", "objects": objects}
    )
    with session_scope(running.settings) as session:
        crud.add_to_catalogue(session, scene)
    running.create_study(
        STUDY,
        ["payload_scene"],
        title="<img src=x onerror=\"window.__pwned = 'title'\">Study",
        consent_text=f"Consent {PAYLOADS}",
        instructions=f"Read {PAYLOADS}",
    )
    yield running
    running.stop()


def assert_text_only(frame, where: str) -> None:
    """No payload element in this document, no script ran, and the words are on the page."""
    body = frame.locator("body")
    assert body.evaluate("(b, sel) => b.ownerDocument.querySelectorAll(sel).length", MARKUP) == 0, where
    assert body.evaluate("() => window.__pwned === undefined"), where
    assert body.evaluate("() => !location.href.includes('#pwned')"), where
    text = body.inner_text()
    assert "<iframe srcdoc=" in text and "onerror=" in text and "javascript:" in text, (where, text[:500])


def test_payloads_stay_text_on_the_landing_page_in_the_3d_app_and_in_the_preview(page, text_stack: Stack, tmp_path: Path) -> None:
    page.set_default_timeout(60_000)
    page.goto(f"{text_stack.api_url}/study/{STUDY}")
    page.get_by_role("button", name="I agree").wait_for()
    assert_text_only(page, "consent")
    participant_id = join_study(page, text_stack, STUDY)
    view = wait_for_scene(page, text_stack, participant_id, "payload_scene")
    frame = ui(page)
    frame.get_by_text("Title <iframe srcdoc=", exact=False).first.wait_for()
    mug = view.editor.scene.objects[0].id
    place_from_inventory(page, view, mug)
    view.editor.panel.show_selection(mug)  # the selected object's label, as a click shows it
    frame.get_by_text("Selected: <img src=x", exact=False).first.wait_for()
    assert_text_only(frame, "3D app")
    assert page.evaluate("() => window.__pwned === undefined") and page.url.endswith("/3d")
    wait_until(lambda: saved_on_server(view), what="the placement saved")
    assert participant_id == participant_id_in_page(page)

    preview = text_stack.http.post(f"/api/studies/{STUDY}/participants/{participant_id}/preview", json={"scene": "payload_scene"})
    assert preview.status_code == 201, preview.text
    # framed as the dashboard frames it (static/dashboard/pages/participants.js): sandboxed
    page.goto(f"{text_stack.api_url}/healthz")
    page.set_content(
        f'<iframe id="preview" sandbox="allow-scripts allow-same-origin" src="{preview.json()["url"]}" '
        'style="width: 1000px; height: 700px"></iframe>'
    )
    shown = page.frame_locator("#preview")
    shown.get_by_text("read-only", exact=False).wait_for(timeout=60_000)
    shown.get_by_text("<iframe srcdoc=", exact=False).first.wait_for()
    assert_text_only(shown, "preview")
    assert page.evaluate("() => window.__pwned === undefined")
