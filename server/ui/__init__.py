"""The participant front end: the viser 3D app (server.ui.app). The study-link landing pages
around it are routes of the REST app (server.api.pages).

`start_ui(settings, api_base_url)` starts the viser server next to the REST API (non-blocking)."""

from __future__ import annotations

from dataclasses import dataclass
from importlib import import_module
from importlib.util import find_spec
from typing import TYPE_CHECKING

from server import links
from server.config import Settings

if TYPE_CHECKING:  # for annotations only: `import server.ui` stays without viser
    import viser

    from server.ui.app import StudyUi
    from server.ui.viser_compat import ConnectionLimits


@dataclass
class UiHandle:
    """A running viser app: `.get_port()` is the real port (viser moves off a busy one)."""

    server: viser.ViserServer
    study_ui: StudyUi

    def get_port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        return ui_url_for_host(self.server.get_host(), self.get_port())

    def stop(self) -> None:
        self.study_ui.stop()
        self.server.stop()
        from server.ui import viser_compat  # noqa: PLC0415 keeps viser out of `import server.ui`

        links.forget_running_ui(self.get_port())
        viser_compat.forget_headers(self.get_port())


def ui_url_for_host(host: str, port: int) -> str:
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else ("[::1]" if host == "::" else host)
    return f"http://{shown}:{port}"


def start_ui(settings: Settings, api_base_url: str, limits: ConnectionLimits | None = None) -> UiHandle:
    """Start the viser app on settings.host:settings.ui_port (0: any free port). Participants'
    data goes through the REST API at `api_base_url`; links shown to them use settings.public_url.
    `limits` (viser_compat.ConnectionLimits) bounds connections not yet admitted."""
    import viser  # noqa: PLC0415 keeps viser out of `import server.ui`

    from server.ui import csp  # noqa: PLC0415 keeps viser out of `import server.ui`
    from server.ui.app import StudyUi  # noqa: PLC0415 keeps viser out of `import server.ui`

    # viser's page and files carry the policy of this REST app (csp.py): from the first page on
    # (the configured port, or any server until the chosen port is known), then for its own port
    csp.install(api_base_url, settings.public_url, port=settings.ui_port or None)
    server = viser.ViserServer(host=settings.host, port=settings.ui_port, label="TidySim", verbose=False)
    csp.install(api_base_url, settings.public_url, port=server.get_port())
    study_ui = StudyUi(server, api_base_url=api_base_url, landing_base_url=settings.public_url or api_base_url, limits=limits)
    _attach_optional_front_ends(study_ui)
    handle = UiHandle(server, study_ui)
    links.remember_running_ui(handle.get_port())
    return handle


def _attach_optional_front_ends(study_ui: StudyUi) -> None:
    """Front ends that share the viser server: a module with `attach(study_ui)` (which calls
    study_ui.add_client_handler) is attached when it is installed. Import errors inside an
    installed module are real errors and propagate."""

    for module_name in OPTIONAL_FRONT_ENDS:
        if find_spec(module_name) is not None:
            module = import_module(module_name)
            if hasattr(module, "attach"):
                module.attach(study_ui)


OPTIONAL_FRONT_ENDS = ("server.ui.rating", "server.ui.preview")
