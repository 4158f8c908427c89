"""A simulated study with fitted models and a rated round, made with the CLI a researcher uses
(`tidysim simulate`, `tidysim models fit`, `tidysim ratings create --simulate`), served by the
REST API with the dashboard: what the dashboard's Models and Rating rounds pages show in the
browser tests and the screenshots (benchmarks/dashboard_screenshots.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from server import crud
from server.config import Settings
from server.db import session_scope, upgrade
from tests.kit.api import LiveServer

STUDY = "dash-models"
SCENES = ["dining"]
PARTICIPANTS = 75
ROUND = "dash-round"
# A short NeatNet training (the paper's is 2000 epochs): the pages, not the model, are tested.
NEATNET_SETTINGS = ["epochs=5", "lr=0.02"]


@dataclass
class ModelStudy:
    settings: Settings
    env: dict[str, str]
    api_url: str = ""  # (named as tests.kit.driver.Stack's: tests.browser.dashboard.sign_in takes either)
    researcher_key: str = ""
    server: object = field(default=None, repr=False)

    def cli(self, *args: str, nice: bool = False) -> str:
        """Run `tidysim ARGS` on this study's database; its standard output."""
        command = [sys.executable, "-m", "server.cli", *args]
        if nice:
            command = ["nice", "-n", "10", *command]
        done = subprocess.run(command, env=self.env, capture_output=True, text=True, timeout=900, check=False)
        if done.returncode != 0:
            raise AssertionError(f"tidysim {' '.join(args)} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")
        return done.stdout

    def results(self) -> dict:
        return json.loads(self.cli("ratings", "results", "--name", ROUND, "--format", "json"))

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop()


def build(tmp: Path) -> ModelStudy:
    """75 simulated participants (truth sidecar in the data folder), NeatNet v1 (active) and
    Mean-Position v2, a known-scene round rated by simulated raters; then the server."""

    url = f"sqlite:///{tmp / 'tidysim.db'}"
    upgrade(url)
    settings = Settings(database_url=url, data_dir=tmp / "data", enrol_rate_per_minute=100_000, auto_upgrade=False)
    env = {
        **os.environ,
        "TIDYSIM_DATABASE_URL": url,
        "TIDYSIM_DATA_DIR": str(settings.data_dir),
        "PYTHONPATH": str(Path(__file__).resolve().parents[2]),
    }
    study = ModelStudy(settings, env)
    study.cli("simulate", "--study", STUDY, "--scenes", ",".join(SCENES), "--participants", str(PARTICIPANTS), "--seed", "0")
    fit = ["models", "fit", "--study", STUDY]
    study.cli(*fit, "--method", "NeatNet", *[a for s in NEATNET_SETTINGS for a in ("--set", s)], "--activate", nice=True)
    study.cli(*fit, "--method", "Mean-Position", nice=True)
    study.cli("ratings", "create", "--study", STUDY, "--name", ROUND, "--experiments", "known-scene", "--simulate")
    with session_scope(settings) as session:
        study.researcher_key = crud.create_api_key(session, "dashboard-models")
    study.server = LiveServer(settings)
    study.api_url = study.server.url
    return study
