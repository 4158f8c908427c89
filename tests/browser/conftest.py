"""Fixtures of the browser tests: the REST API + viser UI in this process (one per session) and
Debian's headless Chromium driven by Playwright (never a downloaded browser). Screenshots of every
open page land in test-artifacts/ when a test fails."""

from __future__ import annotations

import re
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import sync_playwright

from server.cli import main
from sim_scenes.truth import study_sidecar_path
from tests.browser.dashboard import SIMULATED_PARTICIPANTS, SIMULATED_STUDY, SimulatedStudy
from tests.kit.driver import CHROMIUM, CONTEXT_OPTIONS, Stack, launch_chromium

ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"


@pytest.fixture(scope="session")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    running = Stack(tmp_path_factory.mktemp("browser-stack"))
    yield running
    running.stop()


@pytest.fixture(scope="session")
def simulated_study(stack: Stack) -> SimulatedStudy:
    """The dashboard tests' simulated study (tests/browser/dashboard.py), built once per session."""
    truth = study_sidecar_path(stack.settings.data_dir, SIMULATED_STUDY)
    study = ["--study", SIMULATED_STUDY, "--participants", str(SIMULATED_PARTICIPANTS), "--seed", "0", "--truth", str(truth)]
    assert main(["simulate", "--url", stack.api_url, "--key", stack.researcher_key, *study]) == 0
    return SimulatedStudy(SIMULATED_STUDY, SIMULATED_PARTICIPANTS, truth)


@pytest.fixture(scope="session")
def browser() -> Iterator[object]:
    """The one Playwright of this process: between calls, its sync API keeps its event loop marked
    as running in the main thread, so a second sync_playwright() there fails ("using Playwright
    Sync API inside the asyncio loop") for as long as this session's one lives. Every browser
    test takes its pages from here."""
    if shutil.which(CHROMIUM) is None:
        pytest.fail(f"Debian Chromium is required at {CHROMIUM} (make browser)")

    with sync_playwright() as playwright:
        chromium = launch_chromium(playwright)
        yield chromium
        chromium.close()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    report = yield
    if report.when == "call":
        item.stash[_FAILED] = report.failed
    return report


_FAILED = pytest.StashKey[bool]()


@pytest.fixture
def new_page(browser, request: pytest.FixtureRequest) -> Iterator[object]:
    """Factory: a page in a fresh browser context (own localStorage, like another person);
    keyword arguments replace context options (e.g. `**DEVICES["phone"]`, driver.py)."""
    contexts = []

    def make(**options):
        context = browser.new_context(**{**CONTEXT_OPTIONS, **options})
        context.set_default_timeout(45_000)
        contexts.append(context)
        return context.new_page()

    yield make
    if request.node.stash.get(_FAILED, False):
        ARTIFACTS.mkdir(exist_ok=True)
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", request.node.nodeid)
        for i, context in enumerate(contexts):
            for j, page in enumerate(context.pages):
                try:
                    page.screenshot(path=str(ARTIFACTS / f"{name}-{i}-{j}.png"), timeout=15_000)
                except Exception:  # a screenshot must never hide the real failure
                    pass
    for context in contexts:
        context.close()


@pytest.fixture
def page(new_page):
    return new_page()
