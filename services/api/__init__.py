"""The HTTP API (FastAPI, under ``/v1``): ``python -m services.api`` or ``saferoute up``."""
