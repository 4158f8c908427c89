"""Shared helper: replace one '## Section' of docs/benchmarks.md, leaving the others as they are."""

from __future__ import annotations

import datetime
import platform
import re
from pathlib import Path

import os

BENCHMARKS_MD = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"
HEADER = "# Benchmarks\n\nMeasured on this project's 2-core, no-GPU machine; each section names the command that produced it.\n"


def replace_section(title: str, body: str, path: Path = BENCHMARKS_MD) -> None:
    text = path.read_text() if path.exists() else HEADER
    stamp = f"_Measured {datetime.date.today().isoformat()} on {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}._"
    section = f"## {title}\n\n{stamp}\n\n{body.strip()}\n"
    pattern = re.compile(rf"^## {re.escape(title)}\n.*?(?=^## |\Z)", re.S | re.M)
    text = pattern.sub(lambda _: section + "\n", text) if pattern.search(text) else text.rstrip() + "\n\n" + section
    path.write_text(text)
