"""API keys and tenants: who is asking, and which records they may see.

Keys are configured hashed (``SAFEROUTE_API_KEYS=tenant:sha256hex,...``), so a leaked settings
file or log line holds no usable secret. A request's key is hashed and compared with every
configured hash in constant time (``secrets.compare_digest``); the match names its tenant.

Scoping a resource to its tenant takes two things, both here:

- its id is the content address of the request *and the tenant* (:func:`scoped_id`), so two
  tenants sending the same request get two records and never learn of each other;
- its record stores the tenant (field :data:`FIELD`), and every read checks it
  (:func:`visible`): ids are deterministic, so a tenant who guesses another's request can
  compute its id, and must still get a 404.

Maps are shared (content addressed, holding nothing of a tenant's).
"""

from __future__ import annotations

import hashlib
import re
import secrets
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from services.core import keys

FIELD = "tenant"
"""The field of a record's hash that names its tenant."""

DEV_TENANT = "dev"
"""The one tenant of ``saferoute up --dev`` (no keys; loopback only)."""

TENANT_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_-]{0,31}$")
_HEX64 = re.compile(r"^[0-9a-f]{64}$")
KEY_PREFIX = "sr_"


@dataclass(frozen=True)
class Principal:
    """Who sent a request: the tenant, and an id of the key (for per-key rate limits)."""

    tenant: str
    key_id: str


def hash_key(key: str) -> str:
    """sha256 hex of an API key: what ``SAFEROUTE_API_KEYS`` holds."""
    return hashlib.sha256(key.encode()).hexdigest()


def new_key(tenant: str) -> tuple[str, str]:
    """A fresh random key for ``tenant`` and its ``tenant:sha256hex`` settings line.

    Raises
    ------
    ValueError
        The tenant name is not 1-32 of ``a-z 0-9 _ -`` starting with a letter or digit.
    """
    check_tenant(tenant)
    key = KEY_PREFIX + secrets.token_urlsafe(32)
    return key, f"{tenant}:{hash_key(key)}"


def check_tenant(tenant: str) -> str:
    if not TENANT_PATTERN.match(tenant):
        raise ValueError(
            f"tenant name {tenant!r} is not 1-32 characters of a-z 0-9 _ - "
            "starting with a letter or digit"
        )
    return tenant


def parse_keys(text: str) -> dict[str, str]:
    """``tenant:sha256hex`` pairs, comma-separated -> {sha256hex: tenant}.

    A tenant may have several keys (rotation: add the new one, then drop the old).

    Raises
    ------
    ValueError
        An entry is not ``tenant:sha256hex`` (64 lower-case hex digits), naming the entry by
        position (never echoing it: it might be a raw key pasted by mistake).
    """
    table: dict[str, str] = {}
    for i, entry in enumerate(e.strip() for e in text.split(",")):
        if not entry:
            continue
        tenant, sep, digest = entry.partition(":")
        if not sep or not _HEX64.match(digest):
            raise ValueError(
                f"SAFEROUTE_API_KEYS entry {i + 1} is not tenant:sha256hex (64 lower-case hex "
                "digits); make one with `saferoute keys new --tenant NAME`"
            )
        if not TENANT_PATTERN.match(tenant):
            raise ValueError(
                f"SAFEROUTE_API_KEYS entry {i + 1}: the tenant name is not 1-32 characters of "
                "a-z 0-9 _ - starting with a letter or digit"
            )
        table[digest] = tenant
    return table


def authenticate(table: Mapping[str, str], key: str | None) -> Principal | None:
    """The principal whose key this is, or None. Every configured hash is compared (in
    constant time each), so the answer's timing does not tell which entry nearly matched."""
    if not key:
        return None
    digest = hash_key(key)
    found: str | None = None
    for known, tenant in table.items():
        if secrets.compare_digest(digest, known):
            found = tenant
    return None if found is None else Principal(found, digest[:16])


def scoped_id(kind: str, tenant: str, value: Any) -> str:
    """The content address of ``value`` as sent by ``tenant``."""
    return scoped_id_of_json(kind, tenant, keys.canonical_json(value))


def scoped_id_of_json(kind: str, tenant: str, value_json: str) -> str:
    """:func:`scoped_id` of the value whose canonical JSON is ``value_json``: the canonical
    JSON of ``{"request": value, "tenant": tenant}`` (keys sorted) spliced from its parts."""
    text = '{"request":' + value_json + ',"tenant":' + keys.canonical_json(tenant) + "}"
    return keys.content_id_of_json(kind, text)


def visible(raw: Mapping[bytes, bytes], tenant: str) -> bool:
    """Whether a record (a hash read as bytes) belongs to ``tenant``."""
    return raw.get(FIELD.encode()) == tenant.encode()
