"""Secrets: participant tokens and researcher keys. Only SHA-256 hashes are stored; a lookup by
hash is a unique-index probe, and the final comparison is constant-time."""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
from pathlib import Path

TOKEN_BYTES = 32  # 256 random bits


def new_secret(prefix: str) -> str:
    """e.g. 'tsp_' + 43 url-safe characters; the prefix tells a participant token ('tsp_') from a
    researcher key ('tsk_') or a rater token ('tsr_') when one is pasted in the wrong place."""
    return prefix + secrets.token_urlsafe(TOKEN_BYTES)


def hash_secret(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def matches(secret: str, stored_hash: str) -> bool:
    return hmac.compare_digest(hash_secret(secret), stored_hash)


def private_dir(path: Path, exist_ok: bool = True) -> Path:
    """Create `path` and any missing parents readable by this user only (0700): model folders
    hold the study's fitted weights. Existing parents keep their modes."""
    missing = [p for p in (path, *path.parents) if not p.exists()]
    for folder in reversed(missing):
        folder.mkdir(mode=0o700, exist_ok=True)
        os.chmod(folder, 0o700)  # mkdir's mode is filtered by the umask
    if not exist_ok and not missing:
        raise FileExistsError(path)
    return path


def private_file(path: Path) -> None:
    """Create an empty file readable by this user only (0600) if there is none yet (the SQLite
    database: SQLite gives its -wal and -shm files the database file's mode)."""
    if not path.exists():
        os.close(os.open(path, os.O_CREAT | os.O_WRONLY, 0o600))
        os.chmod(path, 0o600)


def new_public_id(prefix: str = "p") -> str:
    """Public, non-secret identifiers (participants in exports)."""
    return f"{prefix}_{secrets.token_hex(6)}"
