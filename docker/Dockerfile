# boxgrasp service, CPU only. Build from the repository root:
#   docker build -f docker/Dockerfile -t boxgrasp .
#   docker run -p 8000:8000 boxgrasp
# or, with no container registry at all (a base made from Debian's packages, podman):
#   docker/build-offline.sh
#
# BASE is any Debian-like image with python3 (3.11+), python3-venv, ca-certificates and
# useradd; both stages use the same one. Pin it by digest where you build
# (BASE=python:3.11-slim-bookworm@sha256:...). The default below is a tag only: no registry
# can be reached from where this file was written, so its digest could not be looked up, and
# a made-up one would be worse than none. docker/build-offline.sh passes a digest-pinned
# local base (localhost/boxgrasp-base@sha256:...) made with mmdebstrap.
ARG BASE=python:3.11-slim-bookworm

# Build: a virtual environment with the locked dependencies, then the project itself.
FROM ${BASE} AS build
# PIP_CERT: the system bundle; docker/build-offline.sh mounts the host's over it for the build
# (a TLS-inspecting proxy's CA), and nothing of it reaches the image.
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_INPUT=1 \
    PIP_CERT=/etc/ssl/certs/ca-certificates.crt
RUN python3 -m venv /opt/venv
# docker/requirements.lock: the service's dependencies (pyproject's [project] dependencies,
# not the extras: no torch, the shipped network runs in numpy) and the build backend
# (build-system.requires), every file hashed, wheels only (the base has no compiler).
COPY docker/requirements.lock /tmp/requirements.lock
RUN /opt/venv/bin/pip install --require-hashes --no-deps --only-binary :all: \
      -r /tmp/requirements.lock
WORKDIR /src
COPY pyproject.toml README.md ./
COPY boxgrasp ./boxgrasp
COPY service ./service
COPY clients ./clients
# --no-build-isolation: build with the locked, hashed setuptools instead of fetching one; the
# build backend is then removed (the service does not use it), and pip check proves the lock
# complete.
RUN /opt/venv/bin/pip install --no-deps --no-build-isolation . \
 && /opt/venv/bin/pip uninstall --yes setuptools wheel \
 && /opt/venv/bin/pip check \
 && /opt/venv/bin/python -c "import service.app, boxgrasp.plan"
# The planner's compiled loops (boxgrasp.compiled), compiled once here: the service loads
# them from this cache in milliseconds instead of compiling them for seconds at each start.
ENV NUMBA_CACHE_DIR=/opt/numba-cache
RUN /opt/venv/bin/python -c "import service.decoders; from boxgrasp.compiled import warm; warm()"

# Run: the same base, the virtual environment, an unprivileged user.
FROM ${BASE}
ENV PATH=/opt/venv/bin:$PATH PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    NUMBA_CACHE_DIR=/opt/numba-cache \
    BOXGRASP_HOST=0.0.0.0 BOXGRASP_PORT=8000
RUN groupadd --gid 10001 boxgrasp \
 && useradd --uid 10001 --gid 10001 --create-home --shell /usr/sbin/nologin boxgrasp
COPY --from=build /opt/venv /opt/venv
# Writable by the service's user: numba writes a loop again where the cache is stale.
COPY --from=build --chown=10001:10001 /opt/numba-cache /opt/numba-cache
USER 10001:10001
WORKDIR /home/boxgrasp
EXPOSE 8000 7447
# The port the service was configured with (BOXGRASP_PORT, read when the check runs).
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
  CMD python -c "import os, sys, urllib.request; port = os.environ.get('BOXGRASP_PORT', '8000'); sys.exit(urllib.request.urlopen(f'http://127.0.0.1:{port}/readyz', timeout=2).status != 200)"
CMD ["boxgrasp", "serve"]
