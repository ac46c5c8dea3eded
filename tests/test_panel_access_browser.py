"""The GCS panel behind its token gate in a real browser (headless Chromium through Playwright): the
address with the token shows the panel, whose websocket then carries the cookie the gate set (viser's
page connects without the query); a fresh browser without the token sees the refusal page alone."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from ground.gcs.panel import GcsPanel
from tests.gcs_browser import chromium, skip_without_chromium
from tests.panel_rig import serving_panel

pytestmark = [pytest.mark.browser]

skip_without_chromium()

TOKEN = "3c" * 32


@pytest.fixture(scope="module")
def panel() -> Iterator[GcsPanel]:
    with serving_panel(TOKEN) as served:
        yield served


def test_the_browser_with_the_token_gets_the_panel_and_without_it_the_refusal(panel: GcsPanel) -> None:
    assert panel.gate is not None
    with chromium() as context:
        page = context.new_page()
        page.goto(f"{panel.address}/?token={TOKEN}")
        # The status comes over the websocket: the gate let it through on the cookie.
        page.get_by_text("waiting for the ground station").first.wait_for()
        assert panel.gate.counts.websockets >= 1
        page.reload()  # the cookie alone, without the query
        page.get_by_text("waiting for the ground station").first.wait_for()
    refused_before = panel.gate.counts.refused
    with chromium() as context:
        page = context.new_page()
        page.goto(panel.address)
        page.get_by_text("Access token required").wait_for()
        assert page.get_by_text("waiting for the ground station").count() == 0
    assert panel.gate.counts.refused > refused_before
