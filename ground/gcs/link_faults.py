"""The panel's link faults: cut, restore, loss and added latency of the radio, through the link
emulator's control link (:mod:`sim.linkemu`; a simulation tool, absent with a real radio).

Requests go over their own Zenoh session (``links.linkemu_control``), never the radio, from the
panel's threads; the emulator's status is read once a second so that every tab shows the state the
emulator is really in.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from dataclasses import replace

from ground.gcs.status import LinkEmulatorView
from protocol.runtime.config import ZenohSection
from protocol.runtime.control import ControlClient, ControlError, linkemu_control_key
from protocol.runtime.link_requests import LinkDirection, LinkOp, LinkRequest, LinkStatus
from protocol.topics import Topics

#: The emulator's status is asked for this often [s].
POLL_PERIOD_S = 1.0
#: A request that gets no answer in this long fails [s].
REQUEST_TIMEOUT_S = 2.0
#: The panel's choices of direction (both: None).
DIRECTIONS = ("uplink", "downlink", "both")


class LinkFaults:
    """The link emulator, as the panel drives it.

    Args:
        endpoint: the emulator's control endpoint.
        topics: the vehicle's topics.
        zenoh: session settings.
        clock_us: the ground's clock (thread-safe), to time the uplink's silence from the cut.
        token: the access token sent with each request (None: none; :mod:`protocol.runtime.token`).
    """

    def __init__(
        self,
        endpoint: str,
        topics: Topics,
        zenoh: ZenohSection,
        clock_us: Callable[[], int],
        token: str | None = None,
    ) -> None:
        self._endpoint = endpoint
        self._token = token
        self._key = linkemu_control_key(topics)
        self._zenoh = zenoh
        self._clock_us = clock_us
        self._client: ControlClient | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        #: The latest view (replaced whole: readers on other threads see one or the other).
        self.view = LinkEmulatorView()
        self._thread = threading.Thread(target=self._poll, name="gcs-linkemu", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=REQUEST_TIMEOUT_S + 1.0)
        with self._lock:
            if self._client is not None:
                with contextlib.suppress(Exception):
                    self._client.close()
                self._client = None

    def request(self, request: LinkRequest) -> None:
        """One request; the view takes the emulator's answer, or the error."""
        with self._lock:
            op = request.op.value
            try:
                if self._client is None:
                    self._client = ControlClient(self._endpoint, self._zenoh, self._token)
                status = self._client.ask(self._key, request.to_json(), LinkStatus, REQUEST_TIMEOUT_S)
            except (ControlError, OSError, RuntimeError) as error:
                error_text = str(error)
                if request.op is LinkOp.STATUS:
                    self.view = LinkEmulatorView(None, self.view.uplink_cut_since_us, error_text)
                else:
                    self.view = replace(self.view, error=f"{op}: {error_text}")
                return
            self._take(status, "" if request.op is LinkOp.STATUS else f"{op}: done")

    def _take(self, status: LinkStatus, note: str) -> None:
        cut = status.direction(LinkDirection.UPLINK).settings.cut
        since = self.view.uplink_cut_since_us
        if cut and since is None:
            since = self._clock_us()
        elif not cut:
            since = None
        self.view = LinkEmulatorView(status, since, note or self.view.error)

    def _poll(self) -> None:
        while not self._stop.is_set():
            self.request(LinkRequest.status())
            self._stop.wait(POLL_PERIOD_S)
