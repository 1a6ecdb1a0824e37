"""The service's commands of the ``saferoute`` CLI: ``up`` and ``keys``.

The library's CLI finds them through the ``saferoute.commands`` entry points
(``pyproject.toml``), so the library never imports the service. This module imports only the
standard library and :mod:`saferoute`; the service's modules are imported when a command runs,
and without the ``service`` extra the command says what to install instead of failing with a
traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from saferoute.cli import Run, Subparsers
from saferoute.errors import SafeRouteError


@contextmanager
def _service_imports() -> Iterator[None]:
    """Imports of the service's modules: a missing dependency becomes a clear error."""
    try:
        yield
    except ModuleNotFoundError as exc:
        raise SafeRouteError(
            f"the service's dependencies are not installed (no module {exc.name!r}); "
            "install the service extra: pip install 'saferoute[service]'"
        ) from None


def up(sub: Subparsers[argparse.ArgumentParser]) -> Run:
    """``saferoute up``: the whole service on this machine (:mod:`services.up`)."""
    u = sub.add_parser(
        "up",
        help="run the HTTP service here: API, mapper, workers (and a private Redis "
        "unless REDIS_URL is set)",
    )
    u.add_argument("--host", default="127.0.0.1", help="API address (default 127.0.0.1)")
    u.add_argument("--port", type=int, default=8000, help="API port (default 8000)")
    u.add_argument(
        "--dev",
        action="store_true",
        help="without SAFEROUTE_API_KEYS: no keys, one tenant 'dev', loopback only",
    )
    u.add_argument(
        "--plans-workers",
        type=int,
        default=None,
        help="plans worker processes (default: one per core)",
    )
    return _run_up


def _run_up(args: argparse.Namespace) -> int:
    with _service_imports():
        from services.up import run
    return run(args.host, args.port, args.plans_workers, dev=args.dev)


def keys(sub: Subparsers[argparse.ArgumentParser]) -> Run:
    """``saferoute keys new``: a new API key and its ``SAFEROUTE_API_KEYS`` entry."""
    k = sub.add_parser("keys", help="API keys of the service")
    ksub = k.add_subparsers(dest="keys_command", required=True)
    kn = ksub.add_parser(
        "new", help="print a new API key and its SAFEROUTE_API_KEYS entry (tenant:sha256)"
    )
    kn.add_argument("--tenant", required=True, help="tenant name: a-z 0-9 _ -, at most 32")
    return _run_keys_new


def _run_keys_new(args: argparse.Namespace) -> int:
    """Print a new key (give it to the client) and its line (append it to the server's
    ``SAFEROUTE_API_KEYS``); the server keeps only the hash."""
    with _service_imports():
        from services.core.tenants import new_key
    try:
        key, line = new_key(args.tenant)
    except ValueError as exc:
        print(f"saferoute keys: {exc}", file=sys.stderr)
        return 2
    print(f"key:  {key}")
    print(f"line: {line}")
    print(
        "give the key to the client (header X-API-Key); add the line to the server's "
        "SAFEROUTE_API_KEYS (comma-separated)",
        file=sys.stderr,
    )
    return 0
