#!/usr/bin/env bash
# Makes this machine able to run ofnav's docker compose setup with no image registry and no package
# index reachable from inside builds:
#   1. Debian's docker.io, docker-compose and debootstrap (apt), when missing;
#   2. a Docker daemon, started without iptables or the default bridge (compose networks still work),
#      when none answers; its pid file is $OFNAV_DOCKER_STATE/dockerd.pid (default /var/tmp/ofnav-docker)
#      and scripts/docker/teardown.sh stops it (and only it);
#   3. a local base image, ofnav-base:bookworm, made with debootstrap (Debian bookworm: Python 3.11);
#   4. the wheels of ofnav's dependencies, built on the host into build/wheels/deps at the versions
#      installed in .venv (the versions the tests run), which the Dockerfile installs with --no-index;
#   5. the image, ofnav:latest (scripts/docker/build.sh: ofnav's own wheel on top of the dependencies'
#      layer, which later builds reuse).
# Idempotent: each step is skipped when already done.
set -euo pipefail
cd "$(dirname "$0")/../.."
STATE=${OFNAV_DOCKER_STATE:-/var/tmp/ofnav-docker}
SUDO=$([ "$(id -u)" = 0 ] && echo "" || echo sudo)
$SUDO mkdir -p "$STATE"
started=$(date +%s)

have_compose() { command -v docker-compose >/dev/null || docker compose version >/dev/null 2>&1; }

if ! command -v dockerd >/dev/null || ! have_compose || ! command -v debootstrap >/dev/null; then
  echo "installing docker.io, docker-compose and debootstrap (apt)"
  $SUDO apt-get update -q
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q docker.io docker-compose debootstrap
fi

if ! docker info >/dev/null 2>&1; then
  if [ -S /var/run/docker.sock ] && $SUDO docker info >/dev/null 2>&1; then
    echo "a Docker daemon runs but $(id -un) may not use it: run as root or join the docker group" >&2
    exit 1
  fi
  echo "starting dockerd (log: $STATE/dockerd.log)"
  $SUDO sh -c "nohup dockerd --iptables=false --ip6tables=false --bridge=none --pidfile '$STATE/dockerd.pid' \
    > '$STATE/dockerd.log' 2>&1 &"
  for _ in $(seq 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
  docker info >/dev/null 2>&1 || {
    tail -n 20 "$STATE/dockerd.log" >&2
    echo "dockerd did not start; see $STATE/dockerd.log" >&2
    exit 1
  }
fi

if ! docker image inspect ofnav-base:bookworm >/dev/null 2>&1; then
  mirror=$(sed -n 's/^URIs: *//p' /etc/apt/sources.list.d/debian.sources 2>/dev/null | head -n 1)
  mirror=${mirror:-http://deb.debian.org/debian}
  echo "building ofnav-base:bookworm with debootstrap from $mirror"
  $SUDO rm -rf "$STATE/rootfs"
  $SUDO debootstrap --variant=minbase --include=python3,python3-venv,python3-pip bookworm "$STATE/rootfs" "$mirror" \
    > "$STATE/debootstrap.log" 2>&1 || { tail -n 20 "$STATE/debootstrap.log" >&2; exit 1; }
  $SUDO tar -C "$STATE/rootfs" -c . | docker import - ofnav-base:bookworm
  $SUDO rm -rf "$STATE/rootfs"
fi

scripts/bootstrap.sh
deps=build/wheels/deps
stamp=build/wheels/deps.built  # outside $deps: the image's layer depends on the wheels alone
if [ -f "$stamp" ] && [ "$stamp" -nt pyproject.toml ] && [ "$stamp" -nt .venv/.installed ]; then
  echo "dependency wheels up to date in $deps"
else
  echo "building the dependency wheels into $deps"
  rm -rf "$deps" "$stamp" build/lib build/bdist.*
  mkdir -p "$deps"
  .venv/bin/python -m pip freeze --exclude-editable > build/wheels/constraints.txt
  .venv/bin/python -m pip wheel -q --wheel-dir "$deps" --constraint build/wheels/constraints.txt . \
    > build/wheels/deps.log 2>&1 || { tail -n 20 build/wheels/deps.log >&2; exit 1; }
  rm -f "$deps"/ofnav-*.whl  # ofnav's own wheel is build.sh's, made fresh for each image
  touch "$stamp"
fi
scripts/docker/build.sh
echo "docker ready in $(( $(date +%s) - started )) s: base image ofnav-base:bookworm," \
  "$(ls "$deps"/*.whl | wc -l) dependency wheels in $deps, image ${OFNAV_IMAGE:-ofnav:latest}"
