# Handover Lab rating server (docs/deployment.md). Two stages: the build stage installs the
# locked dependencies (requirements/app.txt, hashes checked), then the project's own wheel, into
# a virtual environment; the image copies only that environment, owned by root, and runs it
# as a user without privileges. The database (SQLite by default) and the trial files live on
# the /data volume.
#
# Offline builds: with wheels in wheelhouse/ (`make wheelhouse`), pip reads only those and
# never the package index; with wheelhouse/ empty, pip downloads the same locked files.
ARG BASE=python:3.11-slim

FROM ${BASE} AS build
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 PYTHONDONTWRITEBYTECODE=1
WORKDIR /build
# Two layers: under podman's vfs storage (CI) every layer is a whole copy of the filesystem,
# so the context comes in at once (.dockerignore keeps it to what the build reads).
COPY . /build/
RUN if ls wheelhouse/*.whl > /dev/null 2>&1; then \
        export PIP_NO_INDEX=1 PIP_FIND_LINKS=/build/wheelhouse; \
    fi \
    && python3 -m venv /opt/build-tools \
    && /opt/build-tools/bin/pip install --quiet --require-hashes -r requirements/build.txt \
    && python3 -m venv /opt/handover \
    && /opt/handover/bin/pip install --quiet --require-hashes -r requirements/app.txt \
    && /opt/build-tools/bin/pip wheel --quiet --no-deps --no-build-isolation --no-index \
        --wheel-dir dist . \
    && /opt/handover/bin/pip install --quiet --no-deps --no-index dist/handover_lab-*.whl

FROM ${BASE}
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    PATH=/opt/handover/bin:$PATH \
    HANDOVER_DATABASE_URL=sqlite:////data/handover.db \
    HANDOVER_DATA_DIR=/data/trials \
    HANDOVER_HOST=0.0.0.0 HANDOVER_PORT=8000 \
    HANDOVER_DEMO=false
RUN useradd --system --uid 10001 --create-home --shell /usr/sbin/nologin handover \
    && mkdir /data && chown handover /data
COPY --from=build /opt/handover /opt/handover
USER handover
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s \
    CMD ["python3", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:' + os.environ['HANDOVER_PORT'] + '/api/health', timeout=4)"]
# `handover serve` applies the migrations, then runs uvicorn (one process; it owns the trial
# pool). HANDOVER_DEMO=true (or `handover serve --demo`) adds a demo session to an empty
# database.
CMD ["handover", "serve"]
