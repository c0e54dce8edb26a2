# pumpsched: one image for the REST API service (default) and the command line.
# Build: docker build -t pumpsched .
#        (no Docker Hub? `docker/base-from-debian.sh` builds a Debian bookworm base, then
#        docker build --build-arg BASE=pumpsched-base:bookworm -t pumpsched . ; or `make docker`)
# Run:   docker run --rm -p 8000:8000 -v pumpsched-data:/srv/pumpsched/data pumpsched
#        (prints a fresh admin API key on the first start; data and database in the volume)
#        docker run --rm pumpsched network info      (any other pumpsched command)
#
# BASE: any image with Python 3.11 and its venv module on PATH as python3 (python:3.11-slim,
# or Debian bookworm with python3, python3-venv, ca-certificates). The project is installed
# into the virtual environment /opt/venv on either, as Debian's system Python is externally
# managed.
ARG BASE=python:3.11-slim

FROM ${BASE} AS build
ENV PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH
# torch is pinned to 2.13.0 in pyproject.toml; PyTorch's CPU wheel index keeps the image
# free of the multi-GB CUDA build (override with --build-arg to use a mirror, or set it
# empty when that index is unreachable and a CPU wheel is in docker/wheels/).
ARG PIP_EXTRA_INDEX_URL="https://download.pytorch.org/whl/cpu"
# Wheels in docker/wheels/ are candidates beside the indexes; a local version sorts above
# the plain one (2.13.0+cpu > 2.13.0), so torch-2.13.0+cpu-*.whl there is the one installed.
# --build-arg PIP_NO_INDEX=1: no index at all, only docker/wheels/ (an offline build from a
# wheelhouse filled on the host: pip download -d docker/wheels . pip 'setuptools>=77').
ARG PIP_NO_INDEX
COPY docker/wheels /tmp/wheels
WORKDIR /tmp/pumpsched
COPY pyproject.toml README.md ./
COPY simulator ./simulator
COPY policies ./policies
COPY app ./app
RUN python3 -m venv /opt/venv \
    && pip install --upgrade pip \
    && pip install --find-links /tmp/wheels . \
    && pip check

# The image itself: the base, the virtual environment, and the shipped data (no wheels, no
# build files).
FROM ${BASE}
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PATH=/opt/venv/bin:$PATH
RUN useradd --create-home pumpsched
COPY --from=build /opt/venv /opt/venv
WORKDIR /srv/pumpsched
COPY --chown=pumpsched data/examples ./data/examples
COPY --chown=pumpsched data/policies ./data/policies
RUN chown pumpsched /srv/pumpsched /srv/pumpsched/data
USER pumpsched

ENV PUMPSCHED_DATA_DIR=/srv/pumpsched/data \
    PUMPSCHED_HOST=0.0.0.0
EXPOSE 8000
VOLUME /srv/pumpsched/data

ENTRYPOINT ["pumpsched"]
CMD ["serve"]
