"""Fault requests to a running system: each fault to the process that carries it out, over that
process's own control link (``ofnav fault``, the panel's fault controls).

The simulator (``links.sim_control``) breaks its sensors and camera, the flight software
(``links.onboard_control``) starves its control loop, ``ofnav up`` (``links.launcher_control``)
restarts the ground; ``clear`` goes to the simulator and the flight software both. The radio's
kinds go to the link emulator (``ofnav link``), not through here.
"""

from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass

from protocol.faults import Fault, FaultKind, FaultRequest, FaultStatus, FaultTarget
from protocol.runtime.config import LinksSection, ZenohSection
from protocol.runtime.control import (
    ControlClient,
    ControlError,
    launcher_faults_key,
    onboard_faults_key,
    sim_faults_key,
)
from protocol.topics import Topics

#: The parts with a fault link, in the order a status lists them.
FAULT_LINK_TARGETS = (FaultTarget.SIM, FaultTarget.ONBOARD, FaultTarget.LAUNCHER)
#: Who each part is, for the operator.
WHO = {
    FaultTarget.SIM: "the simulator (python -m sim)",
    FaultTarget.ONBOARD: "the flight software (python -m onboard)",
    FaultTarget.LAUNCHER: "the launcher (ofnav up)",
}


class UnreachableError(ControlError):
    """A part that did not answer (it is not running, or not on that endpoint)."""


@dataclass(frozen=True)
class FaultLink:
    """Where a part's fault requests go."""

    endpoint: str
    key: str


def fault_links(links: LinksSection, topics: Topics) -> dict[FaultTarget, FaultLink]:
    return {
        FaultTarget.SIM: FaultLink(links.sim_control.connect, sim_faults_key(topics)),
        FaultTarget.ONBOARD: FaultLink(links.onboard_control.connect, onboard_faults_key(topics)),
        FaultTarget.LAUNCHER: FaultLink(links.launcher_control.connect, launcher_faults_key(topics)),
    }


def targets_of(fault: Fault) -> tuple[FaultTarget, ...]:
    """The parts a fault request goes to (``clear``: the simulator and the flight software)."""
    if fault.kind is FaultKind.CLEAR:
        return (FaultTarget.SIM, FaultTarget.ONBOARD)
    if fault.target not in FAULT_LINK_TARGETS:
        raise ValueError(f"{fault.kind.value} goes to the link emulator (ofnav link), not a fault link")
    return (fault.target,)


class FaultClient:
    """Fault requests to the parts of a running system; thread-safe (one request at a time).

    Args:
        links: the configuration's links (the endpoints).
        topics: the vehicle's topics (the keys).
        zenoh: session settings.
    """

    def __init__(
        self,
        links: LinksSection,
        topics: Topics,
        zenoh: ZenohSection | None = None,
        token: str | None = None,
    ) -> None:
        self.links = fault_links(links, topics)
        self._zenoh = zenoh
        #: The access token sent with each request (servers beyond loopback ask for it).
        self._token = token
        self._clients: dict[FaultTarget, ControlClient] = {}
        self._lock = threading.Lock()

    def ask(self, target: FaultTarget, request: FaultRequest, timeout_s: float = 3.0) -> FaultStatus:
        """The part's status after ``request``; :class:`UnreachableError` naming the part when it does not
        answer, ControlError with its reason when it refuses."""
        link = self.links[target]
        with self._lock:
            try:
                client = self._clients.get(target)
                if client is None:
                    client = self._clients[target] = ControlClient(link.endpoint, self._zenoh, self._token)
                return client.ask(link.key, request.to_json(), FaultStatus, timeout_s)
            except ControlError as error:
                # ControlClient's own words for a request nobody took; anything else is the part's answer.
                kind = UnreachableError if str(error).startswith("no answer") else ControlError
                raise kind(f"{WHO[target]} at {link.endpoint}: {error}") from None
            except RuntimeError as error:  # a session that cannot be opened (zenoh.ZError among them)
                raise UnreachableError(f"{WHO[target]} at {link.endpoint}: cannot connect: {error}") from None

    def inject(self, fault: Fault, timeout_s: float = 3.0) -> list[FaultStatus]:
        """Inject ``fault`` where it is carried out; the statuses after it."""
        return [self.ask(target, FaultRequest(fault), timeout_s) for target in targets_of(fault)]

    def close(self) -> None:
        """Close the sessions, without waiting for a request under way (it fails, and says so): a
        process must not wait seconds for a part that does not answer before it can stop."""
        clients = list(self._clients.values())
        self._clients.clear()
        for client in clients:
            with contextlib.suppress(Exception):
                client.close()

    def __enter__(self) -> FaultClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def describe(status: FaultStatus) -> list[str]:
    """A part's status as lines for the operator."""
    head = f"{status.target:8s} {len(status.active)} active, {status.injected} injected"
    if status.note:
        head += f"  ({status.note})"
    lines = [head]
    for active in status.active:
        fault = active.fault
        extra = "".join(
            f" {key} {value:g}" if isinstance(value, float) else f" {key} {value}"
            for key, value in (("magnitude", fault.magnitude), ("sensor", fault.sensor))
            if value is not None
        )
        left = "until clear" if active.remaining_s is None else f"{active.remaining_s:.1f} s left"
        lines.append(f"  {fault.kind.value}{extra}: since t={active.started_s:.1f} s, {left}")
    return lines
