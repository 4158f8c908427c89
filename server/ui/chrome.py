"""What surrounds the 3D view inside the viser page: viser's developer chrome hidden, keyboard
controls, the "ready" signal to the frame page, and one modal message at a time.

The frame page (static/simulator.js) keeps a loading screen over the viser iframe until the view
posts "tidysim:ready". viser runs no script the server sends, but its HTML element sets
innerHTML, where an image's `onerror` handler runs: that handler installs, once per page, a
style sheet hiding viser's own panel header (connection status, settings with the websocket URL)
and notifications (e.g. the software-WebGL warning) and laying out small screens (below), and the
keyboard map below; `reveal` then posts "ready" after two frames, so the scene has been drawn.
`install` sends the same handler without the signal, as a tab connects: the layout is in place
before the first scene is framed.

Small screens held upright (a phone, a tablet) get the side panel as a sheet along the bottom,
SHEET_HEIGHT of the screen, the whole width, and the 3D canvas shrinks to the rest: the canvas is
then exactly the part of the screen the panel leaves free, so framing it (server/ui/look.py)
fits the surface into what the participant sees, and a drop's pointer ray is laid through the
canvas the browser reports. Below viser's mobile breakpoint (36em) that is viser's own bottom
sheet, made full-width and taken out of the canvas's way; above it, viser's right-docked region
moved to the bottom (viser's dock attributes `data-dock-root`, `data-dock-region`). A phone held
sideways keeps the column on the right, SIDE_WIDTH of the screen wide. Touch works
as viser's camera controls do it: one finger turns the view, two pinch to zoom and pan.

Keyboard: keys are turned into clicks on the side panel's buttons (the server sees exactly what a
mouse click sends), at most one per KEY_SPACING_MS. While an object is selected,
viser's own camera keys are held back. The panel's top part stays pinned while the rest scrolls
(PIN_LAST).
"""

from __future__ import annotations

import html
import json
import math
import threading
from collections.abc import Callable
from concurrent.futures import Executor
from typing import TYPE_CHECKING

import viser

if TYPE_CHECKING:
    from server.ui.viser_compat import GuiModalHandle

READY_MESSAGE = "tidysim:ready"
BRAND = (46, 125, 96)  # the theme colour (StudyUi configures it for every tab)
MOVE_STEP = 0.05  # metres per arrow key press
FINE_STEP = 0.01  # with Shift
ROTATE_STEP = math.radians(15)

# Button labels the keyboard map clicks (server/ui/app.py creates buttons with these labels).
MOVE_BUTTONS = {"ArrowLeft": "◀", "ArrowRight": "▶", "ArrowUp": "▲", "ArrowDown": "▼"}
FINE_BUTTONS = {"ArrowLeft": "◁", "ArrowRight": "▷", "ArrowUp": "△", "ArrowDown": "▽"}
# (dx, dy) in table coordinates: up = away from the participant.
MOVE_DIRECTIONS = {"◀": (-1, 0), "▶": (1, 0), "▲": (0, 1), "▼": (0, -1)}
FINE_DIRECTIONS = {"◁": (-1, 0), "▷": (1, 0), "△": (0, 1), "▽": (0, -1)}
# the rater's quick-pick buttons
KEY_BUTTONS = {
    "KeyQ": "Rotate left 15°",
    "KeyE": "Rotate right 15°",
    "KeyN": "Select next object",
    "Delete": "Back to the list",
    "Backspace": "Back to the list",
    "Escape": "Deselect",
    **{f"Digit{d}": str(d) for d in range(10)},
}

# The side panel's top (which scene, the save status, Finish / Next scene, down to this button)
# stays pinned while the rest of the panel (the task, the selected object's controls, a long
# inventory) scrolls under it, as long as the panel is at least PIN_ROOM times as tall as that
# top (a phone's bottom sheet is). Its background covers the panel's whole width. (Sticky
# elements stick only below their last clipping ancestor: viser's wrappers between the panel's
# scroll area and its items clip with `overflow: hidden`, which becomes `clip`, the same clipping
# without a scroll container.)
PIN_LAST = "Reset view"
PIN_ROOM = 1.6

SHEET_HEIGHT = 28  # per cent of the screen's height the bottom sheet takes on an upright small screen
SIDE_WIDTH = 28  # per cent of the screen's width the panel takes on a phone held sideways
MOBILE_BREAKPOINT = 36  # em: viser's mobile layout (Mantine's `xs`), its bottom sheet, up to this width
EM = 16  # CSS pixels per em in the media queries below (the browser's default font size)
DOCK_EDGE = 4  # CSS pixels viser's right-docked region is wider than the panel width it is given

# viser's browser client sends GUI messages at most every 50 ms and drops all but the last one
# of each window: key presses are clicked one after the other, this far apart, so none is lost.
KEY_SPACING_MS = 80

HIDDEN_CHROME_CSS = (
    ".mantine-Notifications-root{display:none!important}"
    'div:has(> svg[class*="tabler-icon-cloud"]){display:none!important}'
    # A slider's number box at a negative value (the rating view's "not rated yet" notch, the only
    # slider that goes below 0) shows a dash, not the number: "-0.5" reads like a rating.
    '.mantine-Slider-root+.mantine-NumberInput-root:has(input[value^="-"]) input{color:transparent}'
    '.mantine-Slider-root+.mantine-NumberInput-root:has(input[value^="-"]) .mantine-NumberInput-wrapper::after'
    '{content:"–";position:absolute;inset:0;display:flex;align-items:center;justify-content:center;'
    "pointer-events:none}"
)

# viser eases its docked regions' width and the canvas's insets over 160 ms when the panel docks:
# under software WebGL the canvas was then resized (its drawing buffer reallocated, the scene drawn
# and the camera reported) once at an intermediate width and again at the final one. The panel
# docks once, as the tab connects; the dock root's own boxes (the canvas's box, the regions and
# their shadows) take their place at once.
DOCK_MOTION_CSS = "[data-dock-root]>*{transition:none!important}"

# viser's mobile layout: its canvas box and bottom sheet are the two children of one flex row.
_ROW = "div:has(> div canvas):has(> .mantine-Paper-root)"
_SHEET = "div:has(> div canvas) > .mantine-Paper-root"
LAYOUT_CSS = (
    f"@media (max-width:{MOBILE_BREAKPOINT}em){{"
    f"{_ROW}{{flex-direction:column!important}}"
    f"{_ROW} > div:has(canvas){{flex:1 1 0!important;min-height:0!important;height:auto!important}}"
    f"{_SHEET}{{position:relative!important;inset:auto!important;width:auto!important;"
    f"height:{SHEET_HEIGHT}%!important;max-height:none!important;flex:none!important}}"
    f"{_SHEET} .mantine-ScrollArea-content > div{{width:auto!important}}}}"
    # An upright screen wider than that: viser's right-docked region becomes the bottom sheet. Its
    # handle and resizer (drag the region sideways, fold it to a strip) have no meaning there.
    f"@media (min-width:{MOBILE_BREAKPOINT + 0.01}em) and (orientation:portrait){{"
    f"[data-dock-root] > div:first-child{{right:0!important;bottom:{SHEET_HEIGHT}%!important}}"
    '[data-dock-region="right"],[data-dock-root] > div:has(+ [data-dock-region="right"])'
    f"{{top:{100 - SHEET_HEIGHT}%!important;width:100%!important}}"
    '[data-dock-region="right"] > div:nth-child(2) > div{width:100%!important}'
    '[data-dock-region-resize],[data-dock-region-handle],[data-dock-region="right"] [data-dock-header]'
    "{display:none!important}}"
    # A phone held sideways: the column narrows to SIDE_WIDTH of the screen.
    f"@media (max-height:{MOBILE_BREAKPOINT}em) and (orientation:landscape){{"
    f"[data-dock-root] > div:first-child{{right:{SIDE_WIDTH}%!important}}"
    '[data-dock-region="right"],[data-dock-root] > div:has(+ [data-dock-region="right"])'
    f"{{width:{SIDE_WIDTH}%!important}}"
    '[data-dock-region="right"] > div:nth-child(2) > div{width:100%!important}'
    '[data-dock-region-resize],[data-dock-region-handle],[data-dock-region="right"] [data-dock-header]'
    "{display:none!important}}"
)


def docked_canvas(width: float, height: float, panel_width: float) -> tuple[float, float]:
    """The scene canvas's size (CSS pixels) in a `width` x `height` window once the side panel is
    docked on the right `panel_width` wide and LAYOUT_CSS applies: the same cases as its media
    queries (an upright screen or one below the breakpoint: the bottom sheet; a low one held
    sideways: the narrow column; otherwise viser's docked column)."""
    breakpoint = MOBILE_BREAKPOINT * EM
    if width <= breakpoint or height >= width:
        return width, height * (1 - SHEET_HEIGHT / 100)
    if height <= breakpoint:
        return width * (1 - SIDE_WIDTH / 100), height
    return max(width - panel_width - DOCK_EDGE, 1.0), height


_INSTALL_JS = """
if (!window.tidysimInstalled) {
  window.tidysimInstalled = true;
  var style = document.createElement('style');
  style.textContent = CSS;
  document.head.appendChild(style);
  var visibleButton = function (label) {
    return Array.prototype.find.call(document.querySelectorAll('button'), function (b) {
      return b.innerText.trim() === label && b.offsetParent !== null;
    });
  };
  var due = 0;
  window.addEventListener('keydown', function (event) {
    var t = event.target;
    if (t && (t.tagName === 'INPUT' || t.tagName === 'TEXTAREA' || t.isContentEditable)) return;
    var label = (event.shiftKey ? FINE : MOVE)[event.code] || KEYS[event.code];
    var button = label && visibleButton(label);
    if (!button || button.disabled) return;
    event.preventDefault();
    event.stopImmediatePropagation();
    var now = Date.now();
    var at = Math.max(now, due + SPACING);
    due = at;
    setTimeout(function () {
      var current = visibleButton(label);
      if (current && !current.disabled) current.click();
    }, at - now);
  }, true);
  var pinned = [];
  var pinTop = function () {
    var last = visibleButton(PIN_LAST);
    var item = last;
    while (item && item.parentElement && item.parentElement.children.length === 1) item = item.parentElement;
    var container = item && item.parentElement;
    var viewport = container && container.closest('.mantine-ScrollArea-viewport');
    var top = [];
    if (viewport) {
      var gap = parseFloat(getComputedStyle(container).rowGap) || 0;
      var offset = 0;
      for (var i = 0; i < container.children.length; i++) {
        var child = container.children[i];
        var margins = getComputedStyle(child);
        top.push(offset);
        offset += child.offsetHeight + (parseFloat(margins.marginTop) || 0) + (parseFloat(margins.marginBottom) || 0) + gap;
        if (child === item) break;
      }
      if (offset * PIN_ROOM > viewport.clientHeight) top = [];
    }
    pinned.forEach(function (el) { el.style.position = ''; el.style.top = ''; el.style.zIndex = ''; el.style.background = ''; el.style.boxShadow = ''; });
    pinned = [];
    if (!top.length) return;
    for (var up = container.parentElement; up && up !== viewport; up = up.parentElement) {
      if (getComputedStyle(up).overflowY === 'hidden') up.style.overflow = 'clip';
    }
    var paper = container.closest('.mantine-Paper-root') || document.body;
    var background = getComputedStyle(paper).backgroundColor;
    for (var j = 0; j < top.length; j++) {
      var el = container.children[j];
      el.style.position = 'sticky';
      el.style.top = top[j] + 'px';
      el.style.zIndex = '2';
      el.style.background = background;
      var right = Math.max(10, container.clientWidth - el.offsetWidth + 10);
      el.style.boxShadow = right + 'px 0 0 ' + background + ', -10px 0 0 ' + background
        + (j === top.length - 1 ? ', 0 6px 6px -6px rgba(0, 0, 0, 0.25)' : '');
      pinned.push(el);
    }
  };
  var pinDue = false;
  var schedulePin = function () {
    if (pinDue) return;
    pinDue = true;
    requestAnimationFrame(function () { pinDue = false; pinTop(); });
  };
  new MutationObserver(schedulePin).observe(document.body, { childList: true, subtree: true, characterData: true });
  window.addEventListener('resize', schedulePin);
}
"""
# Told once the page has drawn a frame with what was sent before this element: a task queued from
# an animation frame callback runs after that frame's rendering. (A second animation frame waited
# for one more software-rendered frame, 150-500 ms, before the loading screen could go.)
_READY_JS = "requestAnimationFrame(function () { setTimeout(function () { parent.postMessage(READY, '*'); }, 0); });"


def _install_js(ready: bool) -> str:
    constants = {
        "CSS": HIDDEN_CHROME_CSS + DOCK_MOTION_CSS + LAYOUT_CSS,
        "MOVE": MOVE_BUTTONS,
        "FINE": FINE_BUTTONS,
        "KEYS": KEY_BUTTONS,
        "READY": READY_MESSAGE,
        "SPACING": KEY_SPACING_MS,
        "PIN_LAST": PIN_LAST,
        "PIN_ROOM": PIN_ROOM,
    }
    prelude = "".join(f"var {name} = {json.dumps(value)};" for name, value in constants.items())
    body = " ".join(line.strip() for line in _INSTALL_JS.splitlines()) + (_READY_JS if ready else "")
    return "(function () {" + prelude + body + "})()"


def _onerror_html(script: str) -> str:
    return f'<img alt="" hidden src="data:," onerror="{html.escape(script, quote=True)}">'


INSTALL_HTML = _onerror_html(_install_js(ready=False))
READY_HTML = _onerror_html(_install_js(ready=True))


def install(client: viser.ClientHandle) -> None:
    """Install the page's style sheet (hidden chrome, the small-screen layout) and keyboard map
    now, without telling the frame page anything (idempotent; a GUI reset leaves them)."""
    client.gui.add_html(INSTALL_HTML)


def reveal(client: viser.ClientHandle) -> None:
    """Tell the frame page that what the participant should see is on screen (idempotent)."""
    client.gui.add_html(READY_HTML)


def repeatable(on_press: Callable[[str], None], executor: Executor) -> Callable:
    """A button group's click callback that fires on every press, the same button twice included.
    viser reports a button group only when its value changes, so the value is cleared at once, on
    viser's event loop (an async callback runs there before the next message is handled), and
    `on_press(option)` runs on `executor`."""

    async def clicked(event: viser.GuiEvent) -> None:
        value = event.target.value
        if value == "":
            return  # the reset below, which viser reports like a press
        event.target.value = ""
        executor.submit(on_press, value)

    return clicked


class MessageBox:
    """One modal message at a time in one tab (a new one replaces the old)."""

    def __init__(self, client: viser.ClientHandle) -> None:
        self.client = client
        self._lock = threading.Lock()
        self._modal: GuiModalHandle | None = None

    def show(self, title: str, body: str, closable: bool = False, html_body: bool = False) -> None:
        with self._lock:
            if self._modal is not None:
                self._modal.close()
            self._modal = self.client.gui.add_modal(title)
            with self._modal:
                if html_body:
                    self.client.gui.add_html(body)
                else:
                    self.client.gui.add_markdown(body)
                if closable:
                    self.client.gui.add_button("Close").on_click(lambda _e: self.close())
        reveal(self.client)

    def close(self) -> None:
        with self._lock:
            if self._modal is not None:
                self._modal.close()
                self._modal = None
