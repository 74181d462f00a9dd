#!/usr/bin/env bash
# Build docker/Dockerfile with no container registry: a base image made from Debian's packages
# with mmdebstrap (python3, python3-venv, ca-certificates, passwd), imported into podman and
# passed by digest, then `podman build`. The Python dependencies still come from pip's index
# (docker/requirements.lock, hashed); no registry is ever asked for an image (--pull=never).
#
#   docker/build-offline.sh                 # -> boxgrasp:test
#   IMAGE=boxgrasp:1 SUITE=bookworm docker/build-offline.sh
#
# Environment: IMAGE (tag to build, boxgrasp:test), SUITE (Debian suite of the base, bookworm;
# its python3 must be 3.11, the lock's), BASE_REPO (localhost/boxgrasp-base; the base is tagged
# BASE_REPO:SUITE and reused when it exists, REBUILD_BASE=1 makes it again), MIRROR (optional
# mmdebstrap mirror argument(s), e.g. a sources file; default: mmdebstrap's own choice),
# CA_BUNDLE (host CA bundle mounted for pip during the build, /etc/ssl/certs/ca-certificates.crt;
# empty: none), PODMAN_FLAGS / PODMAN_ULIMITS (see docker/podman.sh).
# Needs root (mmdebstrap's root mode, podman's rootful storage) and: podman, runc, mmdebstrap.
set -euo pipefail

cd "$(dirname "$0")/.."
IMAGE=${IMAGE:-boxgrasp:test}
SUITE=${SUITE:-bookworm}
BASE_REPO=${BASE_REPO:-localhost/boxgrasp-base}
BASE_TAG=$BASE_REPO:$SUITE
CA_BUNDLE=${CA_BUNDLE-/etc/ssl/certs/ca-certificates.crt}
PODMAN=(bash docker/podman.sh)

need() {
  if ! command -v "$1" >/dev/null 2>&1; then
    echo "build-offline: $1 not found; install it, e.g. apt-get install -y $2" >&2
    exit 2
  fi
}
need podman "podman runc"

log() { echo "build-offline: $*" >&2; }

if [[ ${REBUILD_BASE:-0} == 1 ]] || ! "${PODMAN[@]}" image exists "$BASE_TAG"; then
  need mmdebstrap mmdebstrap
  work=$(mktemp -d)
  trap 'rm -rf "$work"' EXIT
  read -r -a mirror <<< "${MIRROR:-}"
  log "making $BASE_TAG with mmdebstrap ($SUITE, minbase)"
  start=$SECONDS
  mmdebstrap --quiet --variant=minbase \
    --include=python3,python3-venv,ca-certificates,passwd \
    "$SUITE" "$work/base.tar" "${mirror[@]}"
  "${PODMAN[@]}" import --quiet --change 'CMD ["/bin/bash"]' "$work/base.tar" "$BASE_TAG" \
    >/dev/null
  rm -rf "$work"
  trap - EXIT
  log "base made in $((SECONDS - start)) s"
fi

# A reference FROM accepts and that names exactly this base: repository@manifest digest.
digest=$("${PODMAN[@]}" image inspect --format '{{.Digest}}' "$BASE_TAG")
if [[ $digest != sha256:* ]]; then
  log "no digest for $BASE_TAG: '$digest'"
  exit 1
fi
base=$BASE_REPO@$digest
log "base $base"

build=(build --format docker --pull=never --build-arg "BASE=$base" -f docker/Dockerfile
       -t "$IMAGE")
if [[ -n $CA_BUNDLE && -f $CA_BUNDLE ]]; then
  # pip in the build stage trusts what the host trusts (PIP_CERT points here); a mount, so
  # nothing of it is in a layer.
  build+=(--volume "$CA_BUNDLE:/etc/ssl/certs/ca-certificates.crt:ro")
fi
start=$SECONDS
"${PODMAN[@]}" "${build[@]}" .
log "built $IMAGE in $((SECONDS - start)) s"
