"""schemathesis against the app's own OpenAPI schema, in process (ASGI), on a real Redis:
every operation with schema-valid and schema-violating requests; no answer may be a 5xx."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from redis import Redis
from schemathesis import GenerationMode

from services.api.app import create_app
from services.core import sources, tenants
from services.core.redis_server import RedisServer, free_port
from services.core.settings import Settings

EXAMPLES_PER_MODE = 80
MIN_CASES = 1000


@pytest.fixture()
def fuzz_settings(tmp_path: Path) -> Iterator[tuple[Settings, str]]:
    """A Redis of its own (no workers: whatever is enqueued stays queued) with the extracts
    catalogue, and a key of tenant ``fuzz``."""
    server = RedisServer(port=free_port()).start()
    conn = Redis.from_url(server.url)
    sources.publish_extracts(conn, sources.scan_extracts(Settings().extracts_folder()))
    conn.close()
    (tmp_path / "crossing.csv").write_text("track_id,time_s,lat,lon\np,0,60.17,24.94\n")
    key, line = tenants.new_key("fuzz")
    try:
        yield (
            Settings(
                redis_url=server.url, api_keys=line, rate_limit_per_min=0, tracks_dir=tmp_path
            ),
            key,
        )
    finally:
        server.stop()


def _fuzz(operation: Any, mode: GenerationMode, key: str, seen: Counter[int]) -> list[str]:
    """Run one operation's cases of one mode; the server errors found."""
    label = f"{operation.method.upper()} {operation.path}"
    documented = set(operation.definition.raw.get("responses", {}))
    errors: list[str] = []

    @given(case=operation.as_strategy(generation_mode=mode))
    @settings(
        max_examples=EXAMPLES_PER_MODE,
        deadline=None,
        database=None,
        derandomize=True,  # the same cases on every run: CI failures reproduce
        suppress_health_check=list(HealthCheck),
    )
    def call(case: schemathesis.Case) -> None:
        response = case.call(headers={"X-API-Key": key})
        seen[response.status_code] += 1
        # a 5xx is a server error unless the schema promises it (/readyz: 503 = not ready,
        # which this worker-less app is)
        if response.status_code >= 500 and str(response.status_code) not in documented:
            errors.append(
                f"{label} -> {response.status_code}: {case.as_curl_command()}\n"
                f"{response.text[:500]}"
            )

    try:
        call()
    except Unsatisfiable:
        # nothing to violate: an operation without parameters has no negative cases
        assert mode is GenerationMode.NEGATIVE, label
    return errors


@pytest.mark.slow
def test_generated_requests_never_get_a_server_error(
    fuzz_settings: tuple[Settings, str], capsys: pytest.CaptureFixture[str]
) -> None:
    app_settings, key = fuzz_settings
    schema = schemathesis.openapi.from_asgi("/openapi.json", create_app(app_settings))
    by_mode: dict[str, Counter[int]] = {m.value: Counter() for m in GenerationMode}
    server_errors: list[str] = []
    per_operation: dict[str, int] = {}
    for result in schema.get_all_operations():
        operation = result.ok()
        label = f"{operation.method.upper()} {operation.path}"
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            before = by_mode[mode.value].total()
            server_errors += _fuzz(operation, mode, key, by_mode[mode.value])
            per_operation[label] = (
                per_operation.get(label, 0) + by_mode[mode.value].total() - before
            )
    total = sum(per_operation.values())
    with capsys.disabled():
        print(f"\nschemathesis: {total} cases over {len(per_operation)} operations")
        for mode_name, counts in by_mode.items():
            print(f"  {mode_name}: statuses {dict(sorted(counts.items()))}")
    assert server_errors == [], "\n\n".join(server_errors[:5])
    assert total >= MIN_CASES, per_operation
    assert len(per_operation) >= 12, per_operation
