"""The rating study's 3D view: rater tabs of the shared viser server, their autosave and the view.

How a rater gets in (the same pattern as participants' study links, server/api/pages.py):
1. the researcher sends each rater `<public_url>/rate#<rater token>` (from `tidysim ratings
   create` or POST /api/studies/{study}/rating-rounds). The token is in the URL *fragment*, which
   browsers never send to a server, so it stays out of access logs and Referer headers;
2. the landing page (static/rate.js, routes in server/api/pages.py) moves the token into this
   origin's localStorage, removes it from the address bar, shows how rating works, and exchanges
   the token for a one-time ticket (POST /rate/handoff) that opens the frame page /rate/3d with
   the viser app (`?rate=<ticket>` inside its websocket URL) under a loading screen;
3. the viser app (RaterView below) redeems the ticket once, keeps the token in the viser origin's
   localStorage and, on a reconnect, reads it back from there (server/ui/handoff.py, RATER).

What the rater sees comes only from the rater API (GET /api/rater/items), which never names the
method that made an arrangement: blinding is enforced by the server, not by this page. Items come
in the order stored for this rater (shuffled per rater at round creation).

Ratings autosave (debounced, increasing seq per item; the server ignores replays) and the view
resumes at the first arrangement not yet rated.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import viser

from server.ui import chrome, handoff
from server.ui.api_client import ApiRejected, ApiUnavailable, RestClient, retrying, until_reachable
from server.ui.stage import render_arrangement
from sim_scenes.schema import Scene

if TYPE_CHECKING:
    from server.ui.app import StudyUi
    from server.ui.viser_compat import GuiProgressBarHandle

QUESTION = "How tidy is this, according to your preferences?"
SCALE_HINT = "0 = not tidy at all · 10 = perfectly tidy"
UNRATED = -0.5  # the slider's resting place before a rating: any real value is a change from it
RATINGS = tuple(str(value) for value in range(11))  # the quick-pick buttons (digit keys press them)
DEBOUNCE_SECONDS = 0.25


SaveState = Literal["idle", "saving", "saved", "reconnecting", "stopped"]
STATUS_TEXT: dict[SaveState, str] = {
    "idle": "**Not rated yet.** Click the scale or a number, or press a digit key (End for 10).",
    "saving": "Saving…",
    "saved": "✓ Rating saved",
    "reconnecting": "**⚠ Connection to the study server lost — reconnecting.** Nothing is lost.",
    "stopped": "⚠ These ratings can no longer be changed.",
}


# --- autosave --------------------------------------------------------------------------------


class RatingSaver:
    """Streams ratings to the REST API from a thread of its own: a slider drag coalesces into one
    save per item (the latest value), each with a seq above the stored one."""

    def __init__(self, api: RestClient, seqs: dict[str, int], on_state: Callable[[SaveState], None]) -> None:
        self._api, self._seqs, self._on_state = api, dict(seqs), on_state
        self._cond = threading.Condition()
        self._pending: dict[str, float] = {}
        self._sending = False
        self._stopped = False
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rating-saver", daemon=True)
        self._thread.start()

    def changed(self, item_id: str, rating: float) -> None:
        with self._cond:
            if self._stopped:
                return
            self._pending[item_id] = rating
            self._cond.notify_all()
        self._on_state("saving")

    def flush(self, timeout: float = 15.0) -> bool:
        """Wait until every change has been stored; False if the server stayed unreachable."""
        self._wake.set()
        with self._cond:
            return self._cond.wait_for(lambda: self._stopped or (not self._pending and not self._sending), timeout)

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()
        self._wake.set()

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._pending or self._stopped)
                if self._stopped:
                    return
            self._wake.wait(DEBOUNCE_SECONDS)  # let a slider drag settle (flush skips this)
            self._wake.clear()
            policy = retrying(stopped=lambda: self._stopped, on_retry=lambda: self._on_state("reconnecting"), sleep=self._pause)
            try:
                # Each attempt sends what is pending then (a newer value wins over a failed one).
                policy(self._send_pending)
            except ApiUnavailable:
                return  # stopped while the API was unreachable
            except ApiRejected:
                self._on_state("stopped")  # e.g. submitted in another tab: nothing more to save
                with self._cond:
                    self._pending.clear()
                    self._stopped = True
                    self._cond.notify_all()
                return
            with self._cond:
                idle, stopped = not self._pending, self._stopped
            if stopped:
                return
            if idle:
                self._on_state("saved")

    def _pause(self, seconds: float) -> None:
        """A retry's wait, cut short by flush() or stop()."""
        self._wake.wait(seconds)
        self._wake.clear()

    def _send_pending(self) -> None:
        with self._cond:
            batch, self._pending, self._sending = self._pending, {}, True
        try:
            for item_id, rating in list(batch.items()):
                self._send(item_id, rating)
                del batch[item_id]
        finally:
            with self._cond:
                for item_id, rating in batch.items():  # what was not stored goes back, unless newer is pending
                    self._pending.setdefault(item_id, rating)
                self._sending = False
                self._cond.notify_all()

    def _send(self, item_id: str, rating: float) -> None:
        seq = self._seqs.get(item_id, 0) + 1
        answer = self._api.rate(item_id, seq, rating)
        if not answer["applied"]:  # another tab saved a newer seq: ours is still the latest wish
            seq = int(answer["seq"]) + 1
            answer = self._api.rate(item_id, seq, rating)
        self._seqs[item_id] = int(answer["seq"])


# --- the 3D rating view (viser) ----------------------------------------------------------------


@dataclass
class Item:
    item_id: str
    scene: Scene
    placements: list[dict]
    rating: float | None


class RatingFrontEnd:
    """Claims the viser tabs opened from a rater link (see StudyUi.add_client_handler)."""

    def __init__(self, study_ui: StudyUi) -> None:
        self.ui = study_ui
        self._lock = threading.Lock()
        self.views: dict[int, RaterView] = {}

    def claims(self, client: viser.ClientHandle) -> bool:
        if handoff.ticket_of(self.ui.server, client, handoff.RATER) is None:
            return False
        view = RaterView(self, client)
        with self._lock:
            self.views[client.client_id] = view
        self.ui.starts.submit(view.start)
        return True

    def disconnected(self, client: viser.ClientHandle) -> None:
        with self._lock:
            view = self.views.pop(client.client_id, None)
        if view is not None:
            view.close()

    def newest_view(self) -> RaterView | None:
        """The newest live view (tests and debugging)."""
        with self._lock:
            live = [v for v in self.views.values() if not v.closed]
        return live[-1] if live else None


def attach(study_ui: StudyUi) -> RatingFrontEnd:
    """Called by server.ui.start_ui: rater tabs are handled here, all others by the study app."""
    front_end = RatingFrontEnd(study_ui)
    study_ui.add_client_handler(front_end)
    study_ui.rating = front_end
    return front_end


class RaterView:
    """One browser tab of one rater: an arrangement at a time, a slider, Back / Next, Submit."""

    def __init__(self, front_end: RatingFrontEnd, client: viser.ClientHandle) -> None:
        self.front_end, self.client = front_end, client
        self.lock = threading.RLock()
        self.api: RestClient | None = None
        self.saver: RatingSaver | None = None
        self.items: list[Item] = []
        self.index = 0
        self.finished = False
        self.closed = False
        self.slider: viser.GuiSliderHandle | None = None
        self.progress: GuiProgressBarHandle | None = None
        self.status: viser.GuiMarkdownHandle | None = None
        self.next_button: viser.GuiButtonHandle | None = None
        self.back_button: viser.GuiButtonHandle | None = None
        self.messages = chrome.MessageBox(client)

    # --- start-up -------------------------------------------------------------------------------

    def start(self) -> None:
        chrome.install(self.client)  # a small screen's layout first: arrangements are framed for it
        handoff.identify(
            self.front_end.ui,
            self.client,
            handoff.RATER,
            self._begin,
            stopped=lambda: self.closed,
            on_retry=lambda: self._set_status("reconnecting"),
        )

    def _begin(self, identity: handoff.Identity | None) -> None:
        if self.closed:
            return
        if identity is None:
            self.messages.show(
                "Please open your rating link", "This page is opened from the rating link you were given. Please use that link."
            )
            return
        self.api = RestClient(self.front_end.ui.http, identity.token)
        listing = self._call(self.api.items)
        if listing is None:
            return
        self.front_end.ui.guard.admit(self.client)
        scenes: dict[str, Scene] = {}
        for raw in listing["items"]:
            scene = scenes.setdefault(raw["scene"]["id"], Scene.model_validate(raw["scene"]))
            self.items.append(Item(raw["item_id"], scene, raw["placements"], raw["rating"]))
        self.saver = RatingSaver(self.api, {raw["item_id"]: raw.get("seq", 0) for raw in listing["items"]}, self._set_status)
        if listing["state"] == "finished" or not self.items:
            self._thank_you()
            return
        unrated = [i for i, item in enumerate(self.items) if item.rating is None]
        self.show(unrated[0] if unrated else len(self.items) - 1)

    def _call(self, call: Callable[[], dict]) -> dict | None:
        """Call the API, retrying while it is unreachable; None when the tab closed or the rater
        token is unknown (then the rater is told). Other refusals propagate."""
        try:
            return until_reachable(call, stopped=lambda: self.closed, on_retry=lambda: self._set_status("reconnecting"))
        except ApiRejected as error:
            if error.status != 401:
                raise
            self.client.local_storage.remove_item(handoff.RATER.storage_key)
            self.messages.show(
                "This link is no longer valid", "We could not find your ratings. Please open your rating link again."
            )
            return None

    # --- one arrangement ------------------------------------------------------------------------

    def show(self, index: int) -> None:
        with self.lock:
            self.index = max(0, min(index, len(self.items) - 1))
            item, total = self.items[self.index], len(self.items)
            render_arrangement(self.client, item.scene, item.placements)
            gui = self.client.gui
            with self.client.atomic():
                gui.reset()
                gui.main_panel.dock_right()
                gui.main_panel.set_width(330)
                gui.add_markdown(f"**Arrangement {self.index + 1} of {total}**")
                self.progress = gui.add_progress_bar(self._rated_percent(), color="teal")
                gui.add_markdown(f"### {QUESTION}\n\n<small>{SCALE_HINT}</small>")
                self.slider = gui.add_slider(
                    "Tidiness",
                    min=UNRATED,
                    max=10.0,
                    step=0.5,
                    initial_value=item.rating if item.rating is not None else UNRATED,
                    marks=((UNRATED, "–"), (0.0, "0"), (5.0, "5"), (10.0, "10")),
                )
                item_id = item.item_id
                self.slider.on_update(lambda event: self._on_slider(item_id, event))
                quick = gui.add_button_group("Pick", RATINGS, hint="Digit keys 0-9")
                quick.on_click(chrome.repeatable(lambda value: self._quick_pick(item_id, value), self.front_end.ui.starts))
                self.status = gui.add_markdown(STATUS_TEXT["saved" if item.rating is not None else "idle"])
                gui.add_markdown("<small>Drag the background to look around, scroll to zoom.</small>")
                self.back_button = gui.add_button("Back", icon=viser.Icon.ARROW_LEFT, color="gray", disabled=self.index == 0)
                self.back_button.on_click(lambda _e: self._go(-1))
                last = self.index == total - 1
                self.next_button = gui.add_button(
                    "Submit ratings" if last else "Next",
                    icon=viser.Icon.CHECK if last else viser.Icon.ARROW_RIGHT,
                    color="green",
                    disabled=not self._may_continue(),
                )
                self.next_button.on_click(lambda _e: self._submit() if last else self._go(+1))
            chrome.reveal(self.client)

    def _rated_percent(self) -> float:
        return 100.0 * sum(i.rating is not None for i in self.items) / max(len(self.items), 1)

    def _may_continue(self) -> bool:
        if self.index == len(self.items) - 1:
            return all(i.rating is not None for i in self.items)
        return self.items[self.index].rating is not None

    def _on_slider(self, item_id: str, event: viser.GuiEvent) -> None:
        if event.client is None or float(event.target.value) < 0:
            return  # a value set by this code, or the "not rated" notch
        self._rate(item_id, float(event.target.value))

    def _quick_pick(self, item_id: str, value: str) -> None:
        if value not in RATINGS:
            return
        self._rate(item_id, float(value))
        if self.slider is not None and self.items[self.index].item_id == item_id:
            # viser defines this setter apart from its getter, which mypy then takes for read-only
            self.slider.value = float(value)  # type: ignore[misc]  # viser declares the setter apart from the getter

    def _rate(self, item_id: str, rating: float) -> None:
        if self.saver is None or self.finished:
            return
        with self.lock:
            item = next(i for i in self.items if i.item_id == item_id)
            item.rating = rating
            self.saver.changed(item_id, item.rating)
            if self.progress is not None:
                self.progress.value = self._rated_percent()  # type: ignore[misc]  # (the same setter)
            if self.next_button is not None and self.items[self.index] is item:
                self.next_button.disabled = not self._may_continue()

    def _go(self, step: int) -> None:
        if step > 0 and not self._may_continue():
            return
        self.show(self.index + step)

    def _submit(self) -> None:
        assert self.api is not None and self.saver is not None and self.next_button is not None  # show() ran
        if not all(i.rating is not None for i in self.items):
            return
        self.next_button.disabled = True
        if not self.saver.flush():
            self.messages.show("Not yet saved", "The study server is not reachable; please try again.", closable=True)
            self.next_button.disabled = False
            return
        try:
            answer = self._call(self.api.submit_ratings)
        except ApiRejected as error:
            self.messages.show("Could not submit", str(error.detail), closable=True)
            self.next_button.disabled = False
            return
        if answer is not None:
            self._thank_you()

    def _thank_you(self) -> None:
        with self.lock:
            self.finished = True
            if self.saver is not None:
                self.saver.stop()
            self.client.scene.reset()
            self.client.gui.reset()
            self.client.gui.add_markdown("**Thank you — your ratings are stored.**")
        self.messages.show(
            "Thank you!", "All your ratings have been stored. Thank you for taking part!\n\nYou can close this tab now."
        )

    def _set_status(self, state: SaveState) -> None:
        if self.closed or self.status is None:
            return
        if state == "saved" and self.items and self.items[self.index].rating is None:
            state = "idle"
        text = STATUS_TEXT[state]
        if self.status.content != text:
            self.status.content = text

    def close(self) -> None:
        """The tab has gone: store what is pending, then stop."""
        self.closed = True
        if self.saver is not None:
            self.saver.flush(timeout=5.0)
            self.saver.stop()
