#!/usr/bin/env bash
# podman with the flags a sandboxed root without CAP_SYS_RESOURCE on a hybrid cgroup host needs
# (CI's machines): the one place docker/build-offline.sh and tests/test_image.py take them from.
#   docker/podman.sh COMMAND [ARGS...]      e.g. docker/podman.sh run --rm -it boxgrasp:test
#
# PODMAN_FLAGS (global flags; default: --runtime runc where runc is installed): crun 1.8
#   refuses this host's hybrid cgroup layout ("cgroups in hybrid mode not supported, drop all
#   controllers from cgroupv2"); runc runs on it. Add e.g. --storage-driver vfs where overlay
#   is not available.
# PODMAN_ULIMITS (for run, create and build; default nofile and nproc 4096): podman asks the
#   runtime for RLIMIT_NOFILE 1048576 and a large RLIMIT_NPROC, above this host's hard limits,
#   and raising them needs CAP_SYS_RESOURCE ("setrlimit `RLIMIT_NOFILE`: Operation not
#   permitted"); limits under the host's are granted.
set -euo pipefail

if [[ -v PODMAN_FLAGS ]]; then
  read -r -a global <<< "$PODMAN_FLAGS"
elif command -v runc >/dev/null 2>&1; then
  global=(--runtime runc)
else
  global=()
fi
read -r -a ulimits <<< "${PODMAN_ULIMITS---ulimit nofile=4096:4096 --ulimit nproc=4096:4096}"

command=${1:?usage: docker/podman.sh COMMAND [ARGS...]}
shift
case $command in
  run | create | build) exec podman "${global[@]}" "$command" "${ulimits[@]}" "$@" ;;
  *) exec podman "${global[@]}" "$command" "$@" ;;
esac
