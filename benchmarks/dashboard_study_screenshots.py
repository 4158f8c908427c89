"""Screenshots of the dashboard's study pages for the docs (docs/img/dashboard-*.png), in headless
Debian Chromium on a laptop-sized window, of a 75-participant simulated study.

    .venv/bin/python benchmarks/dashboard_study_screenshots.py

The study goes through the REST API as `tidysim simulate` sends it (its truth sidecar where the
server looks for it); the pages are the ones the browser tests walk through.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from playwright.sync_api import sync_playwright

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.cli import main as cli
from sim_scenes.truth import study_sidecar_path
from tests.kit.driver import Stack, launch_chromium

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "img"
STUDY = "pilot75"
VIEWPORT = {"width": 1366, "height": 900}


def main() -> None:
    stack = Stack(Path(tempfile.mkdtemp(prefix="dashboard-shots-")))
    truth = study_sidecar_path(stack.settings.data_dir, STUDY)
    simulate = ["simulate", "--url", stack.api_url, "--key", stack.researcher_key, "--study", STUDY]
    assert cli([*simulate, "--participants", "75", "--seed", "0", "--truth", str(truth)]) == 0
    participant = stack.http.get(f"/api/studies/{STUDY}/participants", params={"q": "sim-0001"}).json()[0]["participant_id"]
    base = f"{stack.api_url}/dashboard#/studies/{STUDY}"
    shots = {
        "overview": (base, "#stat-enrolled"),
        "participants": (f"{base}/participants", "#participants-table tbody tr"),
        "participant": (f"{base}/participants/{participant}", "#arrangement-plots canvas"),
        "scene": (f"{base}/scenes/office", "#mean-table tr[data-object]"),
        "data": (f"{base}/data", "#audit-log tbody tr"),
        "edit": (f"{base}/edit", "#study-form"),
    }
    OUT.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        signed_out = browser.new_page(viewport=VIEWPORT)
        signed_out.goto(f"{stack.api_url}/dashboard")
        signed_out.locator("#sign-in").wait_for()
        signed_out.screenshot(path=str(OUT / "dashboard-sign-in.png"))
        context = browser.new_context(viewport=VIEWPORT)
        context.add_init_script(f"sessionStorage.setItem('tidysim.researcherKey', '{stack.researcher_key}')")
        page = context.new_page()
        for name, (url, ready) in shots.items():
            page.goto(url)
            page.reload()  # the key from the init script again, and a fresh page
            page.locator(ready).first.wait_for()
            page.wait_for_load_state("networkidle")
            page.screenshot(path=str(OUT / f"dashboard-{name}.png"), full_page=name != "edit")
            print("wrote", OUT / f"dashboard-{name}.png")
        page.goto(f"{base}/participants/{participant}")
        page.reload()
        page.locator("figure[data-scene='office']").get_by_role("button", name="View in 3D").click()
        page.frame_locator("#preview-3d iframe").get_by_text("read-only").wait_for(timeout=60_000)
        page.wait_for_timeout(3000)  # the meshes' first frames (a picture, not a test)
        page.screenshot(path=str(OUT / "dashboard-3d-view.png"))
        browser.close()
    stack.stop()


if __name__ == "__main__":
    main()
