"""Who may call what: one rule per route of the app, shared by the fuzzer (to send the right
credentials) and the authorisation matrix (to check everybody else is refused).

A route without a rule here fails tests/server/test_auth.py, so a new endpoint cannot ship
without somebody deciding who may call it.
"""

from __future__ import annotations

import re
from typing import Literal

Credential = Literal["none", "participant", "rater", "researcher"]

# (method, path template) -> the one kind of credential that is accepted. "none": public.
RULES: dict[tuple[str, str], Credential] = {
    ("POST", "/api/studies/{study}/enrol"): "none",
    ("POST", "/api/handoff/redeem"): "none",  # the one-time ticket is the credential
    ("POST", "/api/preview/redeem"): "none",  # as above: a one-time preview ticket
    ("GET", "/api/participant/me"): "participant",
    ("GET", "/api/participant/scenes/next"): "participant",
    ("GET", "/api/participant/scenes/{scene}"): "participant",
    ("PUT", "/api/participant/scenes/{scene}/draft"): "participant",
    ("POST", "/api/participant/scenes/{scene}/submit"): "participant",
    ("POST", "/api/participant/finish"): "participant",
    ("GET", "/api/studies"): "researcher",
    ("POST", "/api/studies"): "researcher",
    ("GET", "/api/studies/{study}"): "researcher",
    ("PATCH", "/api/studies/{study}"): "researcher",
    ("GET", "/api/scenes"): "researcher",
    ("GET", "/api/studies/{study}/participants"): "researcher",
    ("GET", "/api/studies/{study}/participants/{participant_id}"): "researcher",
    ("POST", "/api/studies/{study}/participants/{participant_id}/preview"): "researcher",
    ("GET", "/api/studies/{study}/summary"): "researcher",
    ("GET", "/api/studies/{study}/scenes"): "researcher",
    ("GET", "/api/studies/{study}/scenes/{scene}/overlay"): "researcher",
    ("DELETE", "/api/studies/{study}/participants/{participant_id}"): "researcher",
    ("POST", "/api/studies/{study}/participants/{participant_id}/resume-link"): "researcher",
    ("GET", "/api/studies/{study}/export"): "researcher",
    ("POST", "/api/studies/{study}/export"): "researcher",
    ("POST", "/api/studies/{study}/import"): "researcher",
    ("GET", "/api/audit"): "researcher",
    ("GET", "/api/keys"): "researcher",
    ("POST", "/api/keys"): "researcher",
    ("POST", "/api/keys/{key_id}/revoke"): "researcher",
    ("PATCH", "/api/keys/{key_id}"): "researcher",
    ("POST", "/api/studies/{study}/test-runs"): "researcher",
    ("GET", "/api/studies/{study}/consent-versions"): "researcher",
    ("POST", "/predict"): "researcher",
    ("GET", "/api/studies/{study}/models"): "researcher",
    ("POST", "/api/studies/{study}/models/{version}/activate"): "researcher",
    ("GET", "/api/studies/{study}/models/{version}/user-space"): "researcher",
    ("POST", "/api/studies/{study}/rating-rounds"): "researcher",
    ("GET", "/api/studies/{study}/rating-rounds"): "researcher",
    ("GET", "/api/studies/{study}/rating-rounds/{name}/results"): "researcher",
    ("GET", "/api/rating-rounds/{name}/results"): "researcher",
    ("GET", "/api/rater/items"): "rater",
    ("PUT", "/api/rater/items/{item_id}"): "rater",
    ("POST", "/api/rater/submit"): "rater",
    ("GET", "/healthz"): "none",
}

# Researcher routes a study-scoped key (`tidysim admin create-key NAME --study S`) may not use (403).
ADMIN_ONLY: set[tuple[str, str]] = {
    ("GET", "/api/audit"),
    ("GET", "/api/keys"),
    ("POST", "/api/keys"),
    ("POST", "/api/keys/{key_id}/revoke"),
    ("PATCH", "/api/keys/{key_id}"),
}


def reaches_one_study(method: str, path: str) -> bool:
    """A researcher route on one study: a key scoped to other studies meets it as unknown (404)."""
    return "{study}" in path or "{name}" in path or (method, path) == ("POST", "/predict")


# Routes kept out of the OpenAPI schema (HTML pages of the participant front end); they are
# public, or check the participant token themselves (handoff), and are listed so that a new
# hidden route needs a decision too.
HIDDEN_ROUTE_PATTERNS = [r"^/study/", r"^/rate(/|$)", r"^/docs", r"^/redoc", r"^/openapi\.json$"]


def rule_for(method: str, path: str) -> Credential | None:
    return RULES.get((method.upper(), path))


def is_hidden_page(path: str) -> bool:
    return any(re.search(p, path) for p in HIDDEN_ROUTE_PATTERNS)
