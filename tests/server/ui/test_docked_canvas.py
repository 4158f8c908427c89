"""The docked canvas's shape the 3D app frames the first scene for, from the window's size the
frame page tells it (server/ui/chrome.py docked_canvas, server/ui/app.py docked_aspect). The
browser test tests/browser/test_small_screens.py checks the same shapes against real canvases."""

from __future__ import annotations

import pytest

from server.ui.app import docked_aspect
from server.ui.chrome import docked_canvas
from server.ui.panel import PANEL_WIDTH


@pytest.mark.parametrize(
    ("window", "canvas"),
    [
        ((1366, 768), (1032, 768)),  # a laptop: viser's column on the right
        ((390, 844), (390, 607.7)),  # an upright phone: the bottom sheet
        ((768, 1024), (768, 737.3)),  # an upright tablet: the bottom sheet
        ((844, 390), (607.7, 390)),  # a phone held sideways: the narrow column
        ((560, 400), (560, 288)),  # below the breakpoint, held sideways: still the bottom sheet
    ],
)
def test_the_docked_canvas_follows_the_layouts_media_queries(window, canvas) -> None:
    assert docked_canvas(*window, PANEL_WIDTH) == pytest.approx(canvas, abs=0.1)


def test_the_window_size_from_the_websocket_url() -> None:
    assert docked_aspect("1366x768") == pytest.approx(1032 / 768)
    for unusable in (None, "", "1366", "axb", "0x768", "1366x-1", "1e9x768", "1366x768x2"):
        assert docked_aspect(unusable) is None
