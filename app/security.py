"""API keys and roles.

A key is ``psk_`` followed by 43 URL-safe characters (256 random bits). The database keeps
only its HMAC-SHA-256 (hex) under the server's secret (:meth:`app.settings.Settings.
api_key_secret`) and its first characters, to tell keys apart in listings: a copy of the
database alone does not let anyone test guessed keys. A caller sends it as
``Authorization: Bearer <key>``.

Keys stored by earlier versions (a bare SHA-256) still work: the first lookup that finds
one re-hashes it with the secret (:func:`app.crud.find_api_key`).

Roles are ordered: ``read`` < ``operate`` < ``admin``; a route asks for the least role it
needs and any higher role passes.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

__all__ = [
    "KEY_PREFIX",
    "MIN_KEY_LENGTH",
    "ROLES",
    "SHOWN_CHARACTERS",
    "hash_key",
    "legacy_hash",
    "new_key",
    "role_allows",
]

#: Roles from least to most allowed.
ROLES: tuple[str, ...] = ("read", "operate", "admin")
KEY_PREFIX = "psk_"
#: Shortest key accepted from ``PUMPSCHED_API_KEYS``.
MIN_KEY_LENGTH = 32
#: Characters of a key kept in clear (prefix included), to recognise it in listings.
SHOWN_CHARACTERS = 10


def new_key() -> str:
    """A fresh random key."""
    return KEY_PREFIX + secrets.token_urlsafe(32)


def hash_key(key: str, secret: bytes) -> str:
    """The HMAC-SHA-256 (hex) under ``secret`` with which ``key`` is stored and looked up."""
    return hmac.new(secret, key.encode(), hashlib.sha256).hexdigest()


def legacy_hash(key: str) -> str:
    """The bare SHA-256 (hex) under which earlier versions stored ``key``."""
    return hashlib.sha256(key.encode()).hexdigest()


def role_allows(role: str, needed: str) -> bool:
    """Whether a key of ``role`` may call a route that needs ``needed``."""
    return ROLES.index(role) >= ROLES.index(needed)
