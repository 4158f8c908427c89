"""docs/own-study.md runs as written: its `sh` blocks, extracted from the markdown, in one shell
state in an empty folder, `tidysim serve` in the background, and the browser participant played
by headless Chromium. Short training through the tutorial's own EPOCHS variable."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest
import yaml
from playwright.sync_api import expect, sync_playwright

from server.config import REPO_ROOT
from tests.kit.driver import CHROMIUM, VIEWPORT, launch_chromium
from tests.kit.harness import HEALTH_TIMEOUT, free_ports, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.browser]

TUTORIAL = REPO_ROOT / "docs" / "own-study.md"
# a marker comment (`<!-- tutorial: KIND key=value ... -->`) or an sh block; a marker other than
# `browser` applies to the block after it
PIECE = re.compile(r"<!-- tutorial: (?P<kind>\w+)(?P<args>[^>]*?)-->|```sh\n(?P<code>.*?)```", re.S)


@dataclass
class Step:
    kind: str  # run | skip | background | browser
    code: str = ""
    args: dict[str, str] = field(default_factory=dict)


def tutorial_steps(text: str) -> list[Step]:
    steps, marker = [], None
    for match in PIECE.finditer(text):
        if match["kind"] == "browser":
            steps.append(Step("browser", args=dict(re.findall(r"(\w+)=(\S+)", match["args"]))))
        elif match["kind"]:
            marker = match["kind"]
        else:
            steps.append(Step(marker or "run", match["code"]))
            marker = None
    return steps


class Shell:
    """Blocks run one after another as in one terminal: each starts from the variables the
    previous ones exported (kept in a file, as `export -p` writes them)."""

    def __init__(self, folder: Path, env: dict[str, str]) -> None:
        self.folder, self.env = folder, env
        self.state = folder.parent / "tutorial-shell.env"
        self.state.write_text("")

    def script(self, code: str) -> str:
        return f"set -euo pipefail\nsource {self.state}\n{code}\nexport -p > {self.state}\n"

    def run(self, code: str) -> str:
        done = subprocess.run(
            ["bash", "-c", self.script(code)], cwd=self.folder, env=self.env, capture_output=True, text=True, timeout=1800
        )
        assert done.returncode == 0, (
            f"tutorial block failed ({done.returncode}):\n{code}\n--- stdout\n{done.stdout}\n--- stderr\n{done.stderr}"
        )
        return done.stdout + done.stderr

    def start(self, code: str, log: Path) -> subprocess.Popen:
        # its own process group, so that stopping it stops what it started
        with log.open("w") as out:
            return subprocess.Popen(
                ["bash", "-c", f"source {self.state}\nexec {code}"],
                cwd=self.folder,
                env=self.env,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    def variable(self, name: str) -> str:
        return subprocess.run(
            ["bash", "-c", f'source {self.state}; printf %s "${name}"'], env=self.env, capture_output=True, text=True, check=True
        ).stdout


def clean_environment(tmp: Path) -> dict[str, str]:
    """The checkout's tidysim on PATH, no TIDYSIM_ setting from outside, free ports, short training."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("TIDYSIM_")}
    env["PATH"] = f"{Path(sys.executable).parent}:{env.get('PATH', '')}"
    env["PYTHONPATH"] = str(REPO_ROOT)  # this checkout's code, whatever the venv was installed from
    api_port, ui_port = free_ports(2)
    env.update(TIDYSIM_API_PORT=str(api_port), TIDYSIM_UI_PORT=str(ui_port), EPOCHS="3", TIDYSIM_MESH_CACHE=str(tmp / "meshes"))
    return env


def healthy(url: str, server: subprocess.Popen, log: Path) -> bool:
    assert server.poll() is None, f"tidysim serve exited with status {server.returncode}:\n{log.read_text()}"
    try:
        return httpx.get(f"{url}/healthz", timeout=HEALTH_TIMEOUT).status_code == 200
    except httpx.TransportError:
        return False


def take_part_in_browser(api: str, key: str, study: str, external_id: str, folder: Path) -> None:
    """What the tutorial asks of its reader: consent, start, put every object on the surface
    (its button in the panel), Next scene, ..., Finish."""

    scenes = httpx.get(f"{api}/api/studies/{study}", headers={"Authorization": f"Bearer {key}"}, timeout=60).json()["scenes"]
    labels = {s: [o["label"] for o in yaml.safe_load((folder / "scenes" / f"{s}.yaml").read_text())["objects"]] for s in scenes}
    with sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        page = browser.new_context(viewport=VIEWPORT).new_page()
        page.set_default_timeout(90_000)
        page.goto(f"{api}/study/{study}?PROLIFIC_PID={external_id}")
        page.get_by_role("button", name="I agree").click()
        page.get_by_role("button", name="Start").click()
        page.locator("iframe#simulator, canvas").first.wait_for()
        # the 3D app, inside the study page's frame where there is one
        app = page.frame_locator("#simulator") if page.locator("iframe#simulator").count() else page
        for index, scene in enumerate(scenes):
            for label in labels[scene]:
                app.get_by_role("button", name=label, exact=True).click()
            done = app.get_by_role("button", name="Finish" if index == len(scenes) - 1 else "Next scene")
            expect(done).to_be_enabled(timeout=90_000)  # as the page's own waits: a busy machine saves slowly
            done.click()
        expect(app.locator("#completion-code")).to_have_text("MYLAB-DONE", timeout=90_000)
        browser.close()


def test_the_own_study_tutorial_runs_as_written(tmp_path: Path) -> None:
    if shutil.which(CHROMIUM) is None:
        pytest.fail(f"Debian Chromium is required at {CHROMIUM}")
    folder = tmp_path / "mylab"
    folder.mkdir()
    shell = Shell(folder, clean_environment(tmp_path))
    steps = tutorial_steps(TUTORIAL.read_text())
    assert [s.kind for s in steps].count("background") == 1 and [s.kind for s in steps].count("browser") == 1
    outputs: list[str] = []
    server = None
    try:
        for step in steps:
            if step.kind == "skip":
                continue
            if step.kind == "background":
                log = tmp_path / "serve.log"
                server = shell.start(step.code, log)
                api = shell.variable("API")
                wait_until(lambda: healthy(api, server, log), 120, f"tidysim serve at {api} (output: {log})")
            elif step.kind == "browser":
                # In a thread of its own: Playwright's sync API refuses a thread whose event loop
                # is running, as the main one's is once the browser tests' session has started.
                with ThreadPoolExecutor(1) as browser_thread:
                    browser_thread.submit(
                        take_part_in_browser,
                        shell.variable("API"),
                        shell.variable("KEY"),
                        step.args["study"],
                        step.args["participant"],
                        folder,
                    ).result()
            else:
                outputs.append(shell.run(step.code))
    finally:
        if server is not None and server.poll() is None:
            os.killpg(server.pid, signal.SIGTERM)
            server.wait(30)
    transcript = "\n".join(outputs)

    # the scenes came from the tutorial's folder, and everyone's work is in the dataset
    assert f"[{folder / 'scenes'}]" in transcript
    dataset = json.loads((folder / "mylab.json").read_text())
    assert [s["id"] for s in dataset["scenes"]] == ["mylab_counter", "mylab_bedside"]
    people = {p["external_id"]: p for p in dataset["participants"]}
    assert len(people) == 25 and people["me"]["state"] == "finished" and not people["me"]["simulated"]
    assert [a["state"] for a in people["me"]["arrangements"]] == ["submitted", "submitted"]
    # all four experiments ran on the two scenes
    coverage = json.loads((folder / "results" / "mylab" / "results.json").read_text())["coverage"]
    assert all(coverage[e]["ran"] for e in ("known-scene", "new-object", "unseen-object", "new-scene")), coverage
    # /predict placed exactly the two objects the robot had not seen placed
    answer = json.loads(re.search(r'\{\n\s+"study": "mylab".*?\n\}', transcript, re.S).group(0))
    assert sorted(p["name"] for p in answer["poses"]) == ["dinner plate", "water glass"]
    assert all(abs(p["x"]) <= 0.6 and abs(p["y"]) <= 0.3 for p in answer["poses"])
    # and the rating round has a link for each of the model's 4 test participants
    raters = re.search(r"rating round 'mylab-r1': (\d+) raters, (\d+) arrangements", transcript)
    assert raters and int(raters[1]) == 4 and int(raters[2]) > 0
    assert len(re.findall(r"participant p_\S+: http\S+", transcript)) == 4
