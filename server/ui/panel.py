"""The side panel of a participant's scene: what to do, the save status, the actions, the selected
object and the inventory. Built once per scene (SidePanel), each button's callback next to it;
the scene editor (server/ui/editor.py) tells it what changed through the `show_*` methods."""

from __future__ import annotations

import re
from collections.abc import Callable
from concurrent.futures import Executor
from typing import TYPE_CHECKING

import viser

from server.ui import chrome
from server.ui.look import surface_word
from server.ui.session import SaveStatus
from sim_scenes.schema import Scene

if TYPE_CHECKING:
    from server.ui.editor import SceneEditor

PANEL_WIDTH = 330
# viser renders markdown with its raw HTML unsanitised (its Markdown.tsx): researcher text (scene
# titles, instructions, object labels) goes in backslash-escaped, every ASCII punctuation mark a
# literal (CommonMark), so `<iframe ...>`, `[a](javascript:...)` or `**` are shown as typed.
_MARKDOWN_PUNCTUATION = re.compile(r"""([!"#$%&'()*+,\-./:;<=>?@\[\\\]^_`{|}~])""")


def plain(text: str) -> str:
    """`text` for viser's markdown, shown as the text it is (line breaks kept)."""
    return _MARKDOWN_PUNCTUATION.sub(r"\\\1", text)


STATUS_TEXT: dict[SaveStatus, str] = {
    "saved": "✓ All changes saved",
    "saving": "Saving…",
    "reconnecting": "**⚠ Connection to the study server lost — reconnecting.** Keep going: nothing is lost.",
    "stopped": "⚠ This scene can no longer be changed.",
}


class SidePanel:
    """The GUI of one scene in one tab. Top to bottom: which scene, save status, the actions
    (always in view, even when the list below scrolls on a small screen), what to do, the
    selected object, then the inventory."""

    def __init__(
        self,
        client: viser.ClientHandle,
        editor: SceneEditor,
        position: int,
        total: int,
        on_next: Callable[[], None],
        executor: Executor,
    ) -> None:
        scene = editor.scene
        self.scene, self.position, self.total = scene, position, total
        word = surface_word(scene)
        gui = client.gui
        # A tab's GUI reset keeps the main panel where the tab docked it (server/ui/app.py):
        # docking it again here re-ran viser's dock animation, the canvas widening and narrowing
        # again, and the framed camera with it.
        gui.reset()
        gui.add_markdown(scene_title(scene, position, total))
        self.progress = gui.add_progress_bar(100.0 * position / max(total, 1), color="teal")
        self.status = gui.add_markdown(STATUS_TEXT["saved"])

        last = position + 1 >= total
        self.next_button = gui.add_button(
            "Finish" if last else "Next scene",
            icon=viser.Icon.CHECK if last else viser.Icon.ARROW_RIGHT,
            disabled=True,
            color="green",
            hint="Enabled once every object is placed",
        )
        self.next_button.on_click(lambda _e: on_next())
        reset_view = gui.add_button("Reset view", icon=viser.Icon.FOCUS_CENTERED, color="gray")
        reset_view.on_click(lambda _e: editor.reset_view())
        # Below the pinned top (chrome.PIN_LAST), so that on a phone's short sheet the list keeps room.
        gui.add_markdown(scene_task(scene, position))

        self.overlap = gui.add_markdown("", visible=False)
        self.edge = gui.add_markdown("", visible=False)
        self.selected_note = gui.add_markdown("")
        self.select_next = gui.add_button(
            chrome.KEY_BUTTONS["KeyN"], icon=viser.Icon.POINTER, color="gray", visible=False, hint="Key N"
        )
        self.select_next.on_click(lambda _e: editor.select_next())

        # Shown while an object is selected.
        move = gui.add_button_group(
            f"Move {chrome.MOVE_STEP * 100:.0f} cm",
            tuple(chrome.MOVE_DIRECTIONS),
            visible=False,
            hint="Arrow keys (▲ = away from you)",
        )

        def mover(directions: dict[str, tuple[int, int]], step: float) -> Callable[[str], None]:
            def move_by(value: str) -> None:
                if value in directions:
                    editor.nudge(directions[value], step)

            return move_by

        move.on_click(chrome.repeatable(mover(chrome.MOVE_DIRECTIONS, chrome.MOVE_STEP), executor))
        fine = gui.add_button_group(
            f"Move {chrome.FINE_STEP * 100:.0f} cm", tuple(chrome.FINE_DIRECTIONS), visible=False, hint="Shift + arrow keys"
        )
        fine.on_click(chrome.repeatable(mover(chrome.FINE_DIRECTIONS, chrome.FINE_STEP), executor))

        def rotate_by(delta: float) -> None:
            if editor.selected:
                editor.rotate(editor.selected, delta)

        def put_selected_back() -> None:
            if editor.selected:
                editor.unplace(editor.selected)

        rotate_left = gui.add_button(chrome.KEY_BUTTONS["KeyQ"], icon=viser.Icon.ROTATE_2, visible=False, hint="Key Q")
        rotate_left.on_click(lambda _e: rotate_by(chrome.ROTATE_STEP))
        rotate_right = gui.add_button(chrome.KEY_BUTTONS["KeyE"], icon=viser.Icon.ROTATE_CLOCKWISE_2, visible=False, hint="Key E")
        rotate_right.on_click(lambda _e: rotate_by(-chrome.ROTATE_STEP))
        put_back = gui.add_button(
            chrome.KEY_BUTTONS["Delete"], icon=viser.Icon.ARROW_BACK_UP, visible=False, color="gray", hint="Delete key"
        )
        put_back.on_click(lambda _e: put_selected_back())
        deselect = gui.add_button(chrome.KEY_BUTTONS["Escape"], icon=viser.Icon.X, visible=False, color="gray", hint="Esc key")
        deselect.on_click(lambda _e: editor.select(None))
        self.selection_buttons = [move, fine, rotate_left, rotate_right, put_back, deselect]

        self.inventory_note = gui.add_markdown("")
        self._shown_inventory: set[str] | None = None
        self.inventory_buttons: dict[str, viser.GuiButtonHandle] = {}
        for obj in scene.objects:
            button = gui.add_button(obj.label, icon=viser.Icon.PLUS, hint=f"Put the {obj.label.lower()} on the {word}")
            button.on_click(placer(editor, obj.id))
            self.inventory_buttons[obj.id] = button
        gui.add_markdown(how_to_text(word))

    def show_status(self, status: SaveStatus) -> None:
        text = STATUS_TEXT[status]
        if self.status.content != text:
            self.status.content = text

    def show_inventory(self, inventory: list[str]) -> None:
        """The objects still to place, the progress bar and what may be done next."""
        left = set(inventory)
        if left == self._shown_inventory:  # every drag update asks; only placing changes it
            return
        self._shown_inventory = left
        word = surface_word(self.scene)
        for oid, button in self.inventory_buttons.items():
            if button.visible != (oid in left):
                button.visible = oid in left
        note = (
            f"**Objects to place ({len(left)} left)** — click one to put it on the {word}:"
            if left
            else f"**All objects are on the {word}.** Arrange them as you like, then continue."
        )
        if self.inventory_note.content != note:
            self.inventory_note.content = note
        # The bar fills as objects are placed: finished scenes plus this scene's placed share.
        placed_share = 1 - len(left) / max(len(self.scene.objects), 1)
        progress = round(100.0 * (self.position + placed_share) / max(self.total, 1), 1)
        if self.progress.value != progress:
            # viser defines this setter apart from its getter, which mypy then takes for read-only
            self.progress.value = progress  # type: ignore[misc]  # viser declares the setter apart from the getter
        # "Click an object to select it" only makes sense once something is on the surface.
        anything_placed = len(left) < len(self.scene.objects)
        if self.selected_note.visible != anything_placed:
            self.selected_note.visible = anything_placed
        if self.select_next.visible != anything_placed:
            self.select_next.visible = anything_placed
        if self.next_button.disabled != bool(left):
            self.next_button.disabled = bool(left)

    def show_selection(self, object_id: str | None) -> None:
        self.selected_note.content = (
            f"**Selected: {plain(self.scene.object(object_id).label)}**"
            if object_id is not None
            else f"<small>Click an object on the {surface_word(self.scene)} to select it.</small>"
        )
        for button in self.selection_buttons:
            button.visible = object_id is not None

    def show_overlaps(self, overlapping: set[str]) -> None:
        labels = [plain(self.scene.object(o).label) for o in self.scene.object_ids if o in overlapping]
        note = f"**Overlapping:** {', '.join(labels)} — move them apart." if labels else ""
        if self.overlap.content != note:  # every drag update asks; most change nothing
            self.overlap.content = note
            self.overlap.visible = bool(labels)

    def show_edge_stop(self, object_id: str | None) -> None:
        """Say that the edge rule stopped an object (None: it did not)."""
        note = (
            f"**The {plain(self.scene.object(object_id).label.lower())} stopped at the edge** — objects stay "
            f"fully on the {surface_word(self.scene)}."
            if object_id is not None
            else ""
        )
        if self.edge.content != note:
            self.edge.content = note
            self.edge.visible = object_id is not None


def placer(editor: SceneEditor, object_id: str) -> Callable[[viser.GuiEvent], None]:
    """An inventory button's click: put its object on the surface."""
    return lambda _event: editor.place(object_id)


def scene_title(scene: Scene, position: int, total: int) -> str:
    """Which scene this is, in one line."""
    return f"**Scene {position + 1} of {total}** · {plain(scene.title)}"


def scene_task(scene: Scene, position: int) -> str:
    """The scene's task, and on the first scene a one-line start."""
    text = plain(scene.instructions)
    if position == 0:
        text += (
            f"\n\n**How to start:** click (or tap) an object in the list below to put it on the "
            f"{surface_word(scene)}, then drag it where you want it."
        )
    return text


def how_to_text(word: str) -> str:
    """What the controls of this view do (mouse, touch and keyboard), in the participant's words."""
    return (
        f"<small>**Mouse:** click an object in the list to put it on the {word} · drag an object to move it · "
        "drag the ring around the selected object to turn it · drag the background to look around, "
        "scroll to zoom, right-drag to pan.<br>"
        f"**Touch:** tap an object in the list to put it on the {word} · drag an object with one finger to "
        "move it · drag the ring to turn it · drag the background to look around, pinch to zoom, "
        "drag with two fingers to pan.<br>"
        f"**Keyboard:** Tab to a list entry and press Enter to place it · N selects the next object · "
        f"arrow keys move it {chrome.MOVE_STEP * 100:.0f} cm (Shift: {chrome.FINE_STEP * 100:.0f} cm; ▲ = away from you) · "
        "Q / E turn it 15° · Delete puts it back · Esc deselects.</small>"
    )
