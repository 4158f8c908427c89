"""Fixtures of the server tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from server.config import Settings, get_settings


@pytest.fixture
def cli_env(settings: Settings, monkeypatch: pytest.MonkeyPatch) -> Iterator[Settings]:
    """`tidysim` commands in this test use the test's database (and no scene folders)."""

    monkeypatch.setenv("TIDYSIM_DATABASE_URL", settings.database_url)
    monkeypatch.delenv("TIDYSIM_SCENE_DIRS", raising=False)
    get_settings.cache_clear()
    yield settings
    get_settings.cache_clear()
