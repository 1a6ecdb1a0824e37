# saferoute: a plans or replays worker (RQ, one queue per container). Build from the repository root:
#   docker build -f services/worker/Dockerfile .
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
# SAFEROUTE_QUEUE picks the queue: plans (default), replays or uploads; one queue per container
ENV SAFEROUTE_QUEUE=plans
HEALTHCHECK --interval=30s --timeout=10s --start-period=60s --retries=3 \
    CMD ["sh", "-c", "python -m services.core.healthcheck \"$SAFEROUTE_QUEUE\""]
CMD ["sh", "-c", "exec python -m services.worker \"$SAFEROUTE_QUEUE\""]
