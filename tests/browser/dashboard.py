"""Shared by the dashboard's browser tests: the 75-participant simulated study of the browser
stack (built once per session by the `simulated_study` fixture of conftest.py, with `tidysim
simulate` through the live REST API, its truth sidecar where the server looks for it), signing
in, and console errors."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tests.kit.driver import Stack

SIMULATED_STUDY = "dash75"
SIMULATED_PARTICIPANTS = 75
KEY_STORAGE = "tidysim.researcherKey"


@dataclass(frozen=True)
class SimulatedStudy:
    name: str
    participants: int
    truth: Path


class ConsoleErrors(list):
    """Console errors and uncaught exceptions of a page (expected failed requests filtered by the caller)."""

    def __init__(self, page) -> None:
        super().__init__()
        page.on("console", lambda message: self.append(message.text) if message.type == "error" else None)
        page.on("pageerror", lambda error: self.append(str(error)))


def sign_in(page, stack: Stack, key: str | None = None, hash_: str = "#/studies") -> ConsoleErrors:
    """Open the dashboard, sign in with `key` (default: the stack's admin key) and go to `hash_`."""
    errors = ConsoleErrors(page)
    page.goto(f"{stack.api_url}/dashboard{hash_}")
    page.fill("#key", key or stack.researcher_key)
    page.get_by_role("button", name="Sign in").click()
    page.locator("#sign-in").wait_for(state="detached")
    return errors


def chart_data(page, selector: str) -> list[dict]:
    """The datasets of the Chart.js chart drawn on `selector`: label, objectId, role and points."""
    return page.evaluate(
        "(s) => Chart.getChart(document.querySelector(s)).data.datasets.map(d => "
        "({label: d.label, objectId: d.objectId || null, role: d.role || null, points: d.data.map(p => [p.x, p.y, p.participant || null])}))",
        selector,
    )
