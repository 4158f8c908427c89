"""The Content-Security-Policy (and two more headers) of the 3D app's pages, which viser serves
itself: `install(api_base_url, public_url)` makes every viser server of the process send them
(through server/ui/viser_compat.py `send_headers`), so `tidysim serve` sends them with or without
a reverse proxy.

What viser's page needs, and the narrowest rule that gives it:
- its one inline script (viser/client/build/index.html), which decompresses the app with
  WebAssembly and inserts it as an inline module script and an inline style sheet: that script's
  hash, `'strict-dynamic'` (what it inserts is trusted, nothing else) and `'wasm-unsafe-eval'`;
- `'unsafe-eval'`: viser's Gaussian-splat sorter (an emscripten module, started with the page)
  builds its bindings with `Function(...)`. Refused, every page load reports a violation and
  splats cannot render (the app draws none; everything else works, tested). The one eval of
  server data in viser (its RunJavascriptMessage) is reachable only from this server, as the
  websocket may go nowhere else (below), and TidySim sends no such message;
- the app's inline event handlers (server/ui/chrome.py: an image's `onerror` that viser's HTML
  element runs): `'unsafe-hashes'` with the hash of each handler the app sends, no other;
- its websocket to its own host and port (`connect-src 'self'`): a `?websocket=` naming any other
  server is refused, which could otherwise send the page HTML with handlers of its own;
- style sheets the app inserts (its components, the inline sheet): `'unsafe-inline'` for styles;
- images, fonts and workers from the page itself, `data:` and `blob:` URLs;
- framed only by itself and the REST app's pages (the study frame page, the dashboard's preview).
Nothing else: no plugins, no `<base>`, no forms, no frames inside it. Browsers need
`'strict-dynamic'` and `'unsafe-hashes'` (Chrome and Edge 79+, Firefox 108+, Safari 15.4+).
"""

from __future__ import annotations

import base64
import hashlib
import html.parser
from pathlib import Path
from urllib.parse import urlsplit

import viser

from server.ui import chrome, viser_compat

VISER_INDEX = Path(viser.__file__).parent / "client" / "build" / "index.html"


class _Scripts(html.parser.HTMLParser):
    """Inline `<script>` contents and inline event-handler attribute values of an HTML text."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.inline: list[str] = []
        self.handlers: list[str] = []
        self._in_script = False
        self._text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.handlers += [value for name, value in attrs if name.startswith("on") and value is not None]
        if tag == "script" and not dict(attrs).get("src"):
            self._in_script, self._text = True, []

    def handle_data(self, data: str) -> None:
        if self._in_script:
            self._text.append(data)

    def handle_endtag(self, tag: str) -> None:
        if tag == "script" and self._in_script:
            self._in_script = False
            self.inline.append("".join(self._text))


def _scripts(text: str) -> _Scripts:
    parser = _Scripts()
    parser.feed(text)
    parser.close()
    return parser


def source_hash(source: str) -> str:
    """A CSP hash source: `'sha256-<base64>'` of the UTF-8 text, exactly as the browser hashes it."""
    return "'sha256-" + base64.b64encode(hashlib.sha256(source.encode("utf-8")).digest()).decode("ascii") + "'"


def app_handlers() -> list[str]:
    """The inline event handlers the 3D app sends into viser's page (server/ui/chrome.py)."""

    return [h for fragment in (chrome.INSTALL_HTML, chrome.READY_HTML) for h in _scripts(fragment).handlers]


def _origin(url: str | None) -> str | None:
    if not url:
        return None
    parts = urlsplit(url)
    return f"{parts.scheme}://{parts.netloc}" if parts.scheme in ("http", "https") and parts.netloc else None


class Policy:
    """The headers of one process's 3D app. The page may be framed by the REST app: the origins of
    `api_base_url` and `public_url`, and, as the study page links to the 3D app on the host name it
    was reached by (server/links.py `ui_base_url`), the REST port on the host name of each request."""

    def __init__(self, api_base_url: str, public_url: str | None = None, index: Path = VISER_INDEX) -> None:
        page = _scripts(index.read_text(encoding="utf-8"))
        if len(page.inline) != 1 or page.handlers:
            raise RuntimeError(f"viser's page ({index}) changed: re-check the policy in server/ui/csp.py")
        keywords = ["'strict-dynamic'", "'wasm-unsafe-eval'", "'unsafe-eval'", "'unsafe-hashes'"]
        handlers = dict.fromkeys(source_hash(h) for h in app_handlers())
        self.script_src = " ".join([source_hash(page.inline[0]), *keywords, *handlers])
        self.api_port = urlsplit(api_base_url).port
        self.ancestors = [o for o in dict.fromkeys((_origin(api_base_url), _origin(public_url))) if o]

    def frame_ancestors(self, host_header: str | None) -> list[str]:
        ancestors = ["'self'", *self.ancestors]
        hostname = urlsplit(f"//{host_header}").hostname if host_header else None
        if hostname and self.api_port and all(c.isalnum() or c in ".-:[]" for c in hostname):
            shown = f"[{hostname}]" if ":" in hostname else hostname
            ancestors += [f"{scheme}://{shown}:{self.api_port}" for scheme in ("http", "https")]
        return list(dict.fromkeys(ancestors))

    def content_security_policy(self, host_header: str | None) -> str:
        return "; ".join(
            [
                "default-src 'self'",
                f"script-src {self.script_src}",
                "style-src 'self' 'unsafe-inline'",
                "img-src 'self' data: blob:",
                "font-src 'self' data:",
                "connect-src 'self' data: blob:",
                "worker-src 'self' blob:",
                "object-src 'none'",
                "base-uri 'none'",
                "form-action 'none'",
                "frame-src 'none'",
                "frame-ancestors " + " ".join(self.frame_ancestors(host_header)),
            ]
        )

    def headers(self, request: object) -> dict[str, str]:
        host = getattr(request, "headers", {}).get("Host")
        return {
            "Content-Security-Policy": self.content_security_policy(host),
            "X-Content-Type-Options": "nosniff",
            "Referrer-Policy": "no-referrer",  # the page's address carries a one-time ticket
        }


def install(api_base_url: str, public_url: str | None = None, port: int | None = None) -> Policy:
    """Send the policy from the viser server on `port` (None: from every server without a
    policy of its own): each server's pages name its own REST app as the one that may frame them."""

    policy = Policy(api_base_url, public_url)
    viser_compat.send_headers(policy.headers, port)
    return policy
