"""Bearer tokens: made here, shown once, stored only as their SHA-256 hash.

Tokens are 32 random bytes (URL-safe base64), so a fast unsalted hash is enough: there is
nothing to guess from. The admin token comes from the setting HANDOVER_ADMIN_TOKEN, or is
generated at first start, printed once and kept hashed in `admin_credentials`.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import models


def new_token() -> str:
    """A fresh random bearer token (43 URL-safe characters)."""
    return secrets.token_urlsafe(32)


def new_join_code() -> str:
    """A session's join code: short enough to type, long enough not to guess (10 chars)."""
    return secrets.token_urlsafe(8)[:10]


def hash_token(token: str) -> str:
    """Hex SHA-256 of the token."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def same_token(token: str, token_hash: str) -> bool:
    """Constant-time comparison of a presented token with a stored hash."""
    return hmac.compare_digest(hash_token(token), token_hash)


def ensure_admin_token(db: Session, configured: str | None) -> str | None:
    """Make sure an admin credential exists; return a NEW token to print once, else None.

    With a configured token, its hash is stored (if not already) and nothing is printed.
    Without one, a token is generated only if no admin credential exists yet.
    """
    if configured:
        digest = hash_token(configured)
        exists = db.scalar(
            select(models.AdminCredential.id).where(models.AdminCredential.token_hash == digest)
        )
        if exists is None:
            db.add(models.AdminCredential(token_hash=digest))
            db.commit()
        return None
    if db.scalar(select(models.AdminCredential.id).limit(1)) is not None:
        return None
    token = new_token()
    db.add(models.AdminCredential(token_hash=hash_token(token)))
    db.commit()
    return token


def is_admin_token(db: Session, token: str) -> bool:
    """True if the token is one of the stored admin credentials."""
    digest = hash_token(token)
    return (
        db.scalar(
            select(models.AdminCredential.id).where(models.AdminCredential.token_hash == digest)
        )
        is not None
    )


def rater_for_token(db: Session, token: str) -> models.Rater | None:
    """The rater this token belongs to, or None."""
    return db.scalar(select(models.Rater).where(models.Rater.token_hash == hash_token(token)))
