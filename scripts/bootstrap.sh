#!/usr/bin/env bash
# Creates .venv with ofnav and its test tools installed, on a machine with only python3 (and apt).
# Idempotent: reinstalls only when pyproject.toml changed since the last install.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
stamp=.venv/.installed

if [ -f "$stamp" ] && [ "$stamp" -nt pyproject.toml ] && [ -x .venv/bin/python ]; then
  exit 0
fi

if ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "ofnav needs Python >= 3.11; $PY is $("$PY" --version 2>&1)" >&2
  exit 1
fi

if [ ! -x .venv/bin/python ]; then
  if ! "$PY" -m venv .venv 2>/dev/null; then
    # Debian and Ubuntu ship venv separately.
    echo "python3 -m venv failed; installing python3-venv with apt" >&2
    rm -rf .venv
    SUDO=$([ "$(id -u)" = 0 ] && echo "" || echo sudo)
    $SUDO apt-get update -q
    $SUDO apt-get install -y -q python3-venv
    "$PY" -m venv .venv
  fi
fi

.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[test]'
# MAVProxy, a stock ground station the tests drive, without the GUI and map dependencies it declares.
.venv/bin/python -m pip install -q --no-deps "MAVProxy==1.8.75"
# So that pymavlink's own tools (mavlogdump.py --dialect ofnav) decode ofnav's messages.
.venv/bin/python -m protocol.mavlink.install
touch "$stamp"
