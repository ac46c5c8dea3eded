"""A GCS panel for tests of its serving (no flight): a ground node on an in-memory radio, its feed, the
panel on a free port of 127.0.0.1, with or without the access token."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from ground.gcs.feed import PanelFeed
from ground.gcs.panel import GcsPanel, PanelConfig
from ground.node import GroundConfig, GroundNode
from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.topics import Link, Topics
from tests.gcs_browser import free_tcp_port


@contextmanager
def serving_panel(token: str | None) -> Iterator[GcsPanel]:
    """The panel, started; stopped on the way out."""
    clock = SimClock()
    node = GroundNode(
        GroundConfig(signing_key=bytes(range(32))), {Link.RADIO: InMemoryBus(clock)}, clock, Topics("1")
    )
    panel = GcsPanel(
        PanelConfig(port=free_tcp_port(), token=token), PanelFeed(node, lambda f: None), node.config.camera
    )
    panel.start()
    try:
        yield panel
    finally:
        panel.stop()
