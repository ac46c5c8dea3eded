#!/usr/bin/env bash
# Stops the Docker daemon that scripts/docker/setup.sh started, and only that one: the pid in
# $OFNAV_DOCKER_STATE/dockerd.pid (default /var/tmp/ofnav-docker), if it is still a dockerd. A daemon
# that was running before setup.sh (no pid file of ours) is left alone.
set -euo pipefail
STATE=${OFNAV_DOCKER_STATE:-/var/tmp/ofnav-docker}
SUDO=$([ "$(id -u)" = 0 ] && echo "" || echo sudo)
pidfile=$STATE/dockerd.pid
if [ ! -f "$pidfile" ]; then
  echo "teardown: no dockerd started by setup.sh ($pidfile absent): nothing to stop"
  exit 0
fi
pid=$(cat "$pidfile")
if [ "$(cat "/proc/$pid/comm" 2>/dev/null)" != dockerd ]; then
  echo "teardown: $pidfile names pid $pid, which is not a running dockerd: removing the stale file"
  $SUDO rm -f "$pidfile"
  exit 0
fi
$SUDO kill "$pid"
for _ in $(seq 30); do kill -0 "$pid" 2>/dev/null || break; sleep 1; done
if kill -0 "$pid" 2>/dev/null; then
  echo "teardown: dockerd $pid still running 30 s after SIGTERM" >&2
  exit 1
fi
$SUDO rm -f "$pidfile"
echo "teardown: stopped dockerd $pid"
