"""Secrets: participant tokens and researcher keys. Only SHA-256 hashes are stored; a lookup by
hash is a unique-index probe, and the final comparison is constant-time."""

from __future__ import annotations

import hashlib
import hmac
import secrets

TOKEN_BYTES = 32  # 256 random bits


def new_secret(prefix: str) -> str:
    """e.g. 'tsp_' + 43 url-safe characters; the prefix tells a participant token ('tsp_') from a
    researcher key ('tsk_') or a rater token ('tsr_') when one is pasted in the wrong place."""
    return prefix + secrets.token_urlsafe(TOKEN_BYTES)


def hash_secret(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def matches(secret: str, stored_hash: str) -> bool:
    return hmac.compare_digest(hash_secret(secret), stored_hash)


def new_public_id(prefix: str = "p") -> str:
    """Public, non-secret identifiers (participants in exports)."""
    return f"{prefix}_{secrets.token_hex(6)}"
