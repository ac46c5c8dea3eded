"""TEST ONLY: a real-time process whose shutdown goes wrong on purpose, for tests/test_shutdown_bound.py.

``SHUTDOWN_STUB_MODE=MODE python -m tests.shutdown_stub [--duration S]`` (the launcher starts it as it
starts every process, the mode in the environment) runs a :class:`RealtimeProcess` with one real
Zenoh session (no endpoints) and an idle node until SIGTERM (or the duration), then:

- ``clean``: stops as every process does;
- ``hang_close``: one more "session" whose close never returns (the hang once seen in Zenoh's close);
- ``hang_exit``: a thread that never ends holds the interpreter's exit after the run;
- ``ignore_term``: SIGTERM is ignored and the process idles on (only a SIGKILL ends it).

The launcher passes ``--out`` (ignored here).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time

from protocol.runtime.config import OfnavConfig
from protocol.runtime.node import PeriodicTask
from protocol.runtime.process import RealtimeProcess

MODES = ("clean", "hang_close", "hang_exit", "ignore_term")
MODE_VARIABLE = "SHUTDOWN_STUB_MODE"


class IdleNode:
    name = "idle"

    def periodic_tasks(self) -> list[PeriodicTask]:
        return [PeriodicTask("idle", 100_000, lambda now_us: None)]


class HangingSession:
    """Stands in for a zenoh.Session whose close blocks for ever."""

    def close(self) -> None:
        threading.Event().wait()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.shutdown_stub")
    parser.add_argument("--duration", type=float)
    parser.add_argument("--out")
    args = parser.parse_args(argv)
    mode = os.environ.get(MODE_VARIABLE, "")
    if mode not in MODES:
        print(f"{MODE_VARIABLE} must be one of {', '.join(MODES)}, got {mode!r}", file=sys.stderr)
        return 2
    if mode == "ignore_term":
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print('{"event": "ready"}', flush=True)
        while True:
            time.sleep(1.0)
    process = RealtimeProcess("stub", OfnavConfig())
    process.open_session("real")
    if mode == "hang_close":
        process.sessions["stuck"] = HangingSession()  # type: ignore[assignment]  # a stand-in session
    if mode == "hang_exit":
        threading.Thread(target=threading.Event().wait, name="never-ends", daemon=False).start()
    return process.run(IdleNode(), duration_s=args.duration)


if __name__ == "__main__":
    sys.exit(main())
