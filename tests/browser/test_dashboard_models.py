"""The dashboard's Models and Rating rounds pages in headless Chromium, on a 75-participant
simulated study with NeatNet and Mean-Position fitted by `tidysim models fit` and a round rated by
simulated raters (tests/kit/model_study.py). Content is checked against the database, the
REST API and the CLI: a user-space point per participant coloured by the truth sidecar, the
predict panel's plots, activate, the rating table and CSV equal to `tidysim ratings results`,
a round created from the page, a scoped key that sees nothing of the study; no console errors."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
from playwright.sync_api import expect
from sqlalchemy import select

from server import crud
from server import models as m
from server.db import session_scope
from sim_scenes.truth import load_study_truth, study_sidecar_path
from tests.browser.dashboard import chart_data, sign_in
from tests.kit import model_study as ms
from tests.kit.driver import wait_until

pytestmark = pytest.mark.browser

CHART_DRAWN = "(selector) => Boolean(Chart.getChart(document.querySelector(selector)))"
LEGEND_TITLE = "(selector) => Chart.getChart(document.querySelector(selector))?.options.plugins.legend.title.text"
BARS = """(selector) => {
  const chart = Chart.getChart(document.querySelector(selector));
  return chart ? {scenes: chart.data.labels, bars: chart.data.datasets.map((d) => ({method: d.label, means: d.data}))} : null;
}"""


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Iterator[ms.ModelStudy]:
    built = ms.build(tmp_path_factory.mktemp("dashboard-models"))
    yield built
    built.stop()


@pytest.fixture(scope="module")
def rest(study: ms.ModelStudy) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=study.api_url, headers={"Authorization": f"Bearer {study.researcher_key}"}, timeout=60) as client:
        yield client


def signed_in(new_page, study: ms.ModelStudy, key: str | None = None):
    page = new_page()
    return page, sign_in(page, study, key)


def drawn(page, selector: str) -> list[dict]:
    """The datasets of the chart on `selector` once it is drawn (chart_data: label, points [x, y, participant])."""
    page.wait_for_function(CHART_DRAWN, arg=selector)
    return chart_data(page, selector)


def xy(points) -> list[float]:
    """x0, y0, x1, y1, ... (pytest.approx compares flat sequences)."""
    return [v for p in points for v in ((p["x"], p["y"]) if isinstance(p, dict) else p[:2])]


def test_models_page_versions_user_space_and_predict(study: ms.ModelStudy, rest: httpx.Client, new_page) -> None:
    page, errors = signed_in(new_page, study)
    page.goto(f"{study.api_url}/dashboard#/studies/{ms.STUDY}/models")
    versions = rest.get(f"/api/studies/{ms.STUDY}/models").json()
    rows = page.locator("#versions tbody tr")
    expect(rows).to_have_count(len(versions))
    for v in versions:
        row = page.locator(f'#versions tr[data-version="{v["version"]}"]')
        expect(row).to_contain_text(v["method"])
        expect(row.locator(".badge")).to_have_count(1 if v["active"] else 0)

    # the user space: one point per participant who submitted, where the API puts them
    participants = rest.get(f"/api/studies/{ms.STUDY}/participants").json()
    submitted = {p["participant_id"] for p in participants if p["scenes_submitted"]}
    assert len(submitted) == ms.PARTICIPANTS
    # the first use of a version on a server loads it (and the word vectors): minutes on a busy machine
    page.locator("#space-colour").wait_for(timeout=300_000)
    datasets = drawn(page, "#user-space canvas")
    points = {pid: (x, y) for d in datasets for x, y, pid in d["points"]}
    assert sum(len(d["points"]) for d in datasets) == len(points) == ms.PARTICIPANTS
    assert set(points) == submitted
    space = rest.get(f"/api/studies/{ms.STUDY}/models/1/user-space").json()
    assert points == {p["participant_id"]: (p["x"], p["y"]) for p in space["points"]}

    # coloured by a label of the truth sidecar: each point in its own participant's group
    sidecar = load_study_truth(study_sidecar_path(study.settings.data_dir, ms.STUDY))
    options = page.locator("#space-colour option").all_inner_texts()
    assert options[:-1] == space["labels"] and space["labels"], "the simulated participants' labels are offered"
    external = {p["participant_id"]: p["external_id"] for p in participants}
    for label in space["labels"][:2]:
        page.select_option("#space-colour", label)
        wait_until(lambda: page.evaluate(LEGEND_TITLE, "#user-space canvas") == label, what=f"the chart coloured by {label}")
        datasets = drawn(page, "#user-space canvas")
        assert sum(len(d["points"]) for d in datasets) == ms.PARTICIPANTS
        for d in datasets:
            value = d["label"].rsplit(" (", 1)[0]
            assert d["label"].endswith(f"({len(d['points'])})")
            for _, _, pid in d["points"]:
                assert str(sidecar.find(pid, external[pid]).labels[label]) == value

    # predict: the page's plot holds what POST /predict answers; beside it the participant's own
    who = versions[0]["metrics"]["test_participants"][0]
    page.select_option("#predict-participant", who)
    page.select_option("#predict-scene", ms.SCENES[0])
    page.select_option("#predict-method", "NeatNet")
    page.click("#predict-go")
    (predicted,) = drawn(page, "#predicted-plot canvas")
    body = {"study": ms.STUDY, "method": "NeatNet", "participant_id": who, "target": {"scene": ms.SCENES[0]}}
    answer = rest.post("/predict", json=body).json()
    # two requests, batched with different company: float32 sums in another order (a micrometre at most)
    assert xy(predicted["points"]) == pytest.approx(xy(answer["poses"]), abs=1e-6)
    expect(page.locator("#predict-output")).to_contain_text(f"NeatNet v{answer['model_version']}")
    (own,) = drawn(page, "#own-plot canvas")
    arrangement = rest.get(f"/api/studies/{ms.STUDY}/participants/{who}").json()["arrangements"][0]
    assert xy(own["points"]) == pytest.approx(xy(p for p in arrangement["placements"] if p["placed"]))
    assert errors == [], errors


def test_activate_switches_the_active_version(study: ms.ModelStudy, rest: httpx.Client, new_page) -> None:
    def active_in_database() -> list[int]:
        with session_scope(study.settings) as session:
            return list(session.scalars(select(m.ModelVersion.version).where(m.ModelVersion.active.is_(True))))

    assert active_in_database() == [1]
    page, errors = signed_in(new_page, study)
    page.goto(f"{study.api_url}/dashboard#/studies/{ms.STUDY}/models")
    try:
        page.click('[data-activate="2"]')
        expect(page.locator('#versions tr[data-version="2"] .badge')).to_have_text("active")
        assert active_in_database() == [2]
        expect(page.locator('[data-activate="1"]')).to_be_visible()  # v1 may be activated again
        # the user space stays NeatNet's (the newest NeatNet version) while a baseline is active
        assert sum(len(d["points"]) for d in drawn(page, "#user-space canvas")) == ms.PARTICIPANTS
    finally:
        assert rest.post(f"/api/studies/{ms.STUDY}/models/1/activate").status_code == 200
    assert errors == [], errors


def test_rating_results_equal_the_cli(study: ms.ModelStudy, rest: httpx.Client, new_page) -> None:
    page, errors = signed_in(new_page, study)
    page.goto(f"{study.api_url}/dashboard#/studies/{ms.STUDY}/ratings")
    (listed,) = [r for r in rest.get(f"/api/studies/{ms.STUDY}/rating-rounds").json() if r["name"] == ms.ROUND]
    row = page.locator(f'#round-list tr[data-round="{ms.ROUND}"]')
    finished = sum(r["state"] == "finished" for r in listed["raters"])
    expect(row).to_contain_text(f"{finished} / {len(listed['raters'])}")
    row.get_by_role("link", name=ms.ROUND).click()

    expect(page.locator("#rater-progress tbody tr")).to_have_count(len(listed["raters"]))
    for rater in listed["raters"]:
        expect(page.locator(f'#rater-progress tr[data-rater="{rater["rater_id"]}"]')).to_contain_text(
            f"{rater['rated']} / {rater['items']}"
        )
    results = study.results()  # tidysim ratings results --format json
    assert results["cells"], "the simulated raters rated"
    page.locator("table.results").first.wait_for()
    cells = page.locator("table.results td[data-scene]")
    expect(cells.filter(has_not_text="---")).to_have_count(len(results["cells"]))
    for cell in results["cells"]:
        shown = page.locator(
            f'table.results[data-experiment="{cell["experiment"]}"] tr[data-method="{cell["method"]}"] '
            f'td[data-scene="{cell["scene"]}"]'
        )
        # one rating has no sd: never "± 0.00"
        expect(shown).to_have_text(
            f"{cell['mean']:.2f} ± {cell['sd']:.2f}" if cell["n"] > 1 else f"{cell['mean']:.2f} (one rating)"
        )
    # the bar chart of each experiment: a bar per method and scene at the mean
    for experiment in dict.fromkeys(c["experiment"] for c in results["cells"]):
        chart = wait_until(
            lambda: page.evaluate(BARS, f'.experiment:has(table[data-experiment="{experiment}"]) canvas'),
            what=f"the {experiment} chart",
        )
        expected = {(c["method"], c["scene"]): c["mean"] for c in results["cells"] if c["experiment"] == experiment}
        drawn = {
            (b["method"], scene): mean
            for b in chart["bars"]
            for scene, mean in zip(chart["scenes"], b["means"])
            if mean is not None
        }
        assert drawn == pytest.approx(expected)

    with page.expect_download() as download:
        page.click("#ratings-csv")
    saved = download.value.path()
    assert saved is not None
    assert open(saved, encoding="utf-8").read() == study.cli("ratings", "results", "--name", ms.ROUND, "--format", "csv")
    assert errors == [], errors


def test_create_a_round_from_the_page(study: ms.ModelStudy, rest: httpx.Client, new_page) -> None:
    page, errors = signed_in(new_page, study)
    page.goto(f"{study.api_url}/dashboard#/studies/{ms.STUDY}/ratings")
    who = rest.get(f"/api/studies/{ms.STUDY}/models").json()[0]["metrics"]["test_participants"][-1]
    page.fill("#round-name", "from-the-page")
    page.fill("#round-participants", who)
    for experiment in ("unseen-object", "new-scene"):
        page.uncheck(f'input[name="experiment"][value="{experiment}"]')
    page.click("#round-create")
    expect(page.locator("#round-progress")).to_be_visible()  # the wait is shown while the server generates
    expect(page.locator("#round-create")).to_be_disabled()
    created = page.locator("#round-created")
    created.wait_for(timeout=1_200_000)  # generation runs at the lowest CPU priority (server/jobs.py)
    link = created.locator(".linkbox").inner_text()
    assert link.startswith(f"{study.api_url}/rate#tsr_")
    token = link.split("#", 1)[1]
    items = rest.get("/api/rater/items", headers={"Authorization": f"Bearer {token}"}).json()
    assert items["round"] == "from-the-page" and items["items"]
    expect(created).to_contain_text(f"{len(items['items'])} items")
    expect(page.locator('#round-list tr[data-round="from-the-page"]')).to_contain_text("0 / 1")
    (listed,) = [r for r in rest.get(f"/api/studies/{ms.STUDY}/rating-rounds").json() if r["name"] == "from-the-page"]
    assert [r["participant_id"] for r in listed["raters"]] == [who]
    assert errors == [], errors


def test_a_scoped_key_sees_nothing_of_the_study(study: ms.ModelStudy, new_page) -> None:
    with session_scope(study.settings) as session:
        other = crud.create_api_key(session, "other-lab", studies=["another-study"])
    page, errors = signed_in(new_page, study, other)
    page.locator("#page h1", has_text="Studies").wait_for()
    expect(page.locator("#page")).not_to_contain_text(ms.STUDY)
    for path in ("models", f"ratings/{ms.ROUND}", "ratings"):
        page.goto(f"{study.api_url}/dashboard#/studies/{ms.STUDY}/{path}")
        expect(page.get_by_role("heading", name="Not found")).to_be_visible()
        expect(page.locator("#page")).not_to_contain_text(ms.ROUND)
        expect(page.locator("#page canvas")).to_have_count(0)
    # the browser logs each refused request (404); nothing else may appear
    assert [e for e in errors if "404 (Not Found)" not in e] == []
