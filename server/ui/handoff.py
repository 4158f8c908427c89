"""How a 3D-app tab learns who it is (see docs/running-a-study.md, "3. Send the links"):

1. the landing page opens the viser app with a one-time ticket in its websocket URL
   (server/links.py viser_link); the ticket is redeemed once (POST /api/handoff/redeem) for
   the token, which is then kept in the viser origin's localStorage;
2. a reconnect with a used ticket, or a tab without one, reads the token from that localStorage,
   asked for without waiting: a browser that never answers holds no thread and is closed by the
   connection guard (server/ui/viser_compat.py).

The same door serves participants (PARTICIPANT) and raters (RATER).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import viser

from server.ui import viser_compat
from server.ui.api_client import RestClient, until_reachable
from server.links import HANDOFF_PARAM, RATER_PARAM

if TYPE_CHECKING:
    from server.ui.app import StudyUi


@dataclass(frozen=True)
class Identity:
    study: str  # "" for a rater
    token: str
    # From a one-time ticket: a page just opened (under the frame page's loading screen), not a
    # reconnect of a tab already showing the 3D app (which identifies from localStorage).
    redeemed: bool = False


@dataclass(frozen=True)
class Entry:
    """One kind of tab: its ticket kind (server/handoffs.py), the websocket query parameter that
    carries the ticket ("<study>.<ticket>" or "<ticket>") and its localStorage key (viser shows
    it as viser-user:<key>), whose value is JSON {study, token} or, for raters, the bare token."""

    kind: str
    param: str
    storage_key: str

    def encode(self, identity: Identity) -> str:
        if self.kind == "rater":
            return identity.token
        return json.dumps({"study": identity.study, "token": identity.token})

    def decode(self, stored: str | None) -> Identity | None:
        """The identity a tab kept, None when absent or malformed."""
        if not stored:
            return None
        if self.kind == "rater":
            return Identity("", stored)
        try:
            data = json.loads(stored)
            return Identity(str(data["study"]), str(data["token"]))
        except (ValueError, KeyError, TypeError):
            return None


PARTICIPANT = Entry("participant", HANDOFF_PARAM, "tidysim-session")
RATER = Entry("rater", RATER_PARAM, "tidysim-rater")


def ticket_of(server: viser.ViserServer, client: viser.ClientHandle, entry: Entry) -> str | None:
    """The one-time ticket in the tab's websocket URL, None when it carries none of this kind."""
    value = viser_compat.websocket_query_param(server, client, entry.param)
    return value.rpartition(".")[2] if value is not None else None


def identify(
    ui: StudyUi,
    client: viser.ClientHandle,
    entry: Entry,
    on_identity: Callable[[Identity | None], None],
    stopped: Callable[[], bool],
    on_retry: Callable[[], None],
) -> None:
    """Call `on_identity` (on the app's start threads) with the tab's identity: the redeemed
    ticket's (the tab is then admitted past the connection guard and keeps the identity in its
    localStorage for a later reconnect), else the one kept in localStorage, else None. Retries
    while the REST API is unavailable."""
    ticket = ticket_of(ui.server, client, entry)
    if ticket:
        handoff = until_reachable(lambda: RestClient(ui.http).redeem_handoff(entry.kind, ticket), stopped, on_retry)
        if handoff is not None:
            ui.guard.admit(client)
            identity = Identity(handoff.study, handoff.token, redeemed=True)
            client.local_storage.set_item(entry.storage_key, entry.encode(identity))
            on_identity(identity)
            return
        if stopped():
            return
    viser_compat.request_local_storage(
        client, entry.storage_key, lambda stored: ui.starts.submit(on_identity, entry.decode(stored))
    )
