"""What a stock ground station is sent: the common-dialect messages of the vehicle, built from one step.

How the stations read them (MAVProxy 1.8.75, QGroundControl):

* **HEARTBEAT** -- ``MAV_TYPE_FIXED_WING``, ``MAV_AUTOPILOT_GENERIC``. MAVProxy (pymavlink's
  ``mode_string_v10``) names ``custom_mode`` through the mode table of the vehicle *type* whatever
  the autopilot (PX4 aside): ArduPlane's for a fixed wing. The vehicle flies the references a
  ground station sets (MAV_CMD_DO_CHANGE_SPEED/_ALTITUDE and the ``GUIDED_CHANGE_*`` commands,
  which ArduPlane obeys in GUIDED only), so ``custom_mode`` is :data:`GUIDED_CUSTOM_MODE`: MAVProxy
  shows ``GUIDED``; QGroundControl's generic firmware plugin shows ``Custom:0xf``. The switched-LPV
  mode sigma is HSV_CONTROLLER_STATUS's ``mode``, not a flight mode. ``MAV_MODE_FLAG_SAFETY_ARMED``
  while the vehicle flies; ``system_status`` STANDBY before, ACTIVE while flying, CRITICAL while a
  failsafe is engaged.
* **SYS_STATUS** -- present and enabled: only the controllers that exist (:data:`CONTROLLERS`:
  attitude stabilisation and altitude control by the law, the actuator outputs to the plant);
  health 1 means "no error": the controllers are healthy unless a failsafe holds the last
  command, and the geofence bit is set because there is no fence to breach (ArduPilot does the
  same; MAVProxy's fence module says ``fence breach`` when that bit drops). No battery
  (``voltage_battery`` UINT16_MAX). ``errors_*`` carry the link counters (:func:`sys_status_message`).
* **ATTITUDE, VFR_HUD, GLOBAL_POSITION_INT, ALTITUDE** -- one control step and its ground fix
  (:mod:`flight_controller.navigation`): pitch theta, yaw = the track's heading; airspeed V,
  groundspeed V cos(gamma), climb V sin(gamma); position on the great circle from the start point,
  altitude H (m above mean sea level, the flat-Earth model's datum; home is the start point at sea
  level, so relative altitude = H; above terrain also H, the model's Earth being flat at sea level;
  no clearance sensor: ``bottom_clearance`` -1). GLOBAL_POSITION_INT's velocities are int16 cm/s and clip
  at +-327.67 m/s (VFR_HUD and LOCAL_POSITION_NED carry the float speeds). No GPS_RAW_INT: the vehicle has
  no GPS, and MAVProxy's map and QGroundControl place the vehicle by GLOBAL_POSITION_INT.
* **LOCAL_POSITION_NED** -- float m and m/s, north-east-down from home (the start point at sea level,
  HOME_POSITION): the azimuthal equidistant frame PX4's local position uses, in which the great circle
  flown from home is the straight line along the start heading psi0, so x, y = s (cos psi0, sin psi0)
  with s the ground distance flown, z = -H; the velocity is that position's rate, the groundspeed along
  psi0 (norm of vx, vy = VFR_HUD's groundspeed), vz = -climb. Carries the 2,650 m/s that
  GLOBAL_POSITION_INT cannot.
* **EXTENDED_SYS_STATE** -- ``MAV_LANDED_STATE_IN_AIR`` while flying (``_UNDEFINED`` before the first
  step: the vehicle is never on the ground), ``MAV_VTOL_STATE_UNDEFINED``.
* **HOME_POSITION** -- the start point at sea level, sent on MAV_CMD_GET_HOME_POSITION or
  MAV_CMD_REQUEST_MESSAGE and when the start point changes.
* **AUTOPILOT_VERSION** -- on MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES or MAV_CMD_REQUEST_MESSAGE 148: the
  capabilities the vehicle has (:data:`CAPABILITIES`), ``flight_sw_version`` the project's version
  (:func:`version_word`); no middleware, OS, board, vendor, product or uid (0).

The vehicle's clock is the simulation's, as in PX4 and ArduPilot SITL: ``time_boot_ms`` (ATTITUDE,
GLOBAL_POSITION_INT, LOCAL_POSITION_NED) and ``time_usec`` (ALTITUDE, HOME_POSITION) are the simulated
time ``t_s`` of the step the message describes (HOME_POSITION: of the last step flown, 0 before the
first), counted from the flight's t = 0, in lockstep and in real time alike; so positions and their
times agree with the speeds whatever the pace of the flight.
"""

from __future__ import annotations

import math
import re
from importlib import metadata
from typing import Any

from flight_controller.fc_config import FAILSAFE_STATE_LOST, FAILSAFE_STATE_REJECTED, FlightControllerSummary
from flight_controller.navigation import GroundFix, StartPoint
from interfaces.state import M_PER_FT
from interfaces.topics import TelemetrySample

GUIDED_CUSTOM_MODE = 15
"""ArduPlane's GUIDED in HEARTBEAT ``custom_mode`` (the table MAVProxy reads for a fixed wing)."""
CONTROLLERS = (1 << 11) | (1 << 13) | (1 << 15)
"""SYS_STATUS bits of what the controller has: ``MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION``,
``_Z_ALTITUDE_CONTROL`` and ``_MOTOR_OUTPUTS``."""
NO_FENCE_HEALTHY = 1 << 20
"""``MAV_SYS_STATUS_GEOFENCE`` in the health bits: no fence, so never breached."""
COMMAND_HOLDING = FAILSAFE_STATE_LOST | FAILSAFE_STATE_REJECTED
"""Failsafe bits under which the law is not running (the last safe command holds)."""
INT16_MAX = 32767
UINT16_MAX = 65535
CAPABILITIES = (1 << 13) | (1 << 17)
"""AUTOPILOT_VERSION ``capabilities``: ``MAV_PROTOCOL_CAPABILITY_MAVLINK2`` and ``_PARAM_ENCODE_C_CAST`` (the
parameters are REAL32, sent as their float value). Not set, because the vehicle does not have them:
COMMAND_INT (answered COMMAND_LONG_ONLY), missions, fences and rally points (empty lists only), FTP,
SET_ATTITUDE_TARGET, position targets, terrain, flight termination, compass calibration."""
FIRMWARE_VERSION_TYPE_DEV = 0
FIRMWARE_VERSION_TYPE_OFFICIAL = 255
MAV_LANDED_STATE_UNDEFINED = 0
MAV_LANDED_STATE_IN_AIR = 2
MAV_VTOL_STATE_UNDEFINED = 0
PROJECT = "hsv-slpv"


def version_word(version: str) -> int:
    """AUTOPILOT_VERSION's ``flight_sw_version`` of a version string: major, minor, patch and the
    ``FIRMWARE_VERSION_TYPE`` from the most significant byte down (OFFICIAL for a plain ``N.N.N``, DEV
    for anything after it, such as ``.dev1``)."""
    m = re.match(r"(\d+)(?:\.(\d+))?(?:\.(\d+))?", version)
    parts = [int(g) & 0xFF if g else 0 for g in m.groups()] if m else [0, 0, 0]
    plain = m is not None and m.group(0) == version and m.group(3) is not None
    kind = FIRMWARE_VERSION_TYPE_OFFICIAL if plain else FIRMWARE_VERSION_TYPE_DEV
    return (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | kind


def project_version() -> str:
    """The installed project's version (pyproject.toml); 0.0.0.dev0 when it is not installed."""
    try:
        return metadata.version(PROJECT)
    except metadata.PackageNotFoundError:
        return "0.0.0.dev0"


def heartbeat_message(d: Any, mav: Any, *, flying: bool, failsafe_bits: int) -> Any:
    """HEARTBEAT (module docstring): fixed wing, generic autopilot, GUIDED, armed while flying."""
    base = d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | d.MAV_MODE_FLAG_STABILIZE_ENABLED | d.MAV_MODE_FLAG_GUIDED_ENABLED
    if flying:
        base |= d.MAV_MODE_FLAG_SAFETY_ARMED
        status = d.MAV_STATE_CRITICAL if failsafe_bits else d.MAV_STATE_ACTIVE
    else:
        status = d.MAV_STATE_STANDBY
    return mav.heartbeat_encode(d.MAV_TYPE_FIXED_WING, d.MAV_AUTOPILOT_GENERIC, base, GUIDED_CUSTOM_MODE, status)


def sys_status_message(mav: Any, *, linked: bool, gs_rejected: int, signing_rejected: int, plant_rejected: int,
                       failsafe_bits: int, states_rejected: int) -> Any:
    """SYS_STATUS: the sensor bits of the module docstring (enabled once linked to the plant);
    ``errors_comm`` = frames rejected on the ground-station port, ``errors_count1`` = signing
    rejections, ``errors_count2`` = plant-link frames rejected, ``errors_count3`` = failsafe bits
    (:data:`~flight_controller.fc_config.FAILSAFE_STATE_LOST`, ``FAILSAFE_GCS_LOST``,
    ``FAILSAFE_STATE_REJECTED``), ``errors_count4`` = plant states rejected (all saturating at 65535)."""
    enabled = CONTROLLERS if linked else 0
    health = NO_FENCE_HEALTHY | (0 if failsafe_bits & COMMAND_HOLDING else CONTROLLERS)

    def u16(n: int) -> int:
        return min(int(n), UINT16_MAX)

    return mav.sys_status_encode(CONTROLLERS, enabled, health, 0, UINT16_MAX, -1, -1, 0, u16(gs_rejected),
                                 u16(signing_rejected), u16(plant_rejected), u16(failsafe_bits), u16(states_rejected))


def extended_sys_state_message(mav: Any, *, flying: bool) -> Any:
    """EXTENDED_SYS_STATE: in the air while flying, else undefined; no VTOL."""
    landed = MAV_LANDED_STATE_IN_AIR if flying else MAV_LANDED_STATE_UNDEFINED
    return mav.extended_sys_state_encode(MAV_VTOL_STATE_UNDEFINED, landed)


def autopilot_version_message(mav: Any, version: str) -> Any:
    """AUTOPILOT_VERSION (module docstring)."""
    zeros = [0] * 8
    return mav.autopilot_version_encode(CAPABILITIES, version_word(version), 0, 0, 0, zeros, zeros, zeros, 0, 0, 0)


def vehicle_time_us(t_s: float) -> int:
    """The vehicle's clock of a step at simulated time ``t_s`` (us, the ``time_usec`` fields; ``// 1000``
    with 32 bits is ``time_boot_ms``)."""
    return max(0, round(t_s * 1e6))


def stream_messages(mav: Any, s: TelemetrySample, fix: GroundFix, start: StartPoint, summary: FlightControllerSummary,
                    plant_link_up: bool) -> list[Any]:
    """ATTITUDE, VFR_HUD, GLOBAL_POSITION_INT, ALTITUDE, LOCAL_POSITION_NED (SI units) and HSV_CONTROLLER_STATUS
    of one step, stamped with its simulated time (module docstring; the order of
    :data:`flight_controller.gcs_streams.STEP_STREAM`)."""
    boot_us = vehicle_time_us(s.t_s)
    boot_ms = (boot_us // 1000) & 0xFFFFFFFF
    heading_rad = math.radians(fix.heading_deg)
    home_rad = math.radians(start.heading_deg)
    alt_m = s.altitude_ft * M_PER_FT
    alt_mm = round(alt_m * 1000.0)
    throttle = int(min(100.0, max(0.0, 100.0 * s.phi)))

    def cm_s(v_mps: float) -> int:
        return max(-INT16_MAX - 1, min(INT16_MAX, round(v_mps * 100.0)))

    return [
        mav.attitude_encode(boot_ms, 0.0, s.theta_rad, math.remainder(heading_rad, math.tau), 0.0,
                            s.pitch_rate_radps, 0.0),
        mav.vfr_hud_encode(s.velocity_ftps * M_PER_FT, fix.ground_speed_mps, round(fix.heading_deg) % 360, throttle,
                           alt_m, fix.climb_mps),
        mav.global_position_int_encode(
            boot_ms, round(fix.latitude_deg * 1e7), round(fix.longitude_deg * 1e7), alt_mm, alt_mm,
            cm_s(fix.ground_speed_mps * math.cos(heading_rad)), cm_s(fix.ground_speed_mps * math.sin(heading_rad)),
            cm_s(-fix.climb_mps), round(fix.heading_deg * 100.0) % 36000,
        ),
        mav.altitude_encode(boot_us, alt_m, alt_m, alt_m, alt_m, alt_m, -1.0),
        mav.local_position_ned_encode(boot_ms, fix.distance_m * math.cos(home_rad), fix.distance_m * math.sin(home_rad),
                                      -alt_m, fix.ground_speed_mps * math.cos(home_rad),
                                      fix.ground_speed_mps * math.sin(home_rad), -fix.climb_mps),
        mav.hsv_controller_status_encode(
            round(s.t_s * 1e6), s.step, s.velocity_ftps, s.altitude_ft, s.dwell_elapsed_s, s.dwell_required_s,
            [s.w0, s.w1, s.w2, s.w3, s.w4, s.w5], s.lyapunov,
            s.commanded_altitude_ft, s.commanded_velocity_ftps, s.reference_altitude_ft, s.reference_velocity_ftps,
            s.phi, s.delta_e_rad, s.switches, s.deadline_misses, summary.states_received,
            summary.commands_refused, s.mode, s.mode_proposed, s.waiting, int(plant_link_up),
        ),
    ]


def home_position_message(mav: Any, start: StartPoint, t_s: float) -> Any:
    """HOME_POSITION: the start point at sea level, the local frame's origin, facing the start heading;
    stamped with the simulated time ``t_s`` of the last step flown."""
    half_rad = math.radians(start.heading_deg) / 2.0
    return mav.home_position_encode(
        round(start.latitude_deg * 1e7), round(start.longitude_deg * 1e7), 0, 0.0, 0.0, 0.0,
        [math.cos(half_rad), 0.0, 0.0, math.sin(half_rad)], 0.0, 0.0, 0.0, vehicle_time_us(t_s),
    )
