"""server/ui/csp.py without a browser: the hashes are those of what viser's page and the app
really run, the frame ancestors follow the request's host name safely, and the hook sends the
headers on every HTTP answer of a real viser server. The browser side: tests/browser/test_csp.py."""

from __future__ import annotations

import base64
import hashlib
import html
import re

import httpx
import pytest
import viser

from server.ui import chrome, csp, viser_compat


def sha256(text: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode()).digest()).decode() + "'"


def test_the_script_hashes_are_of_viser_s_loader_and_the_app_s_handlers() -> None:
    page = csp.VISER_INDEX.read_text(encoding="utf-8")
    (loader,) = re.findall(r"<script[^>]*>(.*?)</script>", page, flags=re.S)  # one inline script, no others
    policy = csp.Policy("http://127.0.0.1:8000")
    assert policy.script_src.split()[0] == sha256(loader)
    handlers = [h for fragment in (chrome.INSTALL_HTML, chrome.READY_HTML) for h in re.findall(r'onerror="([^"]*)"', fragment)]
    assert len(handlers) == 2
    for handler in handlers:  # as the browser hashes it: the attribute's value, entities decoded
        assert sha256(html.unescape(handler)) in policy.script_src
    assert "'unsafe-inline'" not in policy.script_src


def test_frame_ancestors_are_the_rest_app_and_the_request_s_host_name_only() -> None:
    policy = csp.Policy("http://127.0.0.1:8000", "https://study.example.org/")
    assert policy.frame_ancestors("10.0.0.5:8080") == [
        "'self'",
        "http://127.0.0.1:8000",
        "https://study.example.org",
        "http://10.0.0.5:8000",
        "https://10.0.0.5:8000",
    ]
    assert policy.frame_ancestors("[::1]:8080")[-1] == "https://[::1]:8000"
    for bad in ("evil; script-src *", "a'b:8080", "x y", "", None):  # nothing of a bad Host header is sent
        assert policy.frame_ancestors(bad) == ["'self'", "http://127.0.0.1:8000", "https://study.example.org"], bad
    header = policy.content_security_policy("evil; script-src *:8080")
    assert "evil" not in header and header.count("script-src ") == 1


@pytest.fixture
def viser_server():
    csp.install("http://127.0.0.1:7999")  # as start_ui: a policy before the server starts (and its hook)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    csp.install("http://127.0.0.1:8000", port=server.get_port())  # this server's own: others keep theirs
    yield server
    server.stop()
    viser_compat.forget_headers(server.get_port())
    viser_compat.forget_headers(None)


def test_every_http_answer_of_viser_carries_the_headers(viser_server) -> None:
    base = f"http://127.0.0.1:{viser_server.get_port()}"
    for path, status in (("/", 200), ("/?websocket=ws%3A%2F%2Fx", 200), ("/nosuch.js", 404), ("/../x", 404)):
        r = httpx.get(base + path, timeout=30)
        assert r.status_code == status, path
        assert (
            "object-src 'none'" in r.headers["content-security-policy"]
            and "frame-ancestors 'self'" in r.headers["content-security-policy"]
        ), path
        assert r.headers["x-content-type-options"] == "nosniff" and r.headers["referrer-policy"] == "no-referrer"
    assert viser_compat._SERVE_OPTIONS["process_response"] is viser_compat._add_headers


def test_each_viser_server_carries_its_own_rest_apps_policy(viser_server) -> None:
    """Two 3D apps in one process (a test run's stacks, or a later `install`) keep each its own
    frame-ancestors: a later policy never replaces a running server's."""

    other = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        csp.install("http://127.0.0.1:9000", port=other.get_port())
        csp.install("http://127.0.0.1:7000")  # the default for servers without one of their own
        mine = httpx.get(f"http://127.0.0.1:{viser_server.get_port()}/", timeout=30).headers["Content-Security-Policy"]
        theirs = httpx.get(f"http://127.0.0.1:{other.get_port()}/", timeout=30).headers["Content-Security-Policy"]
    finally:
        other.stop()
        viser_compat.forget_headers(other.get_port())
    assert "http://127.0.0.1:8000" in mine and ":9000" not in mine and ":7000" not in mine
    assert "http://127.0.0.1:9000" in theirs and ":8000" not in theirs
