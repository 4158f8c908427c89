"""Links the 3D front end and the CLI hand out: rater links point where the server really runs,
and the one-time link to the 3D app carries its ticket only inside the websocket URL."""

from __future__ import annotations

from urllib.parse import parse_qs, unquote, urlsplit

from server import hosts
from server.config import Settings
from server.hosts import public_base_url
from server.links import frame_link, rater_link, viser_link


def test_rater_links_use_the_public_url_when_one_is_set(settings: Settings) -> None:
    configured = settings.model_copy(update={"public_url": "https://study.example.org/"})
    hosts.register(settings.model_copy(update={"api_port": 8123}))
    assert rater_link(public_base_url(configured), "tsr_x") == "https://study.example.org/rate#tsr_x"


def test_rater_links_use_the_port_the_server_really_serves_on(settings: Settings) -> None:
    assert public_base_url(settings) == f"http://{settings.host}:{settings.api_port}"  # nobody serving yet
    served = settings.model_copy(update={"api_port": 8123, "host": "127.0.0.1"})
    hosts.register(served)  # what `tidysim serve --port 8123` does at start
    assert public_base_url(settings) == "http://127.0.0.1:8123"
    assert settings.api_port != 8123


def test_the_viser_link_carries_the_ticket_inside_the_websocket_url() -> None:
    link = viser_link("http://127.0.0.1:8080", "handoff", "study-1.TICKET")
    websocket = parse_qs(urlsplit(link).query)["websocket"][0]
    assert websocket == "ws://127.0.0.1:8080/?handoff=study-1.TICKET"
    assert viser_link("https://ui.example.org", "rate", "T").startswith("https://ui.example.org/?websocket=wss%3A")
    framed = frame_link("/study/s/3d", link)
    path, _, fragment = framed.partition("#")
    assert path == "/study/s/3d" and unquote(fragment) == link
