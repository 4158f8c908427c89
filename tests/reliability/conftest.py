"""Fixtures of the reliability tests (helpers in harness.py)."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.kit.harness import PrivateCluster, ServerProcess


@pytest.fixture
def server_process(settings) -> Iterator[ServerProcess]:
    server = ServerProcess(settings.database_url)
    yield server
    server.stop()


@pytest.fixture
def private_postgres() -> Iterator[PrivateCluster]:
    # Not under pytest's tmp_path: its parents are private to root, the `postgres` user needs in.
    folder = Path(tempfile.mkdtemp(prefix="tidysim-pg-"))
    os.chmod(folder, 0o755)
    try:
        cluster = PrivateCluster(folder).init()
    except FileNotFoundError as exc:
        pytest.skip(str(exc))
    try:
        cluster.start()
        yield cluster
    finally:
        if cluster.running():
            cluster.stop()
        shutil.rmtree(folder, ignore_errors=True)
