"""Many hosts, one database: two `tidysim serve` processes with separate data folders on one
PostgreSQL database serve one study as one. A participant moves between them mid-scene, a model
registered on one host and activated through either is served by both, a rating round created
on one is rated on the other. The deployment's nginx configuration (deploy/nginx.conf), run
with Debian's nginx in front of both, spreads the API over them, passes websockets through and
keeps one enrolment limit per real client address. SQLite is single-host: a second host is
refused."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import viser
from websockets.sync.client import connect

from model.methods.base import save_method
from server import crud, datasets, hosts, model_registry
from server.config import REPO_ROOT, Settings
from server.db import ensure_schema, session_scope
from server.model_commands import fit_method
from sim_scenes.simulated import simulate_dataset
from tests.kit.harness import HEALTH_TIMEOUT, ServeCommand, free_ports, ticket_of, wait_until
from tests.kit.postgres import drop_postgres, fresh_postgres_url
from tests.server.test_participant_api import full_placements

SCENES = ["dining", "office"]
EXAMPLES = [
    {
        "scene": "dining",
        "placements": [
            {"object": "plate", "x": 0.0, "y": -0.15},
            {"object": "fork", "x": -0.2, "y": -0.15, "yaw": 1.57},
            {"object": "knife", "x": 0.2, "y": -0.15, "yaw": 1.57},
            {"object": "cup", "x": 0.25, "y": 0.05},
        ],
    }
]
HOST_NAMES = ("host-a", "host-b")
ENROL_LIMIT = 5  # per address and minute, on every host together
SLOW = 300  # seconds: a first prediction loads torch, the embeddings and the model on a busy machine
# A rating round is generated in a background process at the lowest CPU priority (SCHED_IDLE,
# server/jobs.py), which a busy machine serves last.
ROUND_TIMEOUT = 480
HTTP_TIMEOUT = 60  # seconds for any other request (httpx's default 5 s is short for a busy machine)


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> dict:
    """A simulated study, a small NeatNet and a Mean-Position baseline, saved as method files."""

    work = tmp_path_factory.mktemp("hosts")
    dataset, _ = simulate_dataset("sim", SCENES, 12, seed=1)
    neatnet, split = fit_method(
        dataset, "NeatNet", SCENES, n_test=3, seed=0, epochs=20, work_dir=work / "nn", overrides={"lr": 0.02}
    )
    save_method(neatnet, work / "neatnet.pt")
    baseline, _ = fit_method(dataset, "Mean-Position", SCENES, n_test=3, seed=0, epochs=None, work_dir=work / "mp")
    save_method(baseline, work / "mean.pt")
    return {"dataset": dataset, "neatnet": work / "neatnet.pt", "mean": work / "mean.pt", "test_ids": split.test_ids}


@pytest.fixture
def database(postgres_template: str) -> Iterator[str]:
    url = fresh_postgres_url(postgres_template)
    yield url
    drop_postgres(url)


@pytest.fixture
def served(database: str, tmp_path: Path) -> Iterator[list[ServeCommand]]:
    started: list[ServeCommand] = []
    try:
        for name in HOST_NAMES:  # one after the other: the first creates the demo study
            started.append(
                ServeCommand(
                    database,
                    tmp_path / name,
                    TIDYSIM_HOST_ID=name,
                    TIDYSIM_AUTO_UPGRADE="false",
                    TIDYSIM_ENROL_RATE_PER_MINUTE=str(ENROL_LIMIT),
                )
            )
        for host in started:
            wait_until(host.healthy, 90, f"{host.url} to answer")
        yield started
    finally:
        for host in started:
            host.stop()


@pytest.mark.postgres
@pytest.mark.reliability
def test_two_hosts_serve_one_study(database: str, served: list[ServeCommand], trained: dict, tmp_path: Path) -> None:
    a, b = served
    assert [httpx.get(f"{h.url}/healthz", timeout=HTTP_TIMEOUT).json()["host"] for h in served] == list(HOST_NAMES)
    on_a = Settings(database_url=database, data_dir=tmp_path / "host-a")
    assert [h.host_id for h in hosts.live_hosts(on_a)] == list(HOST_NAMES)
    listed = subprocess.run(
        [sys.executable, "-m", "server.cli", "hosts"],
        capture_output=True,
        text=True,
        cwd=REPO_ROOT,
        env={**os.environ, "TIDYSIM_DATABASE_URL": database},
        check=True,
    ).stdout
    assert [line.split()[0] for line in listed.splitlines()] == list(HOST_NAMES) and f"{a.url} " in listed

    # A participant starts on host A and, mid-scene, reconnects through host B.
    token = httpx.post(f"{a.url}/api/studies/demo/enrol", json={"consent": True}, timeout=HTTP_TIMEOUT).json()["token"]
    me = bearer(token)
    scene = httpx.get(f"{a.url}/api/participant/scenes/next", headers=me, timeout=HTTP_TIMEOUT).json()["scene"]["id"]
    first, second = full_placements(scene), full_placements(scene)[::-1][:3]
    draft = f"/api/participant/scenes/{scene}/draft"
    save = {"seq": 1, "placements": first}
    assert httpx.put(a.url + draft, json=save, headers=me, timeout=HTTP_TIMEOUT).json()["applied"]
    link = httpx.post(f"{a.url}/study/demo/handoff", headers=me, timeout=HTTP_TIMEOUT).json()["url"]
    ticket = ticket_of(link, "demo")
    redeemed = httpx.post(f"{b.url}/api/handoff/redeem", json={"kind": "participant", "ticket": ticket}, timeout=HTTP_TIMEOUT)
    assert redeemed.json() == {"study": "demo", "token": token}
    resumed = httpx.get(f"{b.url}/api/participant/scenes/next", headers=me, timeout=HTTP_TIMEOUT).json()
    assert poses(resumed) == (1, poses_of(first))
    save = {"seq": 2, "placements": second}
    assert httpx.put(b.url + draft, json=save, headers=me, timeout=HTTP_TIMEOUT).json()["applied"]
    stored = httpx.get(f"{a.url}/api/participant/scenes/{scene}", headers=me, timeout=HTTP_TIMEOUT).json()
    assert poses(stored) == (2, poses_of(second))

    # Models registered on host A (into its own data folder, as `tidysim models register` there).
    with session_scope(on_a) as session:
        key = crud.create_api_key(session, "lab")
        datasets.import_dataset(session, trained["dataset"])
        study = crud.get_study(session, "sim")
        for method_file in (trained["mean"], trained["neatnet"]):
            model_registry.register_version(
                session, study, method_file, on_a.data_dir / "models", metrics={"test_participants": trained["test_ids"]}
            )
    admin = bearer(key)
    assert not (tmp_path / "host-b" / "models").exists()  # host B has none of their files on its disk
    for through, version, method in ((b, 1, "Mean-Position"), (a, 2, "NeatNet"), (b, 2, "NeatNet")):
        activated = httpx.post(f"{through.url}/api/studies/sim/models/{version}/activate", headers=admin, timeout=SLOW)
        assert activated.status_code == 200, activated.text
        for host in served:
            answer = httpx.post(
                f"{host.url}/predict",
                json={"study": "sim", "examples": EXAMPLES, "target": {"scene": "dining"}},
                headers=admin,
                timeout=SLOW,
            )
            assert answer.status_code == 200, answer.text
            assert (answer.json()["model_version"], answer.json()["method"]) == (version, method)

    # A rating round created through host B (NeatNet read from the database), rated through host A.
    created = httpx.post(
        f"{b.url}/api/studies/sim/rating-rounds",
        json={"name": "r1", "experiments": ["known-scene"]},
        headers=admin,
        timeout=ROUND_TIMEOUT,
    )
    assert created.status_code == 201, created.text
    rater = bearer(created.json()["raters"][0]["token"])
    items = httpx.get(f"{a.url}/api/rater/items", headers=rater, timeout=HTTP_TIMEOUT).json()["items"]
    assert items
    for i, item in enumerate(items):
        rated = httpx.put(
            f"{a.url}/api/rater/items/{item['item_id']}",
            json={"seq": item["seq"] + 1, "rating": i % 11},
            headers=rater,
            timeout=HTTP_TIMEOUT,
        )
        assert rated.status_code == 200 and rated.json()["applied"], rated.text
    assert httpx.post(f"{a.url}/api/rater/submit", headers=rater, timeout=HTTP_TIMEOUT).status_code == 200
    results = httpx.get(f"{b.url}/api/rating-rounds/r1/results", headers=admin, timeout=HTTP_TIMEOUT).json()
    assert results["raters_finished"] == 1 and sum(cell["n"] for cell in results["cells"]) == len(items)


def poses(answer: dict) -> tuple[int, list[tuple]]:
    arrangement = answer["arrangement"]
    return arrangement["seq"], poses_of(p for p in arrangement["placements"] if p["placed"])


def poses_of(placements) -> list[tuple]:
    return sorted((p["object"], round(p["x"], 6), round(p["y"], 6), round(p["yaw"], 6)) for p in placements)


def test_a_second_host_on_one_sqlite_file_is_refused(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'tidysim.db'}"
    first = Settings(database_url=url, host_id="lab-1", auto_upgrade=True)

    ensure_schema(first)
    hosts.register(first)
    hosts.register(first)  # the same host again (a restart) is fine
    with pytest.raises(hosts.SingleHostOnly, match="host 'lab-1' is serving this SQLite database.*use PostgreSQL"):
        hosts.register(first.model_copy(update={"host_id": "lab-2"}))
    assert [h.host_id for h in hosts.live_hosts(first)] == ["lab-1"]


class Nginx:
    """deploy/nginx.conf with the app hosts' loopback addresses for `app`, on free ports."""

    def __init__(self, binary: str, folder: Path, served: list[ServeCommand]) -> None:
        self.api_port, self.ui_port = free_ports(2)
        conf = (REPO_ROOT / "deploy" / "nginx.conf").read_text()
        for old, new in (
            ("server app:8000;", " ".join(f"server 127.0.0.1:{h.port};" for h in served)),
            ("server app:8080;", " ".join(f"server 127.0.0.1:{h.ui_port};" for h in served)),
            ("listen 8000;", f"listen 127.0.0.1:{self.api_port};"),
            ("listen 8080;", f"listen 127.0.0.1:{self.ui_port};"),
        ):
            assert conf.count(old) == 1, f"deploy/nginx.conf no longer has {old!r}"
            conf = conf.replace(old, new)
        (folder / "tidysim.conf").write_text(conf)
        temp = " ".join(f"{kind}_temp_path {folder / kind};" for kind in ("client_body", "proxy", "fastcgi", "uwsgi", "scgi"))
        (folder / "main.conf").write_text(
            ("user root;\n" if os.geteuid() == 0 else "")  # its workers must reach the private temporary folder
            + f"pid {folder / 'nginx.pid'};\nerror_log {folder / 'error.log'};\nevents {{}}\n"
            f"http {{ access_log {folder / 'access.log'}; {temp} include {folder / 'tidysim.conf'}; }}\n"
        )
        self.proc = subprocess.Popen([binary, "-p", str(folder), "-c", str(folder / "main.conf"), "-g", "daemon off;"])
        self.url = f"http://127.0.0.1:{self.api_port}"
        try:
            wait_until(self.up, 30, "nginx to answer")
        except BaseException:
            self.stop()  # the test never receives it: nginx would keep running after the test
            raise

    def up(self) -> bool:
        assert self.proc.poll() is None, "nginx exited (see its error.log)"
        try:
            return httpx.get(f"{self.url}/healthz", timeout=HEALTH_TIMEOUT).status_code == 200
        except httpx.TransportError:
            return False

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(10)


def nginx_binary() -> str:
    found = shutil.which("nginx") or next((p for p in ("/usr/sbin/nginx",) if Path(p).is_file()), None)
    if found is None:
        pytest.skip("nginx is not installed (Debian package `nginx`; `make proxy` installs it)")
    return found


@pytest.mark.postgres
@pytest.mark.reliability
def test_the_nginx_configuration_in_front_of_two_hosts(served: list[ServeCommand], tmp_path: Path) -> None:
    binary = nginx_binary()
    folder = tmp_path / "nginx"
    folder.mkdir()
    proxy = Nginx(binary, folder, served)
    try:
        seen = {httpx.get(f"{proxy.url}/healthz", timeout=HTTP_TIMEOUT).json()["host"] for _ in range(8)}
        assert seen == set(HOST_NAMES)  # the API is spread over both hosts

        # One enrolment limit for the real address, whichever host answers and whatever address
        # the client claims to have.
        answers = [
            httpx.post(
                f"{proxy.url}/api/studies/demo/enrol",
                json={"consent": True},
                headers={"X-Forwarded-For": f"198.51.100.{i}"},
                timeout=HTTP_TIMEOUT,
            ).status_code
            for i in range(ENROL_LIMIT + 2)
        ]
        assert answers == [201] * ENROL_LIMIT + [429] * 2

        # The 3D app's page and its websocket, through the proxy.
        assert httpx.get(f"http://127.0.0.1:{proxy.ui_port}/", timeout=HTTP_TIMEOUT).status_code == 200
        protocol = f"viser-v{viser.__version__}"  # what viser's own client offers
        with connect(f"ws://127.0.0.1:{proxy.ui_port}/", subprotocols=[protocol], open_timeout=30) as websocket:
            assert websocket.response.status_code == 101 and websocket.subprotocol == protocol
            assert websocket.recv(timeout=30)  # viser's first messages arrive through nginx
    finally:
        proxy.stop()
