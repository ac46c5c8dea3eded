#!/usr/bin/env bash
# Builds the ofnav image from this checkout: ofnav's wheel into build/wheels/ofnav, then the Dockerfile
# on it and on the dependency wheels that scripts/docker/setup.sh made (build/wheels/deps). The
# dependencies are a layer of their own, so that a rebuild after a code change takes seconds.
#
# The image is $OFNAV_IMAGE (default ofnav:latest), the one docker-compose.yml runs; its base is
# $OFNAV_BASE_IMAGE, else the local ofnav-base:bookworm when there is one, else python:3.11-slim.
# The Python that builds the wheel: $PYTHON, else .venv/bin/python.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PYTHON:-.venv/bin/python}
export OFNAV_IMAGE=${OFNAV_IMAGE:-ofnav:latest}
if ! ls build/wheels/deps/*.whl >/dev/null 2>&1; then
  echo "no dependency wheels in build/wheels/deps: run scripts/docker/setup.sh first" >&2
  exit 1
fi
if [ -z "${OFNAV_BASE_IMAGE:-}" ]; then
  OFNAV_BASE_IMAGE=python:3.11-slim
  docker image inspect ofnav-base:bookworm >/dev/null 2>&1 && OFNAV_BASE_IMAGE=ofnav-base:bookworm
fi
export OFNAV_BASE_IMAGE
if command -v docker-compose >/dev/null; then COMPOSE=(docker-compose); else COMPOSE=(docker compose); fi

# setuptools keeps what it built in build/lib: a module deleted since would go into the wheel.
rm -rf build/lib build/bdist.* build/wheels/ofnav
"$PY" -m pip wheel -q --no-deps --wheel-dir build/wheels/ofnav . > build/wheels/ofnav.log 2>&1 \
  || { tail -n 20 build/wheels/ofnav.log >&2; exit 1; }
# One service builds the image the four of them run.
"${COMPOSE[@]}" build -q sim
# The image this build replaced, now untagged, and nothing else.
docker image prune -f --filter label=org.ofnav.image >/dev/null
echo "built $OFNAV_IMAGE on $OFNAV_BASE_IMAGE"
