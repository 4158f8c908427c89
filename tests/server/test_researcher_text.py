"""Researcher text (scene titles, instructions, object labels) is text in the 3D app: viser renders
markdown with its raw HTML unsanitised, so each payload must reach it escaped. Rendered here with
markdown-it with raw HTML on, as viser's client does: only the app's own markup comes out."""

from __future__ import annotations

from html.parser import HTMLParser
from types import SimpleNamespace

import pytest
from markdown_it import MarkdownIt

from server.ui.panel import SidePanel, plain, scene_task, scene_title
from sim_scenes.catalog import get_scene

PAYLOADS = [
    "<iframe srcdoc=\"<script>parent.postMessage(localStorage.getItem('tidysim:pilot'), '*')</script>\"></iframe>",
    "<img src=x onerror=\"fetch('https://evil.example/?'+localStorage.getItem('tidysim:pilot'))\">",
    '<meta http-equiv="refresh" content="0;url=https://evil.example/">',
    "[Continue](javascript:alert(document.domain))",
    '<a href="javascript:alert(1)">Continue</a>',
    "![x](data:text/html,<script>alert(1)</script>)",
    "**bold**, `code`, # heading\n\n- a list\n1. item",
]
OWN_MARKUP = {"p", "strong", "small", "br"}  # what the app's own texts around them use
RENDER = MarkdownIt("commonmark", {"html": True}).enable(["table", "strikethrough"])  # GFM's, as viser's remark-gfm


class Tags(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: set[str] = set()
        self.attributes: list[tuple[str, str | None]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.add(tag)
        self.attributes += attrs


def rendered(markdown: str) -> Tags:
    tags = Tags()
    tags.feed(RENDER.render(markdown))
    return tags


def unescaped(html: str) -> str:
    """`html` with the entities the renderer writes for quotes, angle brackets and ampersands undone."""
    for entity, character in (("&quot;", '"'), ("&lt;", "<"), ("&gt;", ">"), ("&amp;", "&")):
        html = html.replace(entity, character)
    return html


def scene_with(text: str):
    scene = get_scene("dining")
    objects = [scene.objects[0].model_copy(update={"label": text}), *scene.objects[1:]]
    return scene.model_copy(update={"title": text, "instructions": text, "objects": objects})


@pytest.mark.parametrize("payload", PAYLOADS)
def test_scene_text_stays_text_in_the_side_panel(payload: str) -> None:
    scene = scene_with(payload)
    for text in (scene_title(scene, 0, 2), scene_task(scene, 0)):
        header = rendered(text)
        assert header.tags <= OWN_MARKUP and header.attributes == [], header.tags
        assert payload.splitlines()[0] in unescaped(RENDER.render(text))
    note = SimpleNamespace(content="", visible=False)
    panel = SimpleNamespace(scene=scene, selected_note=note, selection_buttons=[], overlap=note, edge=note)
    first = scene.objects[0].id
    for show in (
        lambda: SidePanel.show_selection(panel, first),
        lambda: SidePanel.show_overlaps(panel, {first}),
        lambda: SidePanel.show_edge_stop(panel, first),
    ):
        show()
        shown = rendered(note.content)
        assert shown.tags <= OWN_MARKUP and shown.attributes == [], (note.content, shown.tags)


def test_plain_keeps_the_words_and_line_breaks() -> None:
    text = "Put the mug where you\nwould keep it: 2 of 3 (or more) - *your* choice & <yours>."
    html = RENDER.render(plain(text))
    assert html == "<p>Put the mug where you\nwould keep it: 2 of 3 (or more) - *your* choice &amp; &lt;yours&gt;.</p>\n"
