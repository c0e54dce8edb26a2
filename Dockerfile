# pumpsched: one image for the command line and (later) the API service.
# Build: docker build -t pumpsched .    Run: docker run --rm pumpsched network info
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1

# torch is pinned to 2.13.0 in pyproject.toml. To keep the image small, point pip at a
# CPU-only wheel index for it at build time:
#   docker build --build-arg PIP_EXTRA_INDEX_URL=<your CPU wheel index> -t pumpsched .
ARG PIP_EXTRA_INDEX_URL=""
ENV PIP_EXTRA_INDEX_URL=${PIP_EXTRA_INDEX_URL}

WORKDIR /srv/pumpsched
COPY pyproject.toml README.md ./
COPY simulator ./simulator
COPY policies ./policies
COPY app ./app
COPY data/examples ./data/examples
RUN pip install . && useradd --create-home pumpsched && chown -R pumpsched /srv/pumpsched
USER pumpsched

ENTRYPOINT ["pumpsched"]
CMD ["--help"]
