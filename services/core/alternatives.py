"""A mission's alternative routes and the one its operator chose to fly.

A finished mission's record holds the primary route as before (``receipt``, ``blob_route``,
``files``) and, in ``alternatives``, the other routes of ``"alternatives": K`` (each its
receipt, its route document's and its files' blob digests). Index 0 is the primary. The
operator's choice is the record's ``chosen`` field (0 unless set): ``route.<format>`` and
uploads serve the chosen route.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from redis import Redis

from saferoute.route import Route
from services.core import keys, tenants
from services.core.status import FINISHED

FIELD = "alternatives"
CHOSEN = "chosen"
ROUTE = "json"
"""The route document's name among a route's files (``route.json``)."""


def encode(routes: Sequence[Route], stored: Sequence[dict[str, str]]) -> str:
    """The ``alternatives`` field: per route after the primary, its receipt and blobs
    (``stored``: ``{"route": digest, ".geojson": digest, ...}``)."""
    out = []
    for route, digests in zip(routes, stored, strict=True):
        files = {k: v for k, v in digests.items() if k != "route"}
        out.append({"receipt": route.receipt.to_dict(), "route": digests["route"], "files": files})
    return keys.canonical_json(out)


@dataclass(frozen=True)
class Routes:
    """A finished mission's routes as stored: index -> receipt and blob digests."""

    receipts: list[dict[str, Any]]
    files: list[dict[str, str]]
    """Per route: ``json`` (the route document) and each format's extension -> digest."""
    chosen: int

    def __len__(self) -> int:
        return len(self.receipts)


_FIELDS = ("receipt", "blob_route", "files", FIELD, CHOSEN, tenants.FIELD)


def read(conn: Redis, mission_id: str, tenant: str) -> Routes | None:
    """The mission's routes (None: missing, another tenant's, or not finished with files)."""
    row: list[bytes | None] = conn.hmget(  # type: ignore[assignment]
        keys.mission_record(mission_id), [*_FIELDS, "status"]
    )
    receipt, route, files, alts, chosen, owner, status = row
    if owner != tenant.encode() or status != FINISHED.encode() or not receipt or not route:
        return None
    receipts = [json.loads(receipt)]
    digests = [{ROUTE: route.decode(), **json.loads(files or b"{}")}]
    for entry in json.loads(alts or b"[]"):
        receipts.append(entry["receipt"])
        digests.append({ROUTE: entry["route"], **entry["files"]})
    index = int(chosen or 0)
    return Routes(receipts, digests, index if 0 <= index < len(receipts) else 0)


# Set the choice on a finished mission of the tenant only, atomically (a record that expired
# meanwhile is not re-created as a stub): 1 set; -1 no such mission of the tenant's; -2 not
# finished; -3 no such alternative.
_CHOOSE = """
if redis.call('HGET', KEYS[1], ARGV[1]) ~= ARGV[2] then return -1 end
if redis.call('HGET', KEYS[1], 'status') ~= 'finished' then return -2 end
local alts = redis.call('HGET', KEYS[1], ARGV[3])
local n = 1
if alts then n = n + #cjson.decode(alts) end
local i = tonumber(ARGV[4])
if i < 0 or i >= n then return -3 end
redis.call('HSET', KEYS[1], ARGV[5], i)
return 1
"""

NOT_FOUND, NOT_FINISHED, NO_SUCH_ROUTE = -1, -2, -3


def choose(conn: Redis, mission_id: str, tenant: str, index: int) -> int:
    """Make route ``index`` the one served and uploaded; 1, or one of :data:`NOT_FOUND`,
    :data:`NOT_FINISHED`, :data:`NO_SUCH_ROUTE`."""
    script = conn.register_script(_CHOOSE)
    args = [tenants.FIELD, tenant, FIELD, index, CHOSEN]
    return int(script(keys=[keys.mission_record(mission_id)], args=args))  # type: ignore[arg-type]


def route_digest(conn: Redis, mission_id: str, tenant: str, index: int) -> str | None:
    """The route document of route ``index`` (for uploads); None when it is gone."""
    routes = read(conn, mission_id, tenant)
    if routes is None or not 0 <= index < len(routes):
        return None
    return routes.files[index][ROUTE]
