"""Constants and helpers of the service tests (the fixtures are in conftest.py)."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import threading
import time
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import httpx
from redis import Redis

REPO = Path(__file__).resolve().parents[2]
TERMINAL = {"finished", "failed"}

# Two tenants with a key each (made like `saferoute keys new` makes them; fixed so that
# failures reproduce). The service is configured with their hashes only.
KEY_A = "sr_test-key-of-tenant-alpha-0123456789abcdef"
KEY_B = "sr_test-key-of-tenant-bravo-0123456789abcdef"
TENANT_A, TENANT_B = "alpha", "bravo"
API_KEY = KEY_A
"""The key the dashboard's tests type in (tenant A's)."""


QUOTAS_FOR_THE_SUITE = {
    f"SAFEROUTE_QUOTA_{name}": "1000000"
    for name in ("MAP_BUILDS", "MAP_BUILDS_PER_DAY", "MISSIONS", "REPLAYS", "CHECKS", "UPLOADS")
}
"""Quotas out of the way of the tests that share the session's two tenants."""


def api_keys_setting() -> str:
    """``SAFEROUTE_API_KEYS`` for the two test tenants."""
    from services.core.tenants import hash_key

    return f"{TENANT_A}:{hash_key(KEY_A)},{TENANT_B}:{hash_key(KEY_B)}"


# A 500 m x 560 m box in central Helsinki (inside the bundled sample extract).
BBOX = {"south": 60.1665, "west": 24.9365, "north": 60.1715, "east": 24.9455}
START = {"lat": 60.1680, "lon": 24.9380}
GOAL = {"lat": 60.1702, "lon": 24.9440}


def weights_for(name: str) -> dict[str, float]:
    """Weights unique to ``name`` (a test's own maps), equivalent for planning."""
    tweak = int(hashlib.sha256(name.encode()).hexdigest()[:6], 16) / 1e8
    return {"safe": round(5.0 + tweak, 8)}


class OverpassStub:
    """An Overpass stand-in on loopback: answers every query with ``body`` (Overpass JSON,
    ``out geom``) and keeps the queries in ``requests``. ``held``: it answers only once the
    test sets ``answer`` (a build then waits in its download as long as the test needs)."""

    def __init__(self, body: bytes, *, held: bool = False) -> None:
        self.requests: list[str] = []
        self.answer = threading.Event()
        if not held:
            self.answer.set()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 (http.server's name)
                length = int(self.headers.get("Content-Length", 0))
                outer.requests.append(self.rfile.read(length).decode())
                outer.answer.wait(90)
                # the asking build may be dead by now
                with contextlib.suppress(OSError):
                    self.send_response(200)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(body)))
                    self.end_headers()
                    self.wfile.write(body)

            def log_message(self, format: str, *args: Any) -> None:
                pass

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}/api/interpreter"
        threading.Thread(target=self._server.serve_forever, daemon=True).start()

    @property
    def asked(self) -> int:
        """Queries received so far."""
        return len(self.requests)

    def stop(self) -> None:
        self.answer.set()
        self._server.shutdown()
        self._server.server_close()


@dataclass
class Service:
    url: str
    redis_url: str
    redis: Redis
    http: httpx.Client
    logs: Path
    overpass: OverpassStub
    tracks_dir: Path
    other: httpx.Client
    """The same service as tenant B (``http`` is tenant A)."""
    vehicles: dict[str, Any]
    """name -> vehicle-side peer (tests/vehicles.py) or a bare address, as in the settings."""

    def wait(
        self,
        path: str,
        timeout_s: float = 60.0,
        poll_s: float = 0.05,
        client: httpx.Client | None = None,
    ) -> dict[str, Any]:
        """GET ``path`` (as tenant A, or ``client``) until its status is terminal."""
        deadline = time.monotonic() + timeout_s
        while True:
            r = (client or self.http).get(path)
            r.raise_for_status()
            body: dict[str, Any] = r.json()
            if body["status"] in TERMINAL:
                return body
            if time.monotonic() > deadline:
                raise AssertionError(f"{path} still {body['status']} after {timeout_s} s: {body}")
            time.sleep(poll_s)


def mission_body(name: str, **overrides: Any) -> dict[str, Any]:
    body: dict[str, Any] = {
        "start": START,
        "goal": GOAL,
        "bbox": BBOX,
        "weights": weights_for(name),
    }
    body.update(overrides)
    return body


def metric(text: str, name: str) -> float:
    """A sample's value from Prometheus text (``name`` with its labels, if any)."""
    for line in text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[-1])
    raise KeyError(name)


def dump(obj: Any) -> str:
    return json.dumps(obj, indent=1)[:2000]


def tracks_csv(n: int = 4, seconds: int = 90) -> bytes:
    """Pedestrians walking across the line from START to GOAL at 1.4 m/s (our CSV layout)."""
    out = io.StringIO()
    out.write("track_id,time_s,lat,lon,width_m,kind\n")
    for k in range(n):
        f = (k + 1) / (n + 1)
        lat0 = START["lat"] + f * (GOAL["lat"] - START["lat"]) - 0.0004
        lon0 = START["lon"] + f * (GOAL["lon"] - START["lon"])
        for t in range(seconds):
            lat = lat0 + t * 1.4 / 111_400.0
            out.write(f"p{k},{t},{lat:.7f},{lon0:.7f},0.6,pedestrian\n")
    return out.getvalue().encode()
