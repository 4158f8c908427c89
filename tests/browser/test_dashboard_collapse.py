"""The dashboard's Models page says when a NeatNet version's user vector carries nothing: two
versions fitted with `tidysim models fit` on a small simulated study, one with a KL weight that
squeezes every posterior onto the prior, one with a weak one; only the first is warned of."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import expect

from server import crud
from server.config import Settings
from server.db import session_scope, upgrade
from tests.browser.dashboard import sign_in
from tests.kit import model_study as ms
from tests.kit.api import LiveServer

pytestmark = pytest.mark.browser

STUDY = "dash-collapse"


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Iterator[ms.ModelStudy]:
    tmp = tmp_path_factory.mktemp("dashboard-collapse")
    url = f"sqlite:///{tmp / 'tidysim.db'}"
    upgrade(url)
    settings = Settings(database_url=url, data_dir=tmp / "data", enrol_rate_per_minute=100_000, auto_upgrade=False)
    env = {
        **os.environ,
        "TIDYSIM_DATABASE_URL": url,
        "TIDYSIM_DATA_DIR": str(settings.data_dir),
        "PYTHONPATH": str(Path(__file__).resolve().parents[2]),
    }
    built = ms.ModelStudy(settings, env)
    built.cli("simulate", "--study", STUDY, "--scenes", "dining,office", "--participants", "8", "--seed", "3")
    fit = ["models", "fit", "--study", STUDY, "--method", "NeatNet", "--epochs", "20", "--test", "1"]
    assert "carries nothing" in built.cli(*fit, "--set", "beta=20", nice=True)  # v1
    assert "carries nothing" not in built.cli(*fit, "--set", "beta=0.001", nice=True)  # v2
    with session_scope(settings) as session:
        built.researcher_key = crud.create_api_key(session, "dashboard-collapse")
    built.server = LiveServer(settings)
    built.api_url = built.server.url
    yield built
    built.stop()


def test_models_page_warns_of_a_user_vector_that_carries_nothing(study: ms.ModelStudy, new_page) -> None:
    with httpx.Client(base_url=study.api_url, headers={"Authorization": f"Bearer {study.researcher_key}"}, timeout=60) as rest:
        versions = {v["version"]: v for v in rest.get(f"/api/studies/{STUDY}/models").json()}
    assert versions[1]["metrics"]["user_kl"]["collapsed"] and not versions[2]["metrics"]["user_kl"]["collapsed"]
    page = new_page()
    errors = sign_in(page, study)
    page.goto(f"{study.api_url}/dashboard#/studies/{STUDY}/models")
    expect(page.locator("#versions tbody tr")).to_have_count(2)
    warned = page.locator("#model-versions [data-collapsed]")
    expect(warned).to_have_count(1)
    expect(warned).to_have_attribute("data-collapsed", "1")
    expect(warned).to_contain_text("v1 (NeatNet): the user vector carries nothing")
    expect(warned).to_contain_text("more scenes")
    assert not errors, list(errors)
