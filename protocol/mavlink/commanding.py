"""How ofnav uses the standard MAVLink command messages: the values both ends must agree on.

- MAV_CMD_COMPONENT_ARM_DISARM: param1 1 arms, 0 disarms; param2 = :data:`FORCE_DISARM_MAGIC` forces
  a disarm in flight (the kill switch).
- MAV_CMD_NAV_TAKEOFF: param7 is the height above the take-off point [m].
- MAV_CMD_DO_SET_MODE: param1 has MAV_MODE_FLAG_CUSTOM_MODE_ENABLED; param2 is a custom mode as the
  vehicle writes it in HEARTBEAT (:mod:`protocol.mavlink.custom_mode`) or a PX4 main mode with param3
  its sub-mode, as MAVSDK sends; ofnav's MANUAL is 7 (PX4's STABILIZED), EMERGENCY_LAND 8
  (:mod:`onboard.mavlink.modes` has the whole table).
- SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, metres from the take-off point): a position
  reference when the type mask keeps the position, else a velocity reference (held until replaced).
"""

from __future__ import annotations

#: param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces a disarm in flight (the MAVLink convention).
FORCE_DISARM_MAGIC = 21196

# SET_POSITION_TARGET_LOCAL_NED type_mask bits (POSITION_TARGET_TYPEMASK in common.xml).
IGNORE_POSITION = 0b111
IGNORE_VELOCITY = 0b111 << 3
IGNORE_ACCELERATION = 0b111 << 6
IGNORE_YAW = 1 << 10
IGNORE_YAW_RATE = 1 << 11
