"""Headless Chromium for the GCS browser tests: the recipe that works on this machine.

Chromium comes from Debian (``apt-get install chromium``; ``.ci/run`` installs it when missing):
Playwright's own browser download is not used. Each browser gets a fresh profile folder.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import pytest

if TYPE_CHECKING:
    from playwright.sync_api import BrowserContext, Locator, Page

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
#: Generous: a loaded 2-core machine renders the panel in software.
UI_TIMEOUT_MS = 30_000


def skip_without_chromium() -> None:
    """Skip the calling test module when Chromium or Playwright is missing (on CI: an error)."""
    if chromium_available():
        return
    if os.environ.get("CI"):
        raise RuntimeError(
            "the GCS browser tests need /usr/bin/chromium and playwright (.ci/run installs them)"
        )
    pytest.skip("no /usr/bin/chromium or no playwright: apt-get install chromium", allow_module_level=True)


def chromium_available() -> bool:
    if not CHROMIUM.exists():
        return False
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return False
    return True


def free_tcp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@contextmanager
def chromium(profile_prefix: str = "ofnav-chromium-") -> Iterator[BrowserContext]:
    """A headless Chromium (a Playwright ``BrowserContext``) with a fresh profile, a temporary folder
    whose name starts with ``profile_prefix`` (its processes' command lines name it)."""
    from playwright.sync_api import sync_playwright

    profile = Path(tempfile.mkdtemp(prefix=profile_prefix))
    try:
        with sync_playwright() as p:
            context = p.chromium.launch_persistent_context(
                str(profile),
                executable_path=str(CHROMIUM),
                args=CHROMIUM_ARGS,
                headless=True,
                viewport={"width": 1600, "height": 1000},
            )
            context.set_default_timeout(UI_TIMEOUT_MS)
            try:
                yield context
            finally:
                context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def mode_heading(page: Page, mode: str) -> Locator:
    """The status's heading when it shows ``mode`` (with or without a note after it)."""
    return page.get_by_role("heading", name=re.compile(rf"^{re.escape(mode)}\b"))


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.25) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s:.0f} s: {what}")
        time.sleep(poll_s)


def decode_png(data: bytes) -> np.ndarray:
    """An element screenshot as RGB (H, W, 3) uint8."""
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert bgr is not None, "the screenshot is not an image"
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def colour_mask(image: np.ndarray, rgb: tuple[int, int, int], tolerance: int = 70) -> np.ndarray:
    """Pixels within ``tolerance`` of ``rgb`` in every channel, and saturated (not grey)."""
    close = np.all(np.abs(image.astype(int) - np.array(rgb)) < tolerance, axis=-1)
    saturated = (image.max(axis=-1).astype(int) - image.min(axis=-1).astype(int)) > 60
    return close & saturated


#: The camera view's colours (ground.gcs.overlay), as a JPEG in the browser shows them.
GREEN, RED = (40, 220, 40), (255, 40, 40)


def camera_markers(page: Page) -> tuple[np.ndarray, int, int, int]:
    """The camera view as the browser shows it, and how many regions have a valid marker (green),
    an invalid one (red), and green pixels beyond their dot (an arrow)."""
    label = page.get_by_text("camera (320x240, shown x2)")
    image = decode_png(label.locator("xpath=following::img[1]").screenshot())
    h, w = image.shape[:2]
    green, red = colour_mask(image, GREEN), colour_mask(image, RED)
    valid = invalid = arrows = 0
    for fx in (1 / 6, 1 / 2, 5 / 6):  # the 9 region centres, as fractions of the image
        for fy in (1 / 6, 1 / 2, 5 / 6):
            u, v = round(fx * w), round(fy * h)
            r = max(4, round(0.03 * w))
            near_g = green[v - r : v + r, u - r : u + r].sum()
            near_r = red[v - r : v + r, u - r : u + r].sum()
            valid += near_g > 3
            invalid += near_r > 3
            ring = green[v - 4 * r : v + 4 * r, u - 4 * r : u + 4 * r].sum() - near_g
            arrows += ring > 3
    return image, valid, invalid, arrows
