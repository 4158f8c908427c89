"""The REST API's one client (server/client.py): in-process through the app's ASGI interface,
and against a live server, with failures sorted into ApiRejected and ApiUnavailable."""

from __future__ import annotations

import asyncio
import socket
from concurrent.futures import ThreadPoolExecutor

import pytest

from server.client import ApiRejected, ApiUnavailable, Client
from server.config import Settings
from server.main import create_app


def test_the_in_process_client_works_where_the_calling_thread_already_runs_an_event_loop(settings: Settings) -> None:
    """A notebook, or Playwright's sync API in the same process, keeps a loop running in the main
    thread: a client that ran its own loop there refused every request."""

    async def inside_a_running_loop() -> tuple[str, int]:
        with Client.in_process(create_app(settings)) as client:
            try:
                client.me()
            except ApiRejected as error:
                return client.call("GET", "/healthz")["status"], error.status
        raise AssertionError("a call without a token was answered")

    # In a fresh thread: the test's own thread may already run a loop (after the browser tests).
    with ThreadPoolExecutor(1) as thread:
        assert thread.submit(asyncio.run, inside_a_running_loop()).result() == ("ok", 401)


def test_a_participant_journey_in_process(settings: Settings, study: str) -> None:
    """Enrol, save a draft and submit every scene, finish: the calls a browser makes."""

    with Client.in_process(create_app(settings)) as client:
        participant = client.with_token(client.enrol(study, "P-client")["token"])
        with pytest.raises(ApiRejected) as early:
            participant.finish()
        assert early.value.status == 409
        submitted = []
        while (scene := participant.next_scene()["scene"]) is not None:
            placements = [{"object": o["id"], "x": 0.0, "y": 0.0, "placed": True} for o in scene["objects"]]
            assert participant.save_draft(scene["id"], 1, placements[:1])["applied"] is True
            assert participant.submit(scene["id"], 2, placements)["state"] == "submitted"
            submitted.append(scene["id"])
        assert submitted == ["abstract_1", "dining"]
        assert participant.finish()["completion_code"] == "C0DE42"
        assert participant.me()["state"] == "finished"


def test_a_redeemed_ticket_is_none_when_unknown(settings: Settings) -> None:
    with Client.in_process(create_app(settings)) as client:
        assert client.redeem("participant", "no-such-ticket") is None


def test_a_server_that_cannot_be_reached_is_unavailable() -> None:
    with socket.socket() as closed:
        closed.bind(("127.0.0.1", 0))
        port = closed.getsockname()[1]
    with Client.connect(f"http://127.0.0.1:{port}", timeout=5.0) as client, pytest.raises(ApiUnavailable):
        client.me()


def test_a_live_server_answers_the_researcher_journey(live_server, researcher_key: str) -> None:
    with Client.connect(live_server.url, token=researcher_key) as researcher:
        with pytest.raises(ApiRejected) as missing:
            researcher.study("client-study")
        assert missing.value.status == 404
        created = researcher.create_study("client-study", "Client study", ["dining"])
        assert created["name"] == "client-study" and researcher.study("client-study")["scenes"] == created["scenes"]
        assert researcher.export("client-study").startswith(b"{")
