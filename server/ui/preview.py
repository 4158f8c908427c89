"""The dashboard's read-only 3D view of one participant's arrangement, in the shared viser app.

The dashboard asks for a one-time `preview` ticket (POST /api/studies/{s}/participants/{id}/preview,
researcher key) and frames the viser app with `?preview=<ticket>` inside its websocket URL. This
front end redeems the ticket (POST /api/preview/redeem) for the one arrangement it names (a
ticket carries no credential: server/handoffs.py) and draws it with the rating view's rendering
(server/ui/stage.py): no gizmos, nothing to drag, nothing saved. A reload needs a new ticket
from the dashboard.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import httpx
import viser

from server.links import PREVIEW_PARAM
from server.ui import chrome, viser_compat
from server.ui.panel import plain
from server.ui.stage import render_arrangement
from sim_scenes.schema import Scene

if TYPE_CHECKING:
    from server.ui.app import StudyUi

log = logging.getLogger("tidysim")


class PreviewFrontEnd:
    """Claims the viser tabs opened by the dashboard's "View in 3D" (see StudyUi.add_client_handler)."""

    def __init__(self, study_ui: StudyUi) -> None:
        self.ui = study_ui

    def claims(self, client: viser.ClientHandle) -> bool:
        value = viser_compat.websocket_query_param(self.ui.server, client, PREVIEW_PARAM)
        if value is None:
            return False
        self.ui.starts.submit(self.show, client, value)
        return True

    def disconnected(self, client: viser.ClientHandle) -> None:
        """Nothing to store: the view is read-only."""

    def show(self, client: viser.ClientHandle, ticket: str) -> None:
        try:
            answer = self.ui.http.post("/api/preview/redeem", json={"ticket": ticket})
        except httpx.HTTPError as error:
            log.warning("3D preview: the REST API did not answer: %s", error)
            answer = None
        if answer is None or answer.status_code != 200:
            client.gui.add_markdown("**This preview link has expired or was used.** Open it again from the dashboard.")
            chrome.reveal(client)
            return
        self.ui.guard.admit(client)
        preview = answer.json()
        scene, arrangement = Scene.model_validate(preview["scene"]), preview["arrangement"]
        render_arrangement(client, scene, arrangement["placements"])
        client.gui.add_markdown(
            f"**{plain(scene.title)}** · participant {preview['participant_id']}\n\n"
            f"{arrangement['state']}, revision {arrangement['revision']} · read-only"
        )
        chrome.reveal(client)


def attach(study_ui: StudyUi) -> PreviewFrontEnd:
    """Called by server.ui.start_ui: preview tabs are handled here."""
    front_end = PreviewFrontEnd(study_ui)
    study_ui.add_client_handler(front_end)
    return front_end
