"""API keys and roles: who may read, plan and administer.

A key is shown once, when it is made; the database keeps only its SHA-256. Keys are 256 random
bits, so a fast hash is enough: nobody can search that space, and a slow hash would only cost
every request its time.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass
from datetime import UTC, datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import ApiKey
from app.errors import InvalidRequestError, NotFoundError

# Each role may do what the roles before it may.
ROLES = ("analyst", "planner", "admin")
KEY_PREFIX = "waitr_"


@dataclass(frozen=True)
class Caller:
    """Who sent a request: a role, and the key that proved it ("" when the service is open)."""

    role: str
    key_id: str = ""
    name: str = ""

    def may(self, role: str) -> bool:
        """True if this caller's role is role or above it (never for the anonymous caller)."""
        return self.role in ROLES and ROLES.index(self.role) >= ROLES.index(role)

    def owns(self, owner_key_id: str) -> bool:
        """True if this caller may change what owner_key_id made (admins may change anything)."""
        return self.may("admin") or (bool(self.key_id) and self.key_id == owner_key_id)


# Everyone, when no key exists: the service is open (and then listens on loopback only).
OPEN = Caller(role="admin")
# Whoever calls a public route: it may do nothing that needs a role.
ANONYMOUS = Caller(role="anonymous")


def key_digest(key: str) -> str:
    """The stored form of a key: its SHA-256 in hex."""
    return hashlib.sha256(key.encode()).hexdigest()


def create_key(*, session: Session, role: str, name: str | None = None) -> tuple[ApiKey, str]:
    """A new key of role: its row, and the key itself (shown once, never stored)."""
    if role not in ROLES:
        raise InvalidRequestError(f"unknown role {role!r}: use one of {', '.join(ROLES)}")
    name = (name or "").strip() or f"{role}-{secrets.token_hex(3)}"
    if len(name) > 200:
        raise InvalidRequestError(f"a key's name is at most 200 characters, got {len(name)}")
    key = KEY_PREFIX + secrets.token_urlsafe(32)
    row = ApiKey(name=name, role=role, key_hash=key_digest(key), created_at=datetime.now(UTC))
    session.add(row)
    session.commit()
    return row, key


def list_keys(*, session: Session) -> list[ApiKey]:
    """Every key, revoked ones too, oldest first."""
    return list(session.scalars(select(ApiKey).order_by(ApiKey.created_at, ApiKey.id)))


def revoke_key(*, session: Session, key: str) -> ApiKey:
    """Revoke the key with this id or name (idempotent); a name must be unambiguous."""
    rows = list(session.scalars(select(ApiKey).where(ApiKey.id == key)))
    rows = rows or list(session.scalars(select(ApiKey).where(ApiKey.name == key)))
    if not rows:
        raise NotFoundError(f"no API key with id or name {key!r}")
    if len(rows) > 1:
        raise InvalidRequestError(f"{len(rows)} keys are named {key!r}: revoke one by its id")
    row = rows[0]
    if row.revoked_at is None:
        row.revoked_at = datetime.now(UTC)
        session.commit()
    return row


def any_active_key(*, session: Session) -> bool:
    """True if some key is not revoked: then every request needs one."""
    return session.scalar(select(ApiKey.id).where(ApiKey.revoked_at.is_(None)).limit(1)) is not None


def find_caller(*, session: Session, key: str) -> Caller | None:
    """The caller a key proves, or None for an unknown or revoked key."""
    digest = key_digest(key)
    row = session.scalar(select(ApiKey).where(ApiKey.key_hash == digest))
    # The lookup goes by digest, so its timing tells nothing about the key; the final
    # comparison is constant-time all the same.
    if row is None or row.revoked_at is not None or not hmac.compare_digest(row.key_hash, digest):
        return None
    return Caller(role=row.role, key_id=row.id, name=row.name)
