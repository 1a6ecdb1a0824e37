# saferoute: one image for every service; docker-compose.yml picks each one's command.
#   docker build .                                  # everything (mapper, workers, janitor)
#   docker build --build-arg EXTRAS=service .       # the API alone: no SUMO, pyrosm, matplotlib
#                                                   # or pymavlink (it imports none of them)
FROM python:3.11-slim

ARG EXTRAS=service,all
# OPENBLAS_NUM_THREADS: the services' heavy work is numba's and GDAL's; OpenBLAS's idle threads
# would only spin beside it (saferoute._numba)
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    OPENBLAS_NUM_THREADS=1

WORKDIR /app
COPY pyproject.toml ./
COPY shared ./shared
COPY services ./services
# /data/blobs exists in the image, the service user's: a named volume mounted there (compose's
# blob cache) starts with that owner, so the services can write to it
RUN pip install ".[${EXTRAS}]" \
    && useradd --system --uid 10001 --home-dir /nonexistent saferoute \
    && mkdir -p /data/blobs /data/extracts /data/tracks \
    && chown saferoute /data/blobs

USER saferoute
EXPOSE 8000
# the default command is the API's; compose gives the others theirs
CMD ["python", "-m", "services.api", "--host", "0.0.0.0", "--port", "8000"]
