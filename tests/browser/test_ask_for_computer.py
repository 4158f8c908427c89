"""The study setting "ask for a computer": a phone or tablet opening the study link is asked to come
back on a desktop or laptop with the same link, and never reaches the consent; a computer sees
the consent as ever, and so does a phone when the study does not ask for a computer."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from playwright.sync_api import expect

from tests.kit.driver import CONTEXT_OPTIONS

pytestmark = pytest.mark.browser


# Chromium's mobile emulation: a touch screen, no mouse (pointer: coarse, no fine pointer).
def touch_screen(width: int, height: int) -> dict:
    return {
        "viewport": {"width": width, "height": height},
        "screen": {"width": width, "height": height},
        "is_mobile": True,
        "has_touch": True,
    }


PHONE = touch_screen(390, 844)
TABLET = touch_screen(768, 1024)
HEADING = "Please use a computer for this study"


@pytest.fixture
def device_page(browser) -> Iterator:
    """Factory: a page in a fresh context emulating the given device."""
    contexts = []

    def make(device: dict):
        contexts.append(browser.new_context(**{**CONTEXT_OPTIONS, **device}))
        contexts[-1].set_default_timeout(45_000)
        return contexts[-1].new_page()

    yield make
    for context in contexts:
        context.close()


@pytest.mark.parametrize("device", [PHONE, TABLET], ids=["phone", "tablet"])
def test_a_phone_or_tablet_is_asked_for_a_computer_and_never_sees_the_consent(stack, device_page, device) -> None:
    study = stack.create_study(
        f"computer-{device['viewport']['width']}",
        ["abstract_1"],
        ask_for_computer=True,
        consent_text="Please read this consent text.",
    )
    page = device_page(device)
    link = f"{stack.api_url}/study/{study}?PROLIFIC_PID=P-phone&STUDY_ID=S1&SESSION_ID=X1"
    page.goto(link)
    expect(page.get_by_role("heading", name=HEADING)).to_be_visible()
    expect(page.get_by_text("desktop or laptop computer with a mouse")).to_be_visible()
    expect(page.locator("#study-link")).to_have_text(link)  # the same link, to open on the computer
    assert page.get_by_text("Please read this consent text.").count() == 0
    assert page.get_by_role("button", name="I agree").count() == 0
    assert page.get_by_role("button", name="I do not agree").count() == 0
    assert stack.participants(study) == []
    assert page.evaluate("() => Object.keys(localStorage)") == []


def test_a_computer_sees_the_consent_of_a_study_that_asks_for_one(stack, page) -> None:
    study = stack.create_study(
        "computer-desktop", ["abstract_1"], ask_for_computer=True, consent_text="Please read this consent text."
    )
    page.goto(f"{stack.api_url}/study/{study}?PROLIFIC_PID=P-desk")
    expect(page.get_by_text("Please read this consent text.")).to_be_visible()
    expect(page.get_by_role("button", name="I agree")).to_be_visible()
    assert page.get_by_role("heading", name=HEADING).count() == 0


def test_a_phone_sees_the_consent_when_the_study_does_not_ask_for_a_computer(stack, device_page) -> None:
    study = stack.create_study("any-device", ["abstract_1"], consent_text="Please read this consent text.")
    page = device_page(PHONE)
    page.goto(f"{stack.api_url}/study/{study}")
    expect(page.get_by_text("Please read this consent text.")).to_be_visible()
    expect(page.get_by_role("button", name="I agree")).to_be_visible()
    assert page.get_by_role("heading", name=HEADING).count() == 0
