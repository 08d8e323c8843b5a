# WAITR-KG service image (README "Deployment with Docker").
#   docker build -t waitr-kg .                          the API (the last stage)
#   docker build --target oxigraph -t waitr-oxigraph .  the shared SPARQL store of compose.yaml
# BASE_IMAGE is any Debian-like image with python3 (3.11+) and its venv module.
ARG BASE_IMAGE=python:3.11-slim-bookworm
ARG OXIGRAPH_VERSION=0.5.13

# Builds the virtual environment; nothing of this stage but /opt/venv and /opt/waitr ships.
FROM ${BASE_IMAGE} AS builder
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1
WORKDIR /opt/waitr
COPY pyproject.toml ./
# The dependencies first, against a stub package, so that code changes reuse this layer.
# A CA bundle for pip (a TLS-inspecting proxy) may come in as the secret "pipca": a secret
# mount is never written to a layer.
RUN --mount=type=secret,id=pipca \
    set -eu; \
    if [ -s /run/secrets/pipca ]; then export PIP_CERT=/run/secrets/pipca; fi; \
    mkdir app && touch app/__init__.py README.md; \
    python3 -m venv /opt/venv; \
    /opt/venv/bin/pip install -e '.[postgres]'; \
    rm -rf app README.md
# The service finds migrations/ and ontology/ beside app/, so it runs from this source tree
# (installed editable above).
# One layer: .dockerignore lets in only app/, migrations/, ontology/ and three files.
COPY . ./
# Bytecode now: at run time the tree belongs to root and the service may not write it, so every
# start (and every SPARQL worker) would compile the app again.
RUN python3 -m compileall -q app migrations
# The world land mask's runs (app/land.py), computed here once instead of when the demo is first
# synthesised on a new volume (it unpacks the mask package's 930 MB to do so). Plans do not use
# them: agents are placed on the data set's own water (app/water.py).
ENV XDG_CACHE_HOME=/opt/waitr/cache
RUN /opt/venv/bin/python -c "from app import land; land.is_land(0.0, 0.0)" \
    && test -s /opt/waitr/cache/waitr/land-runs-*.npz

# Fetches the Oxigraph server, a single binary.
FROM ${BASE_IMAGE} AS oxigraph-builder
ARG OXIGRAPH_VERSION
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN --mount=type=secret,id=pipca \
    set -eu; \
    if [ -s /run/secrets/pipca ]; then export PIP_CERT=/run/secrets/pipca; fi; \
    python3 -m venv /opt/oxigraph; \
    /opt/oxigraph/bin/pip install --no-compile "oxigraph==${OXIGRAPH_VERSION}"

# The shared store of compose.yaml: `oxigraph serve` over the volume /data.
FROM ${BASE_IMAGE} AS oxigraph
RUN useradd --system --uid 10001 --user-group --home-dir /data --no-create-home oxigraph \
    && mkdir /data && chown oxigraph:oxigraph /data
COPY --from=oxigraph-builder /opt/oxigraph/bin/oxigraph /usr/local/bin/oxigraph
USER 10001:10001
VOLUME /data
EXPOSE 7878
HEALTHCHECK --interval=10s --timeout=5s --start-period=10s --retries=3 \
    CMD ["python3", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:7878/query?query=ASK%7B%7D', timeout=4).status != 200)"]
ENTRYPOINT ["oxigraph"]
# --timeout-s: a remote store stops a query only by its own timeout (README "A remote store").
CMD ["serve", "--location", "/data", "--bind", "0.0.0.0:7878", "--timeout-s", "60"]

# The API: `waitr serve` with the store and the database on the volume /data.
FROM ${BASE_IMAGE} AS api
ENV PATH=/opt/venv/bin:$PATH \
    XDG_CACHE_HOME=/opt/waitr/cache \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    WAITR_STORE_URL=oxigraph:/data/kg \
    WAITR_DATABASE_URL=sqlite:////data/waitr.db \
    WAITR_DEMO_DIR=/data/demo \
    WAITR_INGEST_UPLOAD_DIR=/data/uploads \
    WAITR_PORT=8000
# The folders exist in the image so that a fresh volume on them belongs to the service's user.
RUN useradd --system --uid 10001 --user-group --home-dir /data --no-create-home waitr \
    && mkdir -p /data/uploads /data/demo && chown -R waitr:waitr /data
COPY --from=builder /opt/venv /opt/venv
COPY --from=builder /opt/waitr /opt/waitr
USER 10001:10001
WORKDIR /data
VOLUME /data
EXPOSE 8000
# No curl in the image: the probe is Python's urllib, on the port the service listens on.
HEALTHCHECK --interval=10s --timeout=5s --start-period=180s --retries=3 \
    CMD ["python3", "-c", "import os, sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:%s/readyz' % os.environ.get('WAITR_PORT', '8000'), timeout=4).status != 200)"]
# Listens on all interfaces, so it refuses to start until an API key exists (`waitr keys
# create`), unless told `--insecure`.
CMD ["waitr", "serve", "--host", "0.0.0.0"]
