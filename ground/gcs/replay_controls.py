"""What the panel needs of a replay (``ofnav replay``), and its *Replay* tab: where it is, and play,
pause, speed and seek. The replay itself (:mod:`ofnav.replay`) feeds a ground node the recorded
flight; the panel shows that node's feed as it shows a live one, and this tab takes the place of the
commands and the link faults.

A seek may rebuild the ground node from the start of the recording: the feed is then a new one, and
the state's ``generation`` says so (the panel forgets its plots and trails and follows the new feed).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import viser

from ground.gcs.feed import PanelFeed

#: The speeds the panel offers (the replay takes any in its range).
SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
#: The step of the panel's skip buttons [s].
SKIP_S = 10.0
#: The position slider follows the replay, except this long after a hand moved it [s] (the browser
#: sends the values as it is dragged; the replay takes the latest).
SEEK_HOLD_S = 1.0


@dataclass(frozen=True)
class ReplayState:
    """Where a replay is.

    Attributes:
        name: the recording's file name.
        position_s, duration_s: from the recording's start, and its length [s].
        speed: recorded seconds per second of wall time.
        playing: playing, not paused (at the end the position stays there).
        generation: counts the feeds: a new one after each seek that rebuilt the ground node.
        seeking: a seek is being carried out (the ground node replays the flight as fast as it can).
    """

    name: str
    position_s: float
    duration_s: float
    speed: float
    playing: bool
    generation: int
    seeking: bool = False

    @property
    def at_end(self) -> bool:
        return self.position_s >= self.duration_s


class ReplayControls(Protocol):
    """A replay as the panel drives it (every method from any thread)."""

    @property
    def feed(self) -> PanelFeed:
        """The feed of the ground node being fed the recording (a new one after a rebuilding seek)."""
        ...

    def state(self) -> ReplayState: ...

    def play(self) -> None: ...

    def pause(self) -> None: ...

    def set_speed(self, speed: float) -> None:
        """ValueError for a speed the replay does not take."""
        ...

    def seek(self, position_s: float) -> None:
        """Go to ``position_s`` from the recording's start (clamped to the recording)."""
        ...


def speed_label(speed: float) -> str:
    """``1x``, ``0.25x``, ``16x``."""
    return f"{speed:g}x"


def replay_markdown(state: ReplayState) -> str:
    """The replay's position in words."""
    if state.seeking:
        doing = "seeking (replaying the flight up to the new position)"
    elif not state.playing:
        doing = "paused"
    elif state.at_end:
        doing = "at the end"
    else:
        doing = f"playing at {speed_label(state.speed)}"
    position = state.position_s if math.isfinite(state.position_s) else 0.0
    return f"**replay** {state.name}: {position:.1f} of {state.duration_s:.1f} s, {doing}"


class ReplayTab:
    """The panel's *Replay* tab (built in the current GUI container, on the panel's thread): where the
    replay is, Play, Pause, the speed, the position (a slider and its number box), 10 s back and
    forward. Its handlers run on viser's threads and call the replay, which takes them from any thread.

    Args:
        gui: the viser server's GUI.
        replay: the replay.
        log: logs an event (name, fields), as the panel's clicks are logged.
    """

    def __init__(self, gui: Any, replay: ReplayControls, log: Callable[..., None]) -> None:
        self.replay = replay
        self._log = log
        self._seek_moved_s = -math.inf
        state = replay.state()
        self.markdown = gui.add_markdown(replay_markdown(state))
        gui.add_button("Play", color="green").on_click(self._control("play", replay.play))
        gui.add_button("Pause").on_click(self._control("pause", replay.pause))
        labels = [speed_label(speed) for speed in SPEEDS]
        self.speed = gui.add_dropdown(
            "speed", labels, initial_value=speed_label(state.speed) if state.speed in SPEEDS else "1x"
        )
        self.speed.on_update(
            self._control("speed", lambda: replay.set_speed(SPEEDS[labels.index(str(self.speed.value))]))
        )
        # The slider's end on its 0.1 s steps (a seek past the recording's end stops at it).
        end_s = max(math.ceil(state.duration_s * 10.0) / 10.0, 0.1)
        self.position = gui.add_slider(
            "position [s]", min=0.0, max=end_s, step=0.1, initial_value=min(round(state.position_s, 1), end_s)
        )
        self.position.on_update(self._control("seek", self._seek_to_slider))
        gui.add_button(f"Back {SKIP_S:g} s").on_click(
            self._control("back", lambda: replay.seek(replay.state().position_s - SKIP_S))
        )
        gui.add_button(f"Forward {SKIP_S:g} s").on_click(
            self._control("forward", lambda: replay.seek(replay.state().position_s + SKIP_S))
        )
        gui.add_markdown(
            "A recorded flight: nothing is sent to the vehicle. Going back replays the flight from its "
            "start up to the new position."
        )

    def _control(self, what: str, action: Callable[[], None]) -> Callable[[viser.GuiEvent], None]:
        """A control's handler: only a client's event acts (the tab sets the slider itself as the
        replay plays), and a value the replay refuses is shown to that client."""

        def handle(event: viser.GuiEvent) -> None:
            if event.client is None:
                return
            try:
                action()
            except ValueError as error:
                event.client.add_notification("Not done", str(error), color="red", auto_close_seconds=6.0)
                return
            self._log("gcs_replay", do=what, position_s=round(self.replay.state().position_s, 3))

        return handle

    def _seek_to_slider(self) -> None:
        self._seek_moved_s = time.monotonic()
        self.replay.seek(float(self.position.value))

    def update(self, now_s: float) -> None:
        """Show where the replay is (``now_s``: the panel's monotonic time [s])."""
        state = self.replay.state()
        text = replay_markdown(state)
        if text != self.markdown.content:
            self.markdown.content = text
        if now_s - self._seek_moved_s > SEEK_HOLD_S and not state.seeking:
            self.position.value = min(round(state.position_s, 1), self.position.max)
