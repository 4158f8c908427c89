"""benchmarks/bench_ui_capacity.py --quick runs end to end: a real `tidysim serve`, generated
participants over viser's websocket (the 3 of the second level from two generator processes), a
table with a row per level and every move saved.
(Speed is the benchmark's business, not this test's: nothing here is timed.)"""

from __future__ import annotations

import re
import subprocess
import sys

from server.config import REPO_ROOT


def test_quick_capacity_run() -> None:
    run = subprocess.run(
        [sys.executable, "benchmarks/bench_ui_capacity.py", "--quick"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=600
    )
    assert run.returncode == 0, run.stderr[-3000:]
    rows = [line for line in run.stdout.splitlines() if re.match(r"\| \d+ \| sqlite \| 1 \| \d+ \|", line)]
    table = rows[len(rows) // 2 :]  # each level's row is printed as it finishes, then the whole table
    assert [int(row.split("|")[4]) for row in table] == [1, 3], run.stdout
    for row in table:
        moves, failed = re.search(r"\| (\d+) \((\d+)\) \|", row).groups()
        assert int(moves) > 0 and int(failed) == 0, row
        assert "nan" not in row, row
    assert "participants within 2x of one participant's p99" in run.stdout
