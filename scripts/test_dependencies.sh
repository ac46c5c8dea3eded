#!/usr/bin/env bash
# What the tests need beyond .venv, installed when missing (`make test` runs this first):
# - Debian's Chromium, which the GCS browser tests drive through Playwright (Playwright's own browser
#   download is not used: /usr/bin/chromium is).
# Docker is made to work by the compose tests themselves (scripts/docker/setup.sh) when it does not.
set -euo pipefail
SUDO=$([ "$(id -u)" = 0 ] && echo "" || echo sudo)
if [ ! -x /usr/bin/chromium ]; then
  echo "the GCS browser tests need /usr/bin/chromium: installing Debian's chromium with apt" >&2
  $SUDO apt-get update -q
  $SUDO apt-get install -y -q chromium
fi
