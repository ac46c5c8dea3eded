"""Network namespaces for the tests' own hosts (root and iproute2): the one command both need."""

from __future__ import annotations

import subprocess


def ip(*args: str) -> None:
    """Run ``ip ARGS``; RuntimeError with its message when it fails."""
    result = subprocess.run(["ip", *args], capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {result.stderr.strip() or result.returncode}")
