"""The documentation stays readable: no Markdown table cell in docs/*.md is over MAX_CELL
characters. A table is for scanning (the route, who may call it, what it does); the detail goes
into prose or a list below it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[2] / "docs"
MAX_CELL = 300


@dataclass(frozen=True)
class Cell:
    line: int
    text: str


def split_row(row: str) -> list[str]:
    """The cells of a table row: split at each `|` that is neither escaped (`\\|`) nor inside a
    code span (Python-Markdown's tables keep those in the cell, so they count towards its length)."""
    cells, current, i, fence = [], [], 0, ""
    while i < len(row):
        char = row[i]
        if char == "\\" and i + 1 < len(row):
            current.append(row[i : i + 2])
            i += 2
            continue
        if char == "`":
            run = len(row[i:]) - len(row[i:].lstrip("`"))
            ticks = "`" * run
            if not fence and ticks in row[i + run :]:
                fence = ticks  # a code span opens only when it is closed later on the line
            elif fence == ticks:
                fence = ""
            current.append(ticks)
            i += run
            continue
        if char == "|" and not fence:
            cells.append("".join(current))
            current = []
        else:
            current.append(char)
        i += 1
    cells.append("".join(current))
    return cells


def table_cells(markdown: str) -> list[Cell]:
    """Every cell of every table row (a line starting with `|`) outside fenced code blocks."""
    found, fence = [], ""
    for number, line in enumerate(markdown.splitlines(), start=1):
        stripped = line.lstrip()
        if stripped.startswith(("```", "~~~")):
            marker = stripped[:3]
            fence = "" if fence == marker else (fence or marker)
            continue
        if fence or not stripped.startswith("|"):
            continue
        found.extend(Cell(number, text.strip()) for text in split_row(stripped.rstrip()))
    return found


def long_cells(markdown: str) -> list[Cell]:
    return [cell for cell in table_cells(markdown) if len(cell.text) > MAX_CELL]


def test_no_table_cell_over_the_limit() -> None:
    pages = sorted(DOCS.glob("*.md"))
    assert pages, f"no Markdown pages found in {DOCS}"
    problems = [
        f"{page.relative_to(DOCS.parent)}:{cell.line}: a table cell of {len(cell.text)} characters "
        f"(at most {MAX_CELL}): {cell.text[:60]}..."
        for page in pages
        for cell in long_cells(page.read_text(encoding="utf-8"))
    ]
    assert not problems, "move the detail below the table:\n" + "\n".join(problems)


def test_a_long_cell_is_found_with_its_line() -> None:
    page = "# Title\n\n| route | what |\n|---|---|\n| `GET /a` | short |\n| `GET /b` | " + "x" * (MAX_CELL + 1) + " |\n"
    assert [(cell.line, len(cell.text)) for cell in long_cells(page)] == [(6, MAX_CELL + 1)]


def test_a_cell_at_the_limit_passes() -> None:
    assert long_cells("| a | " + "x" * MAX_CELL + " |\n") == []


@pytest.mark.parametrize(
    ("row", "cells"),
    [
        ("| a | b |", ["", " a ", " b ", ""]),
        ("| `a|b` | c |", ["", " `a|b` ", " c ", ""]),  # a pipe in a code span stays in its cell
        ("| a \\| b | c |", ["", " a \\| b ", " c ", ""]),  # an escaped pipe too
        ("| `` x`|`y `` | c |", ["", " `` x`|`y `` ", " c ", ""]),  # a longer code span fence
        ("| a ` b | c |", ["", " a ` b ", " c ", ""]),  # a lone backtick opens no code span
    ],
)
def test_split_row(row: str, cells: list[str]) -> None:
    assert split_row(row) == cells


def test_rows_in_code_blocks_are_no_table() -> None:
    page = "```\n| " + "x" * (MAX_CELL + 1) + " |\n```\n| short |\n"
    assert [cell.text for cell in table_cells(page)] == ["", "short", ""]
