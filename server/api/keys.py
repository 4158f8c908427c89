"""Researcher keys, for an admin key only: list them, create one (shown once, for every study or
scoped to some), change the studies one reaches, revoke one. A study-scoped key is refused (403) on every route here."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, status

from server import crud
from server import models as m
from server.db import writing
from server.deps import ResearcherDep, SessionDep
from server.schemas import KeyCreated, KeyIn, KeyOut, KeyScopeIn

router = APIRouter(tags=["researcher"])
KeyId = Path(ge=1, le=2**31 - 1, description="the key's id, as in GET /api/keys")
WHAT = "managing researcher keys"


def admin_key(key: ResearcherDep) -> crud.Researcher:
    """An admin key, else 403: before the body is read, so a scoped key learns nothing from a 422."""
    key.require_admin(WHAT)
    return key


AdminDep = Annotated[crud.Researcher, Depends(admin_key)]


def key_out(row: m.ApiKey, caller: crud.Researcher) -> KeyOut:
    return KeyOut(
        id=row.id,
        name=row.name,
        studies=row.studies,
        created_at=row.created_at,
        revoked_at=row.revoked_at,
        last_used_at=row.last_used_at,
        current=row.id == caller.key_id,
    )


@router.get("/api/keys")
def list_keys(session: SessionDep, key: AdminDep) -> list[KeyOut]:
    """Every researcher key, revoked ones too, oldest first: never a key itself or its hash."""
    return [key_out(row, key) for row in crud.list_api_keys(session)]


@router.post("/api/keys", status_code=status.HTTP_201_CREATED)
def create_key(body: KeyIn, session: SessionDep, key: AdminDep) -> KeyCreated:
    """A new key, shown only in this answer; `studies` scopes it, null makes an admin key."""
    with writing(session):
        row, secret = crud.new_api_key(session, body.name, body.studies)
        reach = f"studies: {', '.join(row.studies)}" if row.studies is not None else "admin"
        crud.audit(session, key.name, "create_key", f"{row.name} ({reach})")
    return KeyCreated(**key_out(row, key).model_dump(), key=secret)


@router.patch("/api/keys/{key_id}")
def rescope_key(body: KeyScopeIn, session: SessionDep, key: AdminDep, key_id: int = KeyId) -> KeyOut:
    """Change the studies a key reaches, at once for its next request; not the caller's own key
    and not a revoked one (409)."""
    with writing(session):
        row = crud.rescope_api_key(session, key_id, body.studies, key.key_id)
        reach = f"studies: {', '.join(row.studies)}" if row.studies is not None else "admin"
        crud.audit(session, key.name, "scope_key", f"{row.name} (key {row.id}, {reach})")
    return key_out(row, key)


@router.post("/api/keys/{key_id}/revoke")
def revoke_key(session: SessionDep, key: AdminDep, key_id: int = KeyId) -> KeyOut:
    """Revoke one key: from now on every request with it is refused (401). Revoking a revoked key
    changes nothing; revoking the caller's own key signs the caller out."""
    with writing(session):
        row = crud.revoke_api_key(session, key_id)
        crud.audit(session, key.name, "revoke_key", f"{row.name} (key {row.id})")
    return key_out(row, key)
