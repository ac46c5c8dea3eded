"""The GCS web panel: a viser server in the ground process, with its own thread and rate.

Layout (every element is the server's, so every browser tab sees and drives the same state):

- right, the control panel: the status, then tab *Fly* (commands; jog; go to; trajectories; manual), tab
  *Link* (link faults through the link emulator, and their state), tab *View* (what the 3D scene
  shows, the region of the flow plot); on a replay (``ofnav replay``), tab *Replay* (play, pause,
  speed, seek: :mod:`ground.gcs.replay_controls`) instead of *Fly* and *Link*;
- left, a panel with the camera view (the frame with the flow vectors, :mod:`ground.gcs.overlay`) and
  the live plots (:mod:`ground.gcs.plots`);
- the 3D scene behind them (:mod:`ground.gcs.scene`).

Threads. The panel's loop (:meth:`GcsPanel._run`, at twice ``rate_hz``) drains the feed's copies and updates
the viser handles; clicks run on viser's worker threads and become requests posted to the ground
node's thread (:meth:`ground.gcs.feed.PanelFeed.post`), each a standard MAVLink command over the
signed radio, whose acknowledgement the status shows. Nothing here calls node code.

Rates (``PanelConfig``): camera view at the flow rate (each new field: the loop runs at twice the
flow's rate, as the fields come with the video's jitter and two in one period would show as one),
3D poses at ``rate_hz``, status and the controls' enabled state at ``status_rate_hz``, plots at
``plot_rate_hz``, trails at ``trail_rate_hz``. With no tab open the camera view, the plots and the
trails are not drawn (their samples are still kept). ``bench/gcs.py`` measures the cost and the rates
a tab receives.

Access: on loopback the viser server is the panel's address. With a token (``PanelConfig.token``:
beyond loopback, :mod:`protocol.runtime.token`), viser binds a free port of 127.0.0.1 and the panel's
address is a :class:`ground.gcs.auth.TokenGate` in front of it, which lets through only what carries
the token.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import rich
import viser

from ground.gcs.auth import TokenGate
from ground.gcs.fault_controls import FaultControls, FaultTab
from ground.gcs.feed import CameraView, PanelFeed, Snapshot
from ground.gcs.link_faults import DIRECTIONS, LinkFaults
from ground.gcs.overlay import OverlayStyle, draw_camera_view, predicted_flow_pxps
from ground.gcs.plots import PlotView
from ground.gcs.replay_controls import ReplayControls, ReplayTab
from ground.gcs.scene import SceneView
from ground.gcs.status import (
    LinkEmulatorView,
    enabled_controls,
    link_markdown,
    status_html,
    status_markdown,
)
from protocol.camera import N_REGIONS, CameraModel
from protocol.runtime.config import is_loopback
from protocol.runtime.link_requests import LinkDirection, LinkOp, LinkRequest
from protocol.runtime.operator_requests import (
    TRAJECTORY_NAMES,
    Arm,
    CommandReply,
    Disarm,
    EmergencyLand,
    Hover,
    Land,
    ManualMode,
    ManualSticks,
    NamedTrajectory,
    OperatorCommand,
    Position,
    Takeoff,
    Velocity,
)

#: A jog button whose hold messages stopped this long ago without a click (the pointer left the
#: page, the tab died) counts as released [s]. The browser's hold timer runs late on a busy machine
#: (gaps of 0.6 s seen at 5 Hz): shorter, a held button flaps between VELOCITY and HOVER.
JOG_RELEASE_TIMEOUT_S = 1.5
#: Hold messages per second of a jog button: the velocity reference is sent again at this rate.
JOG_HOLD_HZ = 5.0
#: How long a click waits for the ground node to take its command [s].
POST_TIMEOUT_S = 3.0
_LEGEND = (
    "<span style='color:#28dc28'>&#9632;</span> measured flow (width: quality) &nbsp; "
    "<span style='color:#3c8cff'>&#9632;</span> predicted from the vehicle &nbsp; "
    "<span style='color:#ff2828'>&#10006;</span> invalid"
)


@dataclass(frozen=True)
class PanelConfig:
    """Where and how fast the panel runs.

    Attributes:
        host, port: where it is served (``ground.gcs_host``, ``ground.gcs_port``).
        token: the access token a browser must bring (None: none asked for; required for a host
            other than loopback).
        rate_hz: the 3D poses' rate and the flow's (10 Hz): the loop runs at twice this, the camera
            view draws each new flow field.
        status_rate_hz: status text and which buttons are enabled.
        plot_rate_hz: plots (2 Hz: a minute's window moves 0.8 % per update).
        trail_rate_hz: trails in the 3D scene.
        window_s: the plots' and trails' window [s].
        jpeg_quality: of the camera view.
    """

    host: str = "127.0.0.1"
    port: int = 8080
    rate_hz: float = 10.0
    status_rate_hz: float = 5.0
    plot_rate_hz: float = 2.0
    trail_rate_hz: float = 1.0
    window_s: float = 60.0
    jpeg_quality: int = 80
    token: str | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.token is None and not is_loopback(self.host):
            raise ValueError(f"a panel served on {self.host} (not loopback) needs an access token")
        for name in ("rate_hz", "status_rate_hz", "plot_rate_hz", "trail_rate_hz", "window_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be 1-100, got {self.jpeg_quality}")


class _Every:
    """True once per ``period_s`` of monotonic time."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self._next = 0.0

    def due(self, now_s: float) -> bool:
        if now_s < self._next:
            return False
        self._next = max(self._next + self.period_s, now_s)
        return True


class GcsPanel:
    """The panel. :meth:`start` serves it and starts its thread; :meth:`stop` ends both.

    Args:
        config: address and rates.
        feed: the hand-off with the ground node.
        camera: the vehicle's camera.
        link_faults: the link emulator's client (None: no link fault controls).
        on_event: logs an event (name, fields) in the process's log (thread-safe).
        replay: the replay the panel shows, with its controls (None: a live ground station); the
            feed is then the replay's (``feed`` is its first).
        fault_controls: the fault links of the simulator, flight software and launcher (None: no
            *Faults* tab).
    """

    def __init__(
        self,
        config: PanelConfig,
        feed: PanelFeed,
        camera: CameraModel,
        link_faults: LinkFaults | None = None,
        on_event: Callable[..., None] | None = None,
        replay: ReplayControls | None = None,
        fault_controls: FaultControls | None = None,
    ) -> None:
        self.config = config
        self.fault_controls = fault_controls
        self.fault_tab: FaultTab | None = None
        self.feed = feed
        self.camera = camera
        self.link_faults = link_faults
        self.replay = replay
        self._generation = replay.state().generation if replay is not None else 0
        self._log = on_event or (lambda event, **fields: None)
        self.server: viser.ViserServer | None = None
        self.gate: TokenGate | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.snapshot: Snapshot | None = None
        self._flow_view: dict[str, Any] = {}
        self._undrawn_view: CameraView | None = None
        self._controls: dict[str, list[Any]] = {}
        self._enabled: dict[str, bool] = {}
        self._jog_active: str | None = None
        self._jog_last_hold_s = 0.0
        self._panel_message = ""
        self._style = OverlayStyle()
        #: Counts and CPU time of the panel's own thread, replaced whole once a second.
        self.figures: dict[str, Any] = {}
        self._counts = {"loops": 0, "camera": 0, "poses": 0, "status": 0, "plots": 0, "trails": 0}

    # --- life ----------------------------------------------------------------------------------------

    @property
    def address(self) -> str:
        """``http://host:port`` where the panel is served (the port really bound), without the token."""
        if self.gate is not None:
            port = self.gate.port
        else:
            port = self.server.get_port() if self.server is not None else self.config.port
        return f"http://{self.config.host}:{port}"

    def start(self) -> str:
        """Serve the panel and start its loop; returns its address."""
        # viser prints its banner with rich: to stderr, the process's stdout is its event log.
        rich.reconfigure(stderr=True)
        label = "ofnav GCS replay" if self.replay is not None else "ofnav GCS"
        if self.config.token is None:
            self.server = viser.ViserServer(self.config.host, self.config.port, label=label, verbose=False)
        else:
            self.server = viser.ViserServer("127.0.0.1", 0, label=label, verbose=False)
            self.gate = TokenGate(
                self.config.host, self.config.port, self.server.get_port(), self.config.token, self._log
            )
            try:
                self.gate.start()
            except OSError:
                self.server.stop()
                raise
        self._build()
        if self.link_faults is not None:
            self.link_faults.start()
        if self.fault_controls is not None:
            self.fault_controls.start()
        self._thread = threading.Thread(target=self._run, name="gcs-panel", daemon=True)
        self._thread.start()
        return self.address

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self.link_faults is not None:
            self.link_faults.close()
        if self.gate is not None:
            self.gate.stop()
        if self.fault_controls is not None:
            self.fault_controls.close()
        if self.server is not None:
            self.server.stop()

    # --- layout ------------------------------------------------------------------------------------

    def _control(self, name: str, handle: Any) -> Any:
        self._controls.setdefault(name, []).append(handle)
        handle.disabled = True
        self._enabled[name] = False
        return handle

    def _build(self) -> None:
        assert self.server is not None
        server, gui = self.server, self.server.gui
        gui.configure_theme(control_width="large", show_share_button=False)
        self.scene = SceneView(server, self.config.window_s)
        left = gui.add_panel()
        with left.add_tab("Camera and plots"):
            self.camera_image = gui.add_image(
                np.zeros((self.camera.height_px * 2, self.camera.width_px * 2, 3), np.uint8),
                label="camera (320x240, shown x2)",
                format="jpeg",
                jpeg_quality=self.config.jpeg_quality,
            )
            gui.add_html(f"<div style='font-size:0.8em;padding:0 0.5em'>{_LEGEND}</div>")
            self.plots = PlotView(server, self.camera, self.config.window_s)
        left.dock_left()
        left.set_width(520)
        # The status above the tabs: the mode and the failsafe's countdown stay in sight on every tab.
        self.status = gui.add_html(status_html("waiting for the ground station..."))
        self._status_text = ""
        tabs = gui.add_tab_group()
        if self.replay is not None:
            with tabs.add_tab("Replay"):
                self.replay_tab = ReplayTab(gui, self.replay, self._log)
        else:
            with tabs.add_tab("Fly"):
                self._build_commands(gui)
                self.commands_md = gui.add_markdown("")
            with tabs.add_tab("Link"):
                # The controls first: the state under them changes length as its counts grow.
                self._build_link(gui)
                self.link_md = gui.add_markdown("link emulator: not asked yet")
            if self.fault_controls is not None:
                with tabs.add_tab("Faults"):
                    self.fault_tab = FaultTab(gui, self.fault_controls, self._log)
        with tabs.add_tab("View"):
            self._build_view(gui)

    def _button(
        self,
        gui: Any,
        name: str,
        label: str,
        command: OperatorCommand | Callable[[], OperatorCommand],
        **kw: Any,
    ) -> Any:
        button = self._control(name, gui.add_button(label, **kw))

        @button.on_click
        def _(event: viser.GuiEvent) -> None:
            self._send(command() if callable(command) else command, event)

        return button

    def _build_commands(self, gui: Any) -> None:
        with gui.add_folder("Commands"):
            self._button(gui, "arm", "Arm", Arm())
            self._button(gui, "disarm", "Disarm", Disarm())
            self.takeoff_height = gui.add_number("take-off height [m]", 1.5, min=0.3, max=5.0, step=0.1)
            self._button(
                gui,
                "takeoff",
                "Take off",
                lambda: Takeoff(height_m=float(self.takeoff_height.value)),
            )
            self._button(gui, "land", "Land", Land())
            self._button(gui, "hover", "Hover here", Hover())
            self._button(gui, "emergency_land", "Emergency land", EmergencyLand(), color="orange")
            kill = self._control("kill", gui.add_button("Kill motors", color="red"))
            kill.on_click(self._confirm_kill)
        with gui.add_folder("Jog (hold; release: hover)"):
            self.jog_speed = gui.add_slider("jog speed [m/s]", min=0.1, max=1.0, step=0.05, initial_value=0.3)
            for direction in ("forward", "back", "left", "right", "up", "down"):
                button = self._control("jog", gui.add_button(f"Jog {direction}"))
                button.on_hold(self._jog_handler(direction), callback_hz=JOG_HOLD_HZ)
                button.on_click(self._jog_release)
        with gui.add_folder("Go to position", expand_by_default=False):
            self.goto_ne_h = gui.add_vector3("north, east, height [m]", (0.0, 0.0, 1.5), step=0.1)
            self.goto_yaw = gui.add_number("yaw [deg]", 0.0, min=-180.0, max=180.0, step=5.0)
            self._button(gui, "goto", "Go to position", self._goto_command)
        with gui.add_folder("Trajectories (from the ground, every 0.1 s)", expand_by_default=False):
            self.trajectory_name = gui.add_dropdown("trajectory", TRAJECTORY_NAMES, initial_value="square")
            self._button(
                gui,
                "trajectory",
                "Start trajectory",
                lambda: NamedTrajectory(name=str(self.trajectory_name.value)),
            )
            self._button(gui, "stop_trajectory", "Stop trajectory (hover)", Hover())
        with gui.add_folder("Manual", expand_by_default=False):
            takeover = self._control("manual_takeover", gui.add_button("Manual takeover", color="yellow"))
            takeover.on_click(self._manual_takeover)
            self.sticks = {
                "roll": gui.add_slider("roll", min=-1.0, max=1.0, step=0.05, initial_value=0.0),
                "pitch": gui.add_slider("pitch (forward +)", min=-1.0, max=1.0, step=0.05, initial_value=0.0),
                "yaw": gui.add_slider("yaw rate", min=-1.0, max=1.0, step=0.05, initial_value=0.0),
                "thrust": gui.add_slider(
                    "thrust (0.5: hover)", min=0.0, max=1.0, step=0.02, initial_value=0.5
                ),
            }
            for slider in self.sticks.values():
                self._control("manual_sticks", slider)
                slider.on_update(self._on_stick)
            centre = self._control("manual_sticks", gui.add_button("Centre sticks"))
            centre.on_click(lambda event: self._centre_sticks())
            self._button(gui, "back_to_autonomous", "Back to autonomous (hover)", Hover(), color="green")

    def _build_link(self, gui: Any) -> None:
        if self.link_faults is None:
            gui.add_markdown("no link emulator configured")
            return
        self.link_direction = gui.add_dropdown(
            "direction", DIRECTIONS, initial_value="uplink", hint="uplink: the telemetry keeps coming"
        )
        gui.add_button("Cut link", color="red").on_click(lambda e: self._link(LinkOp.CUT, cut=True))
        gui.add_button("Restore link", color="green").on_click(
            lambda e: self._link(LinkOp.RESTORE, cut=False)
        )
        self.loss = gui.add_slider("loss [%]", min=0.0, max=100.0, step=1.0, initial_value=0.0)
        gui.add_button("Set loss").on_click(
            lambda e: self._link(LinkOp.LOSS, loss_pct=float(self.loss.value))
        )
        self.latency = gui.add_number("added latency [ms]", 0.0, min=0.0, max=2000.0, step=10.0)
        gui.add_button("Set latency").on_click(
            lambda e: self._link(LinkOp.DELAY, latency_ms=float(self.latency.value))
        )

    def _follow_replay(self) -> None:
        """A new feed after a seek: forget what the old one drew, and follow the new one."""
        assert self.replay is not None
        state = self.replay.state()
        if state.generation == self._generation:
            return
        self._generation = state.generation
        self.feed = self.replay.feed
        self.snapshot = None
        self._undrawn_view = None
        self.plots.clear()
        self.scene.clear_trails()

    def _build_view(self, gui: Any) -> None:
        for what, label in (
            ("truth", "show truth"),
            ("gps", "show GPS"),
            ("trails", "show trails"),
            ("ground", "show ground"),
        ):
            box = gui.add_checkbox(label, True)
            box.on_update(lambda event, what=what: self.scene.set_visible(what, bool(event.target.value)))
        region = gui.add_dropdown(
            "flow plot region", tuple(str(i) for i in range(N_REGIONS)), initial_value=str(N_REGIONS // 2)
        )
        region.on_update(lambda event: self.plots.set_region(int(event.target.value)))

    # --- clicks (viser's worker threads) -------------------------------------------------------------

    def _send(self, command: OperatorCommand, event: viser.GuiEvent | None = None) -> CommandReply | None:
        """Post ``command`` to the ground node and wait until it is sent; a refusal is shown."""
        try:
            reply = self.feed.post(command).result(POST_TIMEOUT_S)
        except Exception as error:
            self._panel_message = f"{command.DO}: {error}"
            self._log("gcs_refused", do=command.DO, reason=str(error))
            if event is not None and event.client is not None:
                event.client.add_notification("Not sent", str(error), color="red", auto_close_seconds=6.0)
            return None
        self._panel_message = ""
        self._log("gcs_click", do=command.DO, sent=reply.sent)
        return reply

    def _goto_command(self) -> Position:
        north, east, height = self.goto_ne_h.value
        return Position((float(north), float(east)), float(height), float(self.goto_yaw.value))

    def _sticks_command(self) -> ManualSticks:
        return ManualSticks(**{name: float(s.value) for name, s in self.sticks.items()})

    def _jog_handler(self, direction: str) -> Callable[[viser.GuiEvent], None]:
        def hold(event: viser.GuiEvent) -> None:
            self._jog_active, self._jog_last_hold_s = direction, time.monotonic()
            speed = float(self.jog_speed.value)
            yaw = 0.0
            if self.snapshot is not None and self.snapshot.attitude_rpy_rad is not None:
                yaw = self.snapshot.attitude_rpy_rad[2]
            forward = np.array([math.cos(yaw), math.sin(yaw)])
            right = np.array([-math.sin(yaw), math.cos(yaw)])
            horizontal = {"forward": forward, "back": -forward, "right": right, "left": -right}
            v = horizontal.get(direction, np.zeros(2)) * speed
            climb = {"up": speed, "down": -speed}.get(direction, 0.0)
            self._send(Velocity((float(v[0]), float(v[1])), climb_rate_mps=climb), event)

        return hold

    def _jog_release(self, event: viser.GuiEvent | None) -> None:
        if self._jog_active is not None:
            self._jog_active = None
            self._send(Hover(), event)

    def _manual_takeover(self, event: viser.GuiEvent) -> None:
        """MANUAL, then the sticks streamed once the vehicle is in it (sticks before are refused)."""
        if self._send(ManualMode(), event) is None:
            return
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            if self.snapshot is not None and self.snapshot.mode == "MANUAL":
                self._send(self._sticks_command())
                return
            time.sleep(0.05)

    def _on_stick(self, event: viser.GuiEvent) -> None:
        if self._enabled.get("manual_sticks"):
            self._send(self._sticks_command())

    def _centre_sticks(self) -> None:
        for name, slider in self.sticks.items():
            slider.value = 0.5 if name == "thrust" else 0.0

    def _confirm_kill(self, event: viser.GuiEvent) -> None:
        client = event.client
        if client is None:
            return
        with client.gui.add_modal("Kill the motors?") as modal:
            client.gui.add_markdown("The rotors stop at once, **in the air too**: the vehicle falls.")
            kill = client.gui.add_button("Kill now", color="red")
            cancel = client.gui.add_button("Cancel")

        @kill.on_click
        def _(e: viser.GuiEvent) -> None:
            modal.close()
            self._send(Disarm(force=True), e)

        cancel.on_click(lambda e: modal.close())

    def _link(self, op: LinkOp, **changes: float | bool) -> None:
        assert self.link_faults is not None
        chosen = str(self.link_direction.value)
        direction = None if chosen == "both" else LinkDirection(chosen)
        self._log("gcs_link", op=op.value, direction=chosen, **changes)
        self.link_faults.request(LinkRequest(op, direction, tuple(changes.items())))

    # --- the loop (the panel's thread) ---------------------------------------------------------------

    def _run(self) -> None:
        c = self.config
        poses, status, plots, trails = (
            _Every(r) for r in (c.rate_hz, c.status_rate_hz, c.plot_rate_hz, c.trail_rate_hz)
        )
        figures = _Every(1.0)
        period_s = 0.5 / c.rate_hz
        cpu_start, wall_start = time.thread_time(), time.monotonic()
        while not self._stop.is_set():
            started = time.monotonic()
            try:
                self._step(started, poses, status, plots, trails)
            except Exception as error:  # a display bug must not end the panel
                self._log("gcs_error", error=f"{type(error).__name__}: {error}")
            self._counts["loops"] += 1
            if figures.due(started):
                elapsed = max(time.monotonic() - wall_start, 1e-9)
                clients = len(self.server.get_clients()) if self.server is not None else 0
                self.figures = {
                    "clients": clients,
                    "thread_cpu_s": round(time.thread_time() - cpu_start, 3),
                    "thread_cpu_pct": round(100.0 * (time.thread_time() - cpu_start) / elapsed, 2),
                    **{f"{name}_updates": n for name, n in self._counts.items()},
                    "uptime_s": round(elapsed, 1),
                    # The gate's refusals and relays, when there is one (each figure a number).
                    **{f"access_{k}": n for k, n in (asdict(self.gate.counts) if self.gate else {}).items()},
                }
            self._stop.wait(max(0.0, period_s - (time.monotonic() - started)))

    def _step(self, now_s: float, poses: _Every, status: _Every, plots: _Every, trails: _Every) -> None:
        if self.replay is not None:
            self._follow_replay()
        while self.feed.snapshots:
            taken = self.feed.snapshots.popleft()
            self.scene.take(taken)
            self.plots.take(taken)
            self.snapshot = taken
        while self.feed.camera_views:
            view = self.feed.camera_views.popleft()
            received_us = self.snapshot.time_us if self.snapshot is not None else 0
            self.plots.take_flow(view, received_us)
            self._take_view(view)
            self._undrawn_view = view
        # Nobody watching: the samples are kept, but the camera view (its drawing and JPEG), the plots
        # and the trails wait for a tab (a tab that opens gets them within one period).
        watched = self.server is not None and len(self.server.get_clients()) > 0
        if watched and self._undrawn_view is not None:
            self._draw_camera(self._undrawn_view)
            self._undrawn_view = None
        s = self.snapshot
        if self.replay is not None and status.due(now_s):
            self.replay_tab.update(now_s)
            if s is not None:
                self._update_status(s)
                self._counts["status"] += 1
        if s is None:
            return
        if self._jog_active is not None and now_s - self._jog_last_hold_s > JOG_RELEASE_TIMEOUT_S:
            threading.Thread(target=self._jog_release, args=(None,), daemon=True).start()
        if poses.due(now_s):
            self.scene.update_poses(s)
            self._counts["poses"] += 1
        if self.replay is None and status.due(now_s):
            self._update_status(s)
            self._counts["status"] += 1
        if plots.due(now_s) and watched:
            self.plots.update()
            self._counts["plots"] += 1
        if trails.due(now_s) and watched:
            self.scene.update_trails()
            self._counts["trails"] += 1

    def _draw_camera(self, view: CameraView) -> None:
        predicted = None
        if view.prediction is not None and view.positions_px is not None:
            predicted = predicted_flow_pxps(self.camera, view.positions_px, view.prediction)
        image = draw_camera_view(
            view.pixels,
            self.camera,
            view.positions_px,
            view.flow_pxps,
            view.valid,
            view.quality,
            predicted,
            self._style,
        )
        self.camera_image.image = image
        self._counts["camera"] += 1

    def _take_view(self, view: CameraView) -> None:
        """The latest field's figures for the status."""
        if view.valid is not None and view.quality is not None:
            valid = view.valid
            self._flow_view = {
                "valid": int(valid.sum()),
                "quality": float(view.quality[valid].mean()) if valid.any() else None,
                "mode": view.prediction_mode,
            }
        else:
            self._flow_view = {"valid": 0, "quality": None, "mode": "no flow"}

    def _update_status(self, s: Snapshot) -> None:
        link = self.link_faults.view if self.link_faults is not None else LinkEmulatorView()
        text = status_markdown(s, link, self._flow_view)
        if text != self._status_text:
            self._status_text = text
            self.status.content = status_html(text)
        if self.replay is not None:
            return  # no commands, no link emulator: a recording
        recent = [c.text for c in s.commands[-5:]][::-1]
        if self._panel_message:
            recent.insert(0, f"not sent: {self._panel_message}")
        commands = "**commands** (newest first)\n\n" + "\n\n".join(f"- {t}" for t in recent) if recent else ""
        if commands != self.commands_md.content:
            self.commands_md.content = commands
        if self.link_faults is not None:
            link_text = link_markdown(link)
            if link_text != self.link_md.content:
                self.link_md.content = link_text
        if self.fault_tab is not None:
            self.fault_tab.update(s.texts)
        for name, enabled in enabled_controls(s.mode, s.trajectory is not None).items():
            if self._enabled.get(name) != enabled:
                self._enabled[name] = enabled
                for handle in self._controls.get(name, []):
                    handle.disabled = not enabled
