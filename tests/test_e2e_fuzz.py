"""End to end: random and mutated input to every listening endpoint of a flying system. No process
crashes, the vehicle keeps hovering, and what reaches ofnav's own code is counted, each by its reason.

Two layers are fuzzed:

- Datagrams: random bytes, and mutations (bit flips, truncations, junk appended) of real Zenoh datagrams
  recorded from a session, sent from fresh sockets to every UDP endpoint: the onboard's radio, the link
  emulator's relay and control, the simulator's wiring, video, truth and truth feed, the ground's
  control link. Zenoh drops what does not parse inside its own code, which counts nothing that Python
  can read; what the relay receives is ofnav's and counted per sender, datagram by datagram.
- Payloads: through a legitimate session, bad MAVLink (random, truncated, bit-flipped, unsigned,
  wrongly signed, replayed) on the onboard's uplink and the simulator's actuator topic, bad probes, and
  malformed control requests: each is counted under its reason, exactly.

The ground listens on its control link and its MAVLink endpoint alone (it connects out to the relay,
the video and the truth), so its radio and video decoders cannot be reached from outside; junk at the
MAVLink endpoint is tests/test_e2e_mavlink.py's."""

from __future__ import annotations

import json
import selectors
import socket
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh

from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.runtime.config import endpoint_host_port
from protocol.runtime.control import ControlError, gcs_command_key, linkemu_control_key
from protocol.runtime.json_dataclass import to_json
from protocol.runtime.link_requests import LinkRequest
from protocol.runtime.zenoh_bus import open_session
from tests.e2e_figures import record
from tests.e2e_system import Event, System, heartbeat_age_s

pytestmark = pytest.mark.e2e

RNG = np.random.default_rng(7)


class RecordingProxy:
    """A UDP proxy in front of ``target`` that records the datagrams passing both ways."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.connect(target)
        self.recorded: list[bytes] = []
        self._client: tuple[str, int] | None = None
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def endpoint(self) -> str:
        return f"udp/127.0.0.1:{self.front.getsockname()[1]}"

    def _run(self) -> None:
        selector = selectors.DefaultSelector()
        selector.register(self.front, selectors.EVENT_READ)
        selector.register(self.back, selectors.EVENT_READ)
        while not self._stop:
            for key, _ in selector.select(0.05):
                try:
                    if key.fileobj is self.front:
                        data, self._client = self.front.recvfrom(65_535)
                        self.back.send(data)
                    else:
                        data = self.back.recv(65_535)
                        if self._client is not None:
                            self.front.sendto(data, self._client)
                except OSError:
                    continue
                self.recorded.append(data)
        selector.close()

    def close(self) -> None:
        self._stop = True
        self._thread.join(2.0)
        self.front.close()
        self.back.close()


def mutate(datagram: bytes) -> bytes:
    data = bytearray(datagram)
    kind = RNG.integers(3)
    if kind == 0 and data:
        for _ in range(int(RNG.integers(1, 9))):
            i = int(RNG.integers(len(data)))
            data[i] ^= 1 << int(RNG.integers(8))
    elif kind == 1 and len(data) > 1:
        data = data[: int(RNG.integers(1, len(data)))]
    else:
        data += RNG.bytes(int(RNG.integers(1, 64)))
    return bytes(data)


def random_datagrams(count: int) -> list[bytes]:
    return [RNG.bytes(int(RNG.integers(1, 1400))) for _ in range(count)]


@pytest.fixture(scope="module")
def hovering(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    with System(tmp_path_factory.mktemp("fuzz")) as system:
        system.take_off(1.5)
        yield system


def capture_zenoh_datagrams(system: System) -> list[bytes]:
    """Real Zenoh datagrams: a session's handshake, declarations, data and queries, through a proxy
    in front of the link emulator's control endpoint."""
    proxy = RecordingProxy(endpoint_host_port(system.config.links.linkemu_control.connect))
    session = open_session([], [proxy.endpoint], system.config.zenoh)
    try:
        deadline = time.monotonic() + 10
        while not session.info.transports() and time.monotonic() < deadline:
            time.sleep(0.05)
        key = linkemu_control_key(system.ctl.topics)
        for _ in range(5):
            list(session.get(key, payload=json.dumps({"op": "status"}).encode(), timeout=2.0))
            session.put("ofnav/fuzz/capture", RNG.bytes(200))
        time.sleep(0.5)
    finally:
        session.close()
        time.sleep(0.2)
        proxy.close()
    assert len(proxy.recorded) >= 10, "the recording proxy saw too little Zenoh traffic"
    return proxy.recorded


def test_random_and_mutated_datagrams_to_every_endpoint(hovering: System) -> None:
    system = hovering
    captured = capture_zenoh_datagrams(system)
    links = system.config.links
    endpoints = {
        "onboard radio": links.radio.listen,
        "sim wiring": links.wiring.listen,
        "sim video": links.video.listen,
        "sim truth": links.truth.listen,
        "sim truth feed": links.truth_feed.listen,
        "link emulator control": links.linkemu_control.listen,
        "ground control": links.gcs_control.listen,
        "link emulator relay": links.radio.relay_listen,
    }
    start = time.monotonic_ns()
    sent: dict[str, int] = {}
    relay_senders: dict[str, int] = {}
    for label, endpoint in endpoints.items():
        target = endpoint_host_port(endpoint)
        datagrams = random_datagrams(60) + [
            mutate(captured[int(RNG.integers(len(captured)))]) for _ in range(60)
        ]
        senders = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(4)]
        for sender in senders:
            sender.bind(("127.0.0.1", 0))
        for i, datagram in enumerate(datagrams):
            senders[i % 4].sendto(datagram, target)
            if i % 8 == 7:
                time.sleep(0.01)  # do not overflow the receiver's socket buffer: the datagrams must arrive
        if label == "link emulator relay":
            for s in senders:
                host, port = s.getsockname()
                relay_senders[f"{host}:{port}"] = len(datagrams) // 4
        for s in senders:
            s.close()
        sent[label] = len(datagrams)
    time.sleep(2.0)
    for child in system.launcher.children.values():
        assert child.alive(), child.why()
    # Each datagram that reached the relay was counted against its sender.
    clients = system.ctl.link(LinkRequest.status()).clients
    assert {a: clients.get(a) for a in relay_senders} == relay_senders
    # Still flying, still talking.
    assert [m["mode"] for m in system.events("onboard", "mode", start)] == []
    ground = system.ctl.ground_status()
    assert ground.vehicle.mode == "HOVER" and heartbeat_age_s(ground) < 2.0
    assert all(
        system.launcher.link_states()[(p, link)] for p, link in [("ground", "radio"), ("onboard", "wiring")]
    )
    record("fuzz_datagrams", sent=sent, captured_zenoh_datagrams=len(captured))


def bad_mavlink(key: bytes, system_id: int, template: mavlink.MAVLink_message) -> dict[str, list[bytes]]:
    """Bad packets by the reason the codec must give: unsigned, bad signature, replayed, malformed (or
    unknown: a mutation may land on the message id)."""
    signed = MavlinkCodec(200, 1, signing_key=key, link_id=9)
    wrong_key = MavlinkCodec(system_id, 1, signing_key=bytes(32), link_id=8)
    unsigned = MavlinkCodec(system_id, 1)
    valid = signed.encode(template)
    flipped = []
    for _ in range(30):
        packet = bytearray(signed.encode(template))
        i = int(RNG.integers(1, len(packet)))
        packet[i] ^= 1 << int(RNG.integers(8))
        flipped.append(bytes(packet))
    return {
        "first_of_a_replay": [valid],  # valid (system 200: not the ground, so ignored by the node)
        "replayed": [valid],
        "unsigned": [unsigned.encode(template) for _ in range(20)],
        "bad_signature": [wrong_key.encode(template) for _ in range(20)],
        "malformed_or_worse": [
            *(RNG.bytes(int(RNG.integers(0, 300))) for _ in range(40)),
            *(valid[: int(RNG.integers(0, len(valid)))] for _ in range(20)),
            *flipped,
        ],
    }


def publish_all(
    session: zenoh.Session, topic: str, payloads: list[bytes], attachment: bytes | None = None
) -> None:
    publisher = session.declare_publisher(topic, congestion_control=zenoh.CongestionControl.BLOCK)
    for payload in payloads:
        publisher.put(payload, attachment=attachment)
        time.sleep(0.002)


def counts(status: Event, key: str) -> dict[str, Any]:
    return {k: v for k, v in status[key].items() if k != "last_error"}


def test_bad_payloads_are_each_counted_by_reason(hovering: System) -> None:
    system = hovering
    key = bytes.fromhex(system.key)
    topics = system.ctl.topics
    links = system.config.links
    start = time.monotonic_ns()
    onboard_before = system.wait_status("onboard", lambda e: True, 5.0, start)
    sim_before = system.wait_status("sim", lambda e: True, 5.0, start)
    uplink = bad_mavlink(key, 255, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    actuators = [
        *random_datagrams(40),
        *(
            mutate(
                MavlinkCodec(1, 200).encode(
                    mavlink.MAVLink_ofnav_actuator_wrench_message(0, 6.0, [0.0, 0.0, 0.0], 1)
                )
            )
            for _ in range(40)
        ),
    ]
    to_onboard = open_session([], [links.radio.listen], system.config.zenoh)
    to_sim = open_session([], [links.wiring.listen], system.config.zenoh)
    try:
        time.sleep(1.0)
        for name in ("first_of_a_replay", "replayed", "unsigned", "bad_signature"):
            publish_all(to_onboard, topics.uplink, uplink[name])
        publish_all(to_onboard, topics.uplink, uplink["malformed_or_worse"], attachment=b"not a probe")
        publish_all(to_sim, topics.actuators, actuators)
        time.sleep(0.5)
    finally:
        to_onboard.close()
        to_sim.close()
    bad_uplink = sum(len(v) for k, v in uplink.items() if k != "first_of_a_replay")

    def settled(status: Event) -> bool:
        return status["radio"]["dropped"] - onboard_before["radio"]["dropped"] >= bad_uplink

    onboard_after = system.wait_status("onboard", settled, 15.0, time.monotonic_ns())
    sim_after = system.wait_status(
        "sim", lambda e: e["wiring"]["dropped"] - sim_before["wiring"]["dropped"] >= len(actuators), 15.0
    )
    before, after = counts(onboard_before, "radio"), counts(onboard_after, "radio")
    delta = {k: after[k] - before[k] for k in after}
    # Every bad packet dropped, none twice; each crafted kind under its reason at least (random bytes
    # and bit flips land under one reason or another: a flip of the signed flag reads as unsigned, of
    # the signature's timestamp as a replay).
    assert delta["dropped"] == bad_uplink
    assert delta["unsigned"] >= len(uplink["unsigned"])
    assert delta["bad_signature"] >= len(uplink["bad_signature"])
    assert delta["replayed"] >= 1
    assert onboard_after["buses"]["radio"]["bad_probes"] - onboard_before["buses"]["radio"][
        "bad_probes"
    ] == len(uplink["malformed_or_worse"])
    sim_delta = sim_after["wiring"]["dropped"] - sim_before["wiring"]["dropped"]
    assert sim_delta == len(actuators)

    # Control requests that are not JSON objects, or ask for nothing known.
    gcs_key, emu_key = gcs_command_key(topics), linkemu_control_key(topics)
    ground_before = system.ctl.ground_status()
    bad_requests = [b"", b"\xff\xfe", b"[1, 2]", b"not json", b'"text"']
    for body in bad_requests:
        for client, k in ((system.ctl.gcs, gcs_key), (system.ctl.linkemu, emu_key)):
            replies = list(client.session.get(k, payload=body, timeout=3.0))
            answer = replies[0].ok if replies else None
            assert answer is not None and not json.loads(answer.payload.to_bytes())["ok"]
    # JSON objects whose requests do not parse: refused with the reason, counted as bad requests.
    bad_commands = [{"do": "self-destruct"}, {"do": "takeoff", "height_m": "high"}, {"do": "velocity"}]
    for request in bad_commands:
        with pytest.raises(ControlError, match=r"do|height_m|velocity_ne_mps"):
            system.ctl.gcs.request(gcs_key, request)
    with pytest.raises(ControlError, match="unknown op 'explode'"):
        system.ctl.linkemu.request(emu_key, {"op": "explode"})
    ground_after = system.ctl.ground_status()
    emu_after = system.ctl.link(LinkRequest.status())
    now = time.monotonic_ns()
    gcs_counts = system.wait_status("ground", lambda e: True, 5.0, now)["control"][gcs_key]
    emu_counts = system.wait_status("linkemu", lambda e: True, 5.0, now)["control"]
    emu_counts_before = system.launcher.children["linkemu"].find("status")[0]["control"]
    assert gcs_counts["bad_requests"] == len(bad_requests) + len(bad_commands) and gcs_counts["failed"] == 0
    assert emu_counts["bad_requests"] - emu_counts_before["bad_requests"] == len(bad_requests) + 1
    assert emu_counts["failed"] - emu_counts_before["failed"] == 0
    # Still hovering, nothing crashed, no handler raised.
    assert [m["mode"] for m in system.events("onboard", "mode", start)] == []
    assert ground_after.vehicle.mode == "HOVER"
    for name in ("sim", "onboard", "ground"):
        status = system.wait_status(name, lambda e: True, 5.0, time.monotonic_ns())
        errors = {t: m["errors"] for t, m in status["runner"]["messages"].items() if m["errors"]}
        assert not errors, f"{name}: handlers raised on {errors}"
    record(
        "fuzz_payloads",
        onboard_uplink_delta=delta,
        sim_actuators_dropped=sim_delta,
        ground_control=gcs_counts,
        linkemu_control=emu_counts,
        ground_radio_dropped=ground_after.radio.dropped - ground_before.radio.dropped,
        linkemu_relay=to_json(emu_after.relay),
    )
    system.land()
