"""A MAVSDK-Python session for the end-to-end tests: MAVSDK's native library listening where the ground's
MAVLink endpoint sends to API clients (``udpin://``), its plugins on one event loop that the test drives
step by step (waiting on the processes' logs between steps), and every STATUSTEXT MAVSDK received."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, TypeVar

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission import MissionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

T = TypeVar("T")


class MavsdkSession:
    """MAVSDK connected to the first autopilot it hears at ``udpin://host:port``.

    Raises:
        AssertionError: no autopilot within 30 s.
    """

    def __init__(self, host: str, port: int) -> None:
        self.loop = asyncio.new_event_loop()
        self.texts: list[str] = []
        self.mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        self.run(self.mavsdk.add_any_connection(f"udpin://{host}:{port}"))
        vehicle = self.run(self.mavsdk.first_autopilot(timeout_s=30.0))
        assert vehicle is not None, "MAVSDK found no autopilot within 30 s"
        self.vehicle = vehicle
        self.action = ActionAsync(vehicle)
        self.telemetry = TelemetryAsync(vehicle)
        self.offboard = OffboardAsync(vehicle)
        self.param = ParamAsync(vehicle)
        self.mission = MissionAsync(vehicle)
        self._texts_task = self.loop.create_task(self._collect_texts())

    def run(self, step: Awaitable[T], timeout_s: float = 60.0) -> T:
        """``step`` to its end on the session's loop (MAVSDK's callbacks run meanwhile)."""
        return self.loop.run_until_complete(asyncio.wait_for(step, timeout_s))

    def pause(self, seconds: float) -> None:
        """Let MAVSDK's callbacks and the setpoints it sends go on for ``seconds``."""
        self.run(asyncio.sleep(seconds), seconds + 10.0)

    async def first(self, stream: AsyncIterator[Any], wanted: Callable[[Any], bool]) -> Any:
        """The first value of ``stream`` for which ``wanted(value)``."""
        async for value in stream:
            if wanted(value):
                return value
        raise AssertionError("the stream ended")

    async def _collect_texts(self) -> None:
        async for text in self.telemetry.subscribe_status_text():
            self.texts.append(text.text)

    def close(self) -> None:
        self._texts_task.cancel()
        self.loop.run_until_complete(asyncio.gather(self._texts_task, return_exceptions=True))
        self.mavsdk.destroy()
        self.loop.close()
