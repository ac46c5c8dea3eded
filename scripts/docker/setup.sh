#!/usr/bin/env bash
# Makes this machine able to run ofnav's docker compose setup with no image registry and no package
# index reachable from inside builds:
#   1. Debian's docker.io, docker-compose and debootstrap (apt), when missing;
#   2. a Docker daemon, started without iptables or the default bridge (compose networks still work),
#      when none answers; its pid file is $OFNAV_DOCKER_STATE/dockerd.pid (default /var/tmp/ofnav-docker)
#      and scripts/docker/teardown.sh stops it (and only it);
#   3. a local base image, ofnav-base:bookworm, made with debootstrap (Debian bookworm: Python 3.11);
#   4. the wheels of ofnav's dependencies, built on the host at the versions installed in the Python
#      environment of $PYTHON (default .venv/bin/python: the versions the tests run), kept in
#      $OFNAV_DOCKER_STATE/wheels (outside the checkout, so a fresh clone reuses them) and copied into
#      build/wheels/deps, which the Dockerfile installs with --no-index;
#   5. the image, ofnav:latest (scripts/docker/build.sh: ofnav's own wheel on top of the dependencies'
#      layer, which later builds reuse).
# Idempotent: each step is skipped when already done.
set -euo pipefail
cd "$(dirname "$0")/../.."
STATE=${OFNAV_DOCKER_STATE:-/var/tmp/ofnav-docker}
SUDO=$([ "$(id -u)" = 0 ] && echo "" || echo sudo)
$SUDO mkdir -p "$STATE/wheels"
# The wheels' cache is the user's (the rest of $STATE is the daemon's and debootstrap's, as root).
[ -w "$STATE/wheels" ] || $SUDO chown "$(id -u):$(id -g)" "$STATE/wheels"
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
  # In a session of its own: the daemon outlives the shell, terminal or CI job that ran this script
  # (signals to their process group do not reach it); teardown.sh stops it by its pid.
  $SUDO setsid sh -c "exec dockerd --iptables=false --ip6tables=false --bridge=none --pidfile '$STATE/dockerd.pid' \
    < /dev/null > '$STATE/dockerd.log' 2>&1" &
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

# The Python whose environment the wheels follow: $PYTHON, else .venv/bin/python (made if missing).
if [ -n "${PYTHON:-}" ]; then PY=$PYTHON; else scripts/bootstrap.sh; PY=.venv/bin/python; fi
export PYTHON=$PY
deps=build/wheels/deps
stamp=build/wheels/deps.built  # outside $deps: the image's layer depends on the wheels alone
mkdir -p build/wheels
# The wheels are kept outside the checkout, in $STATE/wheels/<key>, so that a fresh clone (CI) finds
# them: the key is what decides them, the Python version, ofnav's dependencies and the versions
# installed in the environment.
"$PY" -m pip freeze --exclude-editable > build/wheels/constraints.txt
key=$( {
  "$PY" -c 'import sys, tomllib; print(sys.implementation.cache_tag, sys.platform);
print(tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"])'
  cat build/wheels/constraints.txt
} | sha256sum | cut -c1-16)
cache=$STATE/wheels/$key
if [ -f "$cache/.complete" ]; then
  echo "dependency wheels from the cache $cache"
else
  echo "building the dependency wheels into $cache"
  rm -rf "$cache" build/lib build/bdist.*
  mkdir -p "$cache"
  "$PY" -m pip wheel -q --wheel-dir "$cache" --constraint build/wheels/constraints.txt . \
    > build/wheels/deps.log 2>&1 || { tail -n 20 build/wheels/deps.log >&2; rm -rf "$cache"; exit 1; }
  rm -f "$cache"/ofnav-*.whl  # ofnav's own wheel is build.sh's, made fresh for each image
  touch "$cache/.complete"
  # The wheels of other keys go, but for the newest three.
  ls -1dt "$STATE"/wheels/*/ | tail -n +4 | xargs -r rm -rf
fi
rm -rf "$deps"
mkdir -p "$deps"
# Hard links where the cache and the checkout share a file system; the image's layer sees the same bytes.
cp -l "$cache"/*.whl "$deps"/ 2>/dev/null || cp "$cache"/*.whl "$deps"/
touch "$stamp"
scripts/docker/build.sh
echo "docker ready in $(( $(date +%s) - started )) s: base image ofnav-base:bookworm," \
  "$(ls "$deps"/*.whl | wc -l) dependency wheels in $deps, image ${OFNAV_IMAGE:-ofnav:latest}"
