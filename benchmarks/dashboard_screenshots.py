"""Screenshots of the dashboard's Models and Rating rounds pages for the docs (docs/img/), in
headless Debian Chromium, on the browser tests' study (tests/kit/model_study.py: 75
simulated participants, NeatNet and Mean-Position fitted by `tidysim models fit`, a round rated
by simulated raters). Takes a few minutes (the fits and the round).

    .venv/bin/python benchmarks/dashboard_screenshots.py
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from playwright.sync_api import sync_playwright

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.kit import model_study as ms
from tests.kit.driver import launch_chromium

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "img"
VIEWPORT = {"width": 1366, "height": 900}
CHART_DRAWN = "(selector) => Boolean(Chart.getChart(document.querySelector(selector)))"


def shoot(study: ms.ModelStudy, browser) -> list[Path]:
    page = browser.new_page(viewport=VIEWPORT)
    page.set_default_timeout(600_000)  # a version's first use on the server loads it: minutes on a busy machine
    page.goto(f"{study.api_url}/dashboard")
    page.fill("#key", study.researcher_key)
    page.click("#sign-in button[type=submit]")
    page.wait_for_selector("#studies")

    page.goto(f"{study.api_url}/dashboard#/studies/{ms.STUDY}/models")
    page.wait_for_function(CHART_DRAWN, arg="#user-space canvas")
    labels = page.locator("#space-colour option").all_inner_texts()
    if "handedness" in labels:
        page.select_option("#space-colour", "handedness")
    page.click("#predict-go")
    page.wait_for_function(CHART_DRAWN, arg="#predicted-plot canvas")
    page.wait_for_function(CHART_DRAWN, arg="#own-plot canvas")
    page.evaluate("window.scrollTo(0, 0)")
    models = OUT / "dashboard-models.png"
    page.screenshot(path=str(models), full_page=True)

    page.goto(f"{study.api_url}/dashboard#/studies/{ms.STUDY}/ratings/{ms.ROUND}")
    page.wait_for_function(CHART_DRAWN, arg="#results canvas")
    ratings = OUT / "dashboard-ratings.png"
    page.screenshot(path=str(ratings), full_page=True)
    page.close()
    return [models, ratings]


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as playwright:
        study = ms.build(Path(tmp))
        browser = launch_chromium(playwright)
        try:
            for path in shoot(study, browser):
                print(path.relative_to(REPO))
        finally:
            browser.close()
            study.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
