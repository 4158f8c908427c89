"""The participant's 3D app (viser): the server-wide registry of tabs (StudyUi) and one
ParticipantView per connected browser tab, built in viser's on_client_connect. Each tab builds
its own scene and GUI through `client.scene` / `client.gui`, so nothing is shared between
participants. All data goes through the participant REST API (server/ui/api_client.py).

A tab's parts, one concern per file: who it is (server/ui/handoff.py), the scene being arranged
(server/ui/editor.py, the 3D scene and the participant's actions) and its side panel
(server/ui/panel.py); the arrangement being edited and its autosaver (server/ui/session.py).
"""

from __future__ import annotations

import html
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Protocol

import viser

from server.links import VIEW_PARAM
from server.ui import chrome, handoff, viser_compat
from server.ui.api_client import ApiRejected, RestClient, make_http_client, until_reachable
from server.ui.camera import BrowserCamera
from server.ui.editor import SceneEditor
from server.ui.handoff import Identity
from server.ui.panel import PANEL_WIDTH
from server.ui.session import Autosaver, Layout, SaveStatus
from sim_scenes.schema import Scene

if TYPE_CHECKING:
    from server.ui.rating import RatingFrontEnd

CANVAS_REPORT_WAIT_S = 1.0  # longest wait for the docked canvas's size before framing without it


class ClientHandler(Protocol):
    """A front end sharing this viser server (see StudyUi.add_client_handler)."""

    def claims(self, client: viser.ClientHandle) -> bool:
        """Called when a tab connects (on viser's thread pool): True = this handler drives it."""

    def disconnected(self, client: viser.ClientHandle) -> None:
        """A tab this handler claimed has gone (closed, reloaded, network lost)."""


class StudyUi:
    """The viser server and the registry of participant views."""

    def __init__(
        self,
        server: viser.ViserServer,
        api_base_url: str,
        landing_base_url: str,
        limits: viser_compat.ConnectionLimits | None = None,
    ) -> None:
        self.server = server
        self.http = make_http_client(api_base_url)
        # Tabs start on threads of their own, never on viser's pool: a start waits for the REST
        # API (and retries while it is down), and viser's pool also serves every click.
        self.starts = ThreadPoolExecutor(max_workers=32, thread_name_prefix="tidysim-view-start")
        self.guard = viser_compat.ConnectionGuard(server, limits or viser_compat.ConnectionLimits())
        self.landing_base_url = landing_base_url.rstrip("/")
        self._lock = threading.Lock()
        self.views: dict[int, ParticipantView] = {}
        self._by_participant: dict[str, ParticipantView] = {}
        self.client_handlers: list[ClientHandler] = []
        self._handled: dict[int, ClientHandler] = {}
        self.rating: RatingFrontEnd | None = None  # the raters' tabs, once attached (server/ui/rating.py)
        # Sent to every tab with viser's initial state (the server's GUI messages are kept for new tabs).
        server.gui.configure_theme(brand_color=chrome.BRAND, show_logo=False, show_share_button=False)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    def add_client_handler(self, handler: ClientHandler) -> None:
        """Let another front end (e.g. server/ui/rating.py) take over the tabs it recognises
        (typically by its own websocket query parameter, see viser_compat.websocket_query_param);
        every other tab is a participant's."""
        self.client_handlers.append(handler)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        for handler in self.client_handlers:
            if handler.claims(client):
                with self._lock:
                    self._handled[client.client_id] = handler
                return
        view = ParticipantView(self, client)
        with self._lock:
            self.views[client.client_id] = view
        self.starts.submit(view.start)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            handler = self._handled.pop(client.client_id, None)
        if handler is not None:
            handler.disconnected(client)
            return
        with self._lock:
            view = self.views.pop(client.client_id, None)
            if view is not None and view.participant_id and self._by_participant.get(view.participant_id) is view:
                del self._by_participant[view.participant_id]
        if view is not None:
            view.close(flush=True)

    def claim(self, participant_id: str, view: ParticipantView) -> None:
        """A participant works in one tab at a time: the newest tab takes over (after the older
        one has saved), so two tabs never write competing drafts."""
        with self._lock:
            previous = self._by_participant.get(participant_id)
            self._by_participant[participant_id] = view
        if previous is not None and previous is not view:
            previous.close(flush=True)
            previous.deactivate()

    def landing_url(self, study: str) -> str:
        return f"{self.landing_base_url}/study/{study}"

    def stop(self) -> None:
        for view in list(self.views.values()):
            view.close(flush=True)
        self.starts.shutdown(wait=False, cancel_futures=True)
        self.http.close()


class ParticipantView:
    """One browser tab of one participant: who it is (server/ui/handoff.py), then one scene
    editor per scene (server/ui/editor.py) until every scene is submitted, then the finish page."""

    def __init__(self, ui: StudyUi, client: viser.ClientHandle) -> None:
        self.ui, self.client = ui, client
        self.lock = threading.RLock()
        self.identity: Identity | None = None
        self.api: RestClient | None = None
        self.participant_id: str | None = None
        self.editor: SceneEditor | None = None
        self.closed = False
        self.messages = chrome.MessageBox(client)
        self._waiting = False  # "Reconnecting…" is shown while a start-up call is retried
        self._canvas_docked = threading.Event()
        self.docked_aspect: float | None = None  # the docked canvas's width / height, from the window's size
        self._framed_ahead = False  # the first scene was framed for docked_aspect before the canvas docked
        self.camera = BrowserCamera(client)  # the camera the browser shows, for every scene's editor

    # --- start-up -------------------------------------------------------------------------------

    def start(self) -> None:
        self._dock_panel()
        handoff.identify(
            self.ui, self.client, handoff.PARTICIPANT, self._begin, stopped=lambda: self.closed, on_retry=self._reconnecting
        )

    def _dock_panel(self) -> None:
        """Dock the side panel (and lay out a small screen, chrome.install) before anything else
        is sent, so the first scene is framed for the canvas the participant will see. viser
        admits a tab on its first camera report, sent with the canvas still filling the window;
        framing for that (then re-framing once the browser reports the docked canvas, narrower
        beside the panel or lower above a phone's bottom sheet) cost a round trip and a
        software-rendered frame or two, and showed a jump. The frame page says how large the
        window is (links.VIEW_PARAM), so the docked canvas's shape is known before the browser
        reports it (chrome.docked_canvas)."""
        undocked = (self.client.camera.image_width, self.client.camera.image_height)
        self.docked_aspect = docked_aspect(viser_compat.websocket_query_param(self.ui.server, self.client, VIEW_PARAM))

        def camera_moved(camera: viser.CameraHandle) -> None:
            if (camera.image_width, camera.image_height) != undocked:
                self._canvas_docked.set()
            editor = self.editor
            # Framed for the docked canvas ahead of it: a report of the canvas before it docked
            # (the browser may show the framed camera before it lays out the panel) is no reason
            # to re-frame.
            if editor is not None and (self._canvas_docked.is_set() or not self._framed_ahead):
                editor.on_camera(camera)

        self.client.camera.on_update(camera_moved)
        with self.client.atomic():
            chrome.install(self.client)
            self.client.gui.main_panel.dock_right()
            self.client.gui.main_panel.set_width(PANEL_WIDTH)

    def _begin(self, identity: Identity | None) -> None:
        if self.closed:
            return
        self._reconnected()
        self.identity = identity
        if identity is None:
            self.messages.show(
                "Please open your study link", "This page is opened from the study link you were given. Please use that link."
            )
            return
        self.api = RestClient(self.ui.http, identity.token)
        me = self._call(self.api.me, on_rejected=self._token_rejected)
        if me is None:
            return
        self.ui.guard.admit(self.client)
        self.participant_id = me["participant_id"]
        self.ui.claim(self.participant_id, self)
        if me.get("state") == "finished":
            self._finish()
        else:
            self._load_next_scene()

    def _call(self, call: Callable[[], dict], on_rejected: Callable[[ApiRejected], None]) -> dict | None:
        """Call the API, telling the participant while it is unreachable and retrying; a refusal
        goes to `on_rejected`. None when the tab closed or the call was refused."""
        try:
            answer = until_reachable(call, stopped=lambda: self.closed, on_retry=self._reconnecting)
        except ApiRejected as error:
            self._reconnected()
            on_rejected(error)
            return None
        if answer is not None:
            self._reconnected()
        return answer

    def _reconnecting(self) -> None:
        if not self._waiting:
            self._waiting = True
            self.messages.show("Reconnecting…", "The study server is not reachable right now. Retrying — nothing is lost.")
        self._set_status("reconnecting")

    def _reconnected(self) -> None:
        if self._waiting:
            self._waiting = False
            self.messages.close()
            self._set_status("saved")

    def _token_rejected(self, _error: ApiRejected) -> None:
        self.client.local_storage.remove_item(handoff.PARTICIPANT.storage_key)
        link = self.ui.landing_url(self.identity.study if self.identity else "")
        self.messages.show(
            "This link is no longer valid", f"We could not find your session. Please open your study link again: [{link}]({link})"
        )

    # --- scenes ---------------------------------------------------------------------------------

    def _load_next_scene(self) -> None:
        assert self.api is not None
        payload = self._call(self.api.next_scene, on_rejected=self._token_rejected)
        if payload is None:
            return
        if payload.get("scene") is None:
            self._finish()
            return
        scene = Scene.model_validate(payload["scene"])
        stored = payload.get("arrangement") or {}
        layout = Layout(scene, stored.get("placements"))
        # A page just opened is under the frame page's loading screen: the scene and its panel go
        # out at once, the browser builds them while it docks the panel, and only the camera waits
        # for the docked canvas. A reconnected tab is showing its scene: it is rebuilt once it can
        # be framed, as one change. The docked canvas is usually reported within the wait; it is
        # bounded for a browser whose canvas does not change shape (a reconnect, viser's
        # narrow-screen layout) or that is slow to say so.
        hidden = self.identity is not None and self.identity.redeemed
        if not hidden:
            self._canvas_docked.wait(CANVAS_REPORT_WAIT_S)
        with self.lock:
            autosaver = Autosaver(self.api, scene.id, int(stored.get("seq") or 0), layout.placements, self._set_status)
            editor = SceneEditor(
                self.client,
                scene,
                layout,
                autosaver,
                int(payload.get("position") or 0),
                int(payload.get("total") or 1),
                self._next_scene,
                self.ui.starts,
                camera=self.camera,
                frame=not hidden,
            )
            self.editor = editor
            if not hidden:
                chrome.reveal(self.client)
                return
        # The docked canvas's shape, as the window's size gives it: framed for it at once, the
        # camera goes out with the scene (the browser's report then confirms it, or re-frames).
        predicted = None if self._canvas_docked.is_set() else self.docked_aspect
        if predicted is None:
            self._canvas_docked.wait(CANVAS_REPORT_WAIT_S)
        with self.lock:
            if self.editor is not editor:
                return  # another tab took over meanwhile
            self._framed_ahead = predicted is not None
            editor.reset_view(aspect=predicted)
            chrome.reveal(self.client)

    def _next_scene(self) -> None:
        with self.lock:
            editor = self.editor
            if editor is None or not editor.layout.complete:
                return
            editor.panel.next_button.disabled = True
        editor.settle()  # a drag's last updates may still be queued for the lock: submit them too
        try:
            editor.autosaver.submit()
        except ApiRejected as error:
            self.messages.show("Could not continue", str(error.detail), closable=True)
            editor.panel.next_button.disabled = False
            return
        self._set_status("saved")
        self._load_next_scene()

    def _set_status(self, status: SaveStatus) -> None:
        editor = self.editor
        if editor is not None and not self.closed:
            editor.panel.show_status(status)

    # --- finish, another tab, closing -----------------------------------------------------------

    def _finish(self) -> None:
        assert self.api is not None
        answer = self._call(self.api.finish, on_rejected=self._finish_rejected)
        if answer is None:
            return
        with self.lock:
            self.client.scene.reset()
            self.client.gui.reset()
            self.client.gui.add_markdown("**Thank you — all your arrangements are stored.**")
            self.messages.show(
                "Finished — thank you!", finish_html(answer.get("completion_code"), answer.get("redirect_url")), html_body=True
            )

    def _finish_rejected(self, error: ApiRejected) -> None:
        if error.status == 401:
            self._token_rejected(error)
            return
        # 409: a scene is not submitted yet (e.g. another tab): go back to the scenes.
        self._load_next_scene()

    def deactivate(self) -> None:
        """A newer tab took over: nothing here may look live (no save status, no scene)."""
        with self.lock:
            self.editor = None
            self.client.scene.reset()
            self.client.gui.reset()
            self.client.gui.add_markdown("**This tab is inactive.** Your work continues in your newest tab.")
        self.messages.show(
            "Continued in another tab",
            "You opened this study in another tab or window. This tab is inactive now: please continue there. Nothing is lost.",
        )

    def close(self, flush: bool) -> None:
        """Stop autosaving (after one last save of pending changes)."""
        self.closed = True
        editor = self.editor
        if editor is not None:
            if flush:
                editor.autosaver.flush()
            editor.autosaver.stop()


def docked_aspect(view: str | None) -> float | None:
    """The docked canvas's width / height for a window of `view` ("<width>x<height>", CSS
    pixels, links.VIEW_PARAM); None without a usable size."""
    try:
        width, height = (float(part) for part in (view or "").split("x"))
    except ValueError:
        return None
    if not (0 < width < 100_000 and 0 < height < 100_000):
        return None
    canvas_width, canvas_height = chrome.docked_canvas(width, height, PANEL_WIDTH)
    return canvas_width / canvas_height


def finish_html(completion_code: str | None, redirect_url: str | None) -> str:
    """The finish message, shown only after the server confirmed that everything is stored."""
    parts = [
        '<div style="font-size:1rem;line-height:1.5">',
        "<p>All your arrangements have been stored. Thank you for taking part!</p>",
    ]
    if completion_code:
        parts.append(
            '<p>Your completion code:</p><p><span id="completion-code" style="display:inline-block;'
            "font:600 1.7rem ui-monospace,Menlo,Consolas,monospace;letter-spacing:.08em;padding:10px 18px;"
            'border:1px dashed #2e7d60;border-radius:10px;background:#eef4f1;user-select:all">'
            f"{html.escape(completion_code)}</span></p>"
        )
    if redirect_url and redirect_url.startswith(("https://", "http://")):
        parts.append(
            f'<p><a href="{html.escape(redirect_url, quote=True)}" style="display:inline-block;padding:10px 20px;'
            'border-radius:10px;background:#2e7d60;color:#fff;font-weight:600;text-decoration:none">'
            "Continue to confirm your participation</a></p>"
        )
    if not completion_code and not redirect_url:
        parts.append("<p>You can close this tab now.</p>")
    return "".join(parts) + "</div>"
