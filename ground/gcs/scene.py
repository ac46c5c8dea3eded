"""The 3D scene: the simulator's ground, the vehicle's estimated pose, the truth and the GPS (each can
be hidden), trails of the last minute and the commanded target. The GPS is shown at the estimate's
height (:func:`gps_display_position`).

The scene is world NED (x north, y east, z down, from the take-off point), with the viewer's up set
to -z, so positions go in as the vehicle reports them. The ground map is a viser image node: viser
lays an image in its node's x-y plane, columns along +x and rows along +y (the top row at -y); the
map's columns run east and its rows south, so the node is turned +90 deg about z (local x -> east,
local y -> south).
"""

from __future__ import annotations

import math

import numpy as np
import viser

from ground.gcs.feed import Snapshot
from ground.gcs.series import SlidingWindow, trail_segments
from protocol.geometry.rotations import matrix_from_euler_321, quat_wxyz_from_matrix
from protocol.ground_map import GroundMap

#: Node orientation that lays a ground map's image on the NED ground plane (see the module docstring).
GROUND_MAP_WXYZ = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
#: The map lies this far below the ground plane [m], so that trails at z = 0 stay on top of it.
_MAP_DEPTH_M = 0.005
_ESTIMATE_RGB = (30, 90, 230)
_TRUTH_RGB = (20, 170, 60)
_GPS_RGB = (240, 140, 20)
_TARGET_RGB = (220, 30, 30)
#: A pose is sent to the browsers only when it moved this much [m] or turned this much (quaternion
#: components; 0.002 is about 0.2 deg): less is under a pixel at the scene's scale, and each pose
#: sent makes every tab render its 3D view again (a hovering vehicle's millimetres would keep a
#: software-rendering browser busy at the pose rate).
POSITION_DEADBAND_M = 0.005
ATTITUDE_DEADBAND = 0.002
#: Rotor hubs of the "+" quadrotor, body FRD [m] (0.53 m tip to tip with 0.1 m rotors).
_ARM_M = 0.215


def ground_map_pose(
    ground_map: GroundMap,
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """(position, wxyz) of the image node that lays ``ground_map`` on the ground."""
    n, e = ground_map.centre_ne_m
    return (n, e, _MAP_DEPTH_M), GROUND_MAP_WXYZ


def map_local_to_world(ground_map: GroundMap, local_xy: np.ndarray) -> np.ndarray:
    """Where points of the image node's plane (N, 2) [m] land on the ground: (N, 2) (north, east)."""
    position, wxyz = ground_map_pose(ground_map)
    w, _, _, z = wxyz
    angle = 2.0 * math.atan2(z, w)
    c, s = math.cos(angle), math.sin(angle)
    R = np.array([[c, -s], [s, c]])
    return np.atleast_2d(local_xy) @ R.T + np.array(position[:2])


def attitude_wxyz(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Body FRD to world NED as a (w, x, y, z) quaternion, from ZYX Euler angles [rad]."""
    q = quat_wxyz_from_matrix(matrix_from_euler_321(roll, pitch, yaw))
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def gps_display_position(s: Snapshot) -> tuple[float, float, float] | None:
    """Where the GPS fix is shown (marker and trail): its north and east at the estimate's height
    (0 without one). Its +-5 m vertical error would put it under the ground half the time, and turn
    its trail into a vertical zigzag."""
    if s.gps_ned_m is None:
        return None
    p = s.position_ned_m
    down = p[2] if p is not None and math.isfinite(p[2]) else 0.0
    return (s.gps_ned_m[0], s.gps_ned_m[1], down)


def moved(current: np.ndarray, new: tuple[float, ...], deadband: float) -> bool:
    """Whether ``new`` differs from ``current`` by more than ``deadband`` in any component."""
    return bool(np.max(np.abs(np.asarray(new, dtype=float) - current)) > deadband)


def _place(
    node: viser.SceneNodeHandle,
    position: tuple[float, float, float] | None = None,
    wxyz: tuple[float, float, float, float] | None = None,
) -> None:
    """Move a node, unless the change is within the deadbands."""
    if position is not None and moved(node.position, position, POSITION_DEADBAND_M):
        node.position = position
    if wxyz is not None:
        # q and -q are the same attitude.
        sign = 1.0 if float(np.dot(node.wxyz, wxyz)) >= 0 else -1.0
        if moved(node.wxyz, tuple(sign * v for v in wxyz), ATTITUDE_DEADBAND):
            node.wxyz = wxyz


def _finite(p: tuple[float, ...]) -> bool:
    return all(math.isfinite(v) for v in p)


class SceneView:
    """Owns the scene's nodes and keeps them up to date from the snapshots (on the panel's thread).

    Args:
        server: the viser server (its scene is shared by every tab).
        window_s: how long the trails are [s].
    """

    def __init__(self, server: viser.ViserServer, window_s: float = 60.0) -> None:
        scene = server.scene
        self.scene = scene
        scene.set_up_direction("-z")
        server.initial_camera.position = (-6.0, -4.0, -4.5)
        server.initial_camera.look_at = (0.0, 0.0, -1.0)
        self.grid = scene.add_grid("/grid", width=20.0, height=20.0, plane="xy", cell_size=1.0)
        self.ground_node: viser.ImageHandle | None = None
        self._map_seq: int | None = None
        self.estimate = scene.add_frame("/estimate", axes_length=0.3, axes_radius=0.012, origin_radius=0.03)
        arms = np.array(
            [[[0, 0, 0], [_ARM_M, 0, 0]], [[0, 0, 0], [-_ARM_M, 0, 0]], [[0, -_ARM_M, 0], [0, _ARM_M, 0]]],
            dtype=float,
        )
        colours = np.array([[[230, 40, 40]] * 2, [_ESTIMATE_RGB] * 2, [_ESTIMATE_RGB] * 2], dtype=np.uint8)
        scene.add_line_segments("/estimate/arms", arms, colours, thickness=0.025)
        self.truth = scene.add_frame("/truth", axes_length=0.2, axes_radius=0.006, origin_radius=0.02)
        self.gps = scene.add_icosphere("/gps", radius=0.12, color=_GPS_RGB, opacity=0.8)
        self.target = scene.add_icosphere("/target", radius=0.07, color=_TARGET_RGB, visible=False)
        self.trail_nodes: dict[str, viser.LineSegmentsHandle] = {}
        self.trails = {name: SlidingWindow(3, window_s) for name in ("estimate", "truth", "gps")}
        self.show = {"truth": True, "gps": True, "trails": True, "ground": True}
        self._gps_shown: tuple[float, float, float] | None = None
        self.updates = 0

    def set_visible(self, what: str, visible: bool) -> None:
        """Show or hide ``truth``, ``gps``, ``trails`` or ``ground``."""
        self.show[what] = visible
        if what == "truth":
            self.truth.visible = visible
        elif what == "gps":
            self.gps.visible = visible
        elif what == "ground" and self.ground_node is not None:
            self.ground_node.visible = visible
        for name, node in self.trail_nodes.items():
            node.visible = self.show["trails"] and self.show.get(name, True)

    def take(self, s: Snapshot) -> None:
        """Record a snapshot's positions for the trails."""
        p, truth = s.position_ned_m, s.truth_position_ned_m
        if p is not None and _finite(p):
            self.trails["estimate"].append(s.time_us, p)
        if truth is not None and _finite(truth):
            self.trails["truth"].append(s.time_us, truth)
        gps = gps_display_position(s)
        if gps is not None and _finite(gps):
            self.trails["gps"].append(s.time_us, gps)
            self._gps_shown = gps

    def update_poses(self, s: Snapshot) -> None:
        """The vehicle, the truth and the target where the latest snapshot has them."""
        self.updates += 1
        p = s.position_ned_m
        if p is not None:
            # No horizontal estimate (velocity-only flight): shown over the take-off point.
            n, e, d = (v if math.isfinite(v) else 0.0 for v in p)
            _place(self.estimate, position=(n, e, d))
        if s.attitude_rpy_rad is not None:
            _place(self.estimate, wxyz=attitude_wxyz(*s.attitude_rpy_rad))
        truth = s.truth_position_ned_m
        if truth is not None and _finite(truth) and s.truth_q_wxyz is not None:
            _place(self.truth, truth, s.truth_q_wxyz)
        target = s.target_ned_m
        self.target.visible = target is not None and all(math.isfinite(v) for v in target)
        if self.target.visible:
            _place(self.target, position=target)
        if s.ground_map is not None and s.ground_map.seq != self._map_seq:
            self._set_ground(s.ground_map)

    def _set_ground(self, ground_map: GroundMap) -> None:
        self._map_seq = ground_map.seq
        position, wxyz = ground_map_pose(ground_map)
        rgb = np.repeat(ground_map.pixels[:, :, None], 3, axis=2)
        height_m, width_m = ground_map.size_ne_m
        self.ground_node = self.scene.add_image(
            "/ground",
            rgb,
            render_width=width_m,
            render_height=height_m,
            format="jpeg",
            jpeg_quality=85,
            position=position,
            wxyz=wxyz,
            visible=self.show["ground"],
        )
        self.grid.visible = False

    def clear_trails(self) -> None:
        """Forget the trails and take them off the scene (a replay that seeks starts them again)."""
        for window in self.trails.values():
            window.clear()
        for node in self.trail_nodes.values():
            node.remove()
        self.trail_nodes.clear()
        self._gps_shown = None

    def update_trails(self) -> None:
        """The trails, and the GPS marker: its fix jumps by its noise (a metre) at 4 Hz, and every
        move of a node makes each tab render its 3D view for a while, so it moves at the trails'
        rate."""
        if self._gps_shown is not None:
            _place(self.gps, position=self._gps_shown)
        colours = {"estimate": _ESTIMATE_RGB, "truth": _TRUTH_RGB, "gps": _GPS_RGB}
        for name, window in self.trails.items():
            if len(window) < 2:
                continue
            _, points = window.arrays(0)
            segments = trail_segments(points)
            if len(segments) == 0:
                continue
            visible = self.show["trails"] and self.show.get(name, True)
            self.trail_nodes[name] = self.scene.add_line_segments(
                f"/trails/{name}", segments, colours[name], thickness=0.02, visible=visible
            )
