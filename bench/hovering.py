"""The real-time system brought up to a hover, for the benches that measure it there."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from ofnav.launch import Controls, Launcher
from protocol.runtime.operator_requests import Arm, Takeoff


def wait_until(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``condition`` every 20 ms; SystemExit naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise SystemExit(f"bench: {what} did not happen within {timeout_s:.0f} s")
        time.sleep(0.02)


def bring_up_and_hover(
    launcher: Launcher, controls: Controls, links: Sequence[tuple[str, str]], height_m: float = 1.5
) -> int:
    """Start the processes, wait for ``links`` (process, link) and a flyable estimate, arm and take
    off to ``height_m``; returns the monotonic time [ns] of the arming, once hovering."""
    launcher.start()
    launcher.wait_ready(90.0)
    launcher.wait_links(list(links), 30.0)
    wait_until(
        lambda: (launcher.children["onboard"].last("status") or {}).get("height_m") is not None,
        60.0,
        "a flyable estimate at the onboard",
    )
    start = time.monotonic_ns()
    controls.command(Arm())
    launcher.wait_for("onboard", "mode", lambda e: e["mode"] == "IDLE", 15.0, start)
    controls.command(Takeoff(height_m))
    launcher.wait_for("onboard", "mode", lambda e: e["mode"] == "HOVER", 40.0, start)
    return start
