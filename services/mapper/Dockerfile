# saferoute: the mapper (RQ worker of the maps queue). Build from the repository root:
#   docker build -f services/mapper/Dockerfile .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache

WORKDIR /app
COPY pyproject.toml ./
COPY shared ./shared
COPY services ./services
RUN pip install '.[service]' \
    && useradd --system --uid 10001 --home-dir /nonexistent saferoute

USER saferoute
HEALTHCHECK --interval=30s --timeout=10s --start-period=60s --retries=3 \
    CMD ["python", "-m", "services.core.healthcheck", "maps"]
CMD ["python", "-m", "services.mapper"]
