"""More telemetry builders (pure): the messages of the real autopilots' stream sets that
:mod:`sim_bridge.personality.messages` does not build -- PX4's onboard-link set
(ALTITUDE, BATTERY_STATUS, ESTIMATOR_STATUS, GPS_RAW_INT, SERVO_OUTPUT_RAW, RC_CHANNELS,
SCALED_PRESSURE, VIBRATION, HIL_STATE_QUATERNION) and ArduCopter's EXTRA1 group
(SIMSTATE, AHRS2, ESC telemetry) and SIM_STATE. Ground-truth messages
(HIL_STATE_QUATERNION, SIMSTATE, SIM_STATE) use the true attitude, as SIH and
ArduPilot's SITL do; the others the estimate."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.frames import R_to_quat_wxyz, R_WB_to_euler
from sim_bridge.personality.common import GRAVITY_M_S2, Msg, VehicleView
from sim_bridge.personality.messages import BUILDERS, latlon_of

M = mavlink


def _alt_amsl_m(view: VehicleView) -> float:
    return view.home_alt_m - float(view.p_W_m[2])


def msg_altitude(view: VehicleView) -> Msg:
    amsl = _alt_amsl_m(view)
    rel = -float(view.p_W_m[2])
    return M.MAVLink_altitude_message(view.time_usec, amsl, amsl, rel, rel, math.nan, rel)


def msg_battery_status(view: VehicleView) -> Msg:
    cells = [4050] + [65535] * 9
    return M.MAVLink_battery_status_message(
        0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, cells,
        1200 if view.armed else 50, -1, -1, 80)


def msg_estimator_status(view: VehicleView) -> Msg:
    flags = 0x3FF if view.t_s > 0.0 else 0  # attitude, velocity and position solutions
    return M.MAVLink_estimator_status_message(view.time_usec, flags, 0.1, 0.1, 0.1, 0.1, 0.0,
                                              0.0, 0.5, 0.8)


def msg_gps_raw_int(view: VehicleView) -> Msg:
    lat, lon, alt_mm = latlon_of(view)
    v = view.v_W_m_s
    vel = int(math.hypot(float(v[0]), float(v[1])) * 100.0)
    cog = int(math.degrees(math.atan2(float(v[1]), float(v[0]))) % 360.0 * 100) % 36000
    return M.MAVLink_gps_raw_int_message(view.time_usec, 3, lat, lon, alt_mm, 70, 100, vel, cog,
                                         10)


def msg_servo_output_raw(view: VehicleView) -> Msg:
    pwm = int(1000 + 1000 * view.throttle) if view.armed else 900
    return M.MAVLink_servo_output_raw_message(view.time_usec & 0xFFFFFFFF, 0, pwm, pwm, pwm, pwm,
                                              0, 0, 0, 0)


def msg_rc_channels(view: VehicleView) -> Msg | None:
    """RC_CHANNELS of the receiver; ``None`` (nothing sent) without one."""
    if view.rc_throttle_us is None:
        return None
    thr = round(view.rc_throttle_us)
    ch = [1500, 1500, thr, 1500] + [1500] * 4 + [0] * 10
    return M.MAVLink_rc_channels_message(view.time_boot_ms, 8, *ch, 255)


def msg_hil_state_quaternion(view: VehicleView) -> Msg:
    R = view.R_WB_truth
    q = R_to_quat_wxyz(R)
    lat, lon, alt_mm = latlon_of(view)
    v = view.v_W_m_s
    g = view.gyro_B_rad_s
    a = view.accel_B_m_s2 / GRAVITY_M_S2 * 1000.0
    return M.MAVLink_hil_state_quaternion_message(  # time_usec 0: PX4 leaves it unset
        0, [float(x) for x in q], float(g[0]), float(g[1]), float(g[2]), lat, lon,
        alt_mm, int(v[0] * 100), int(v[1] * 100), int(v[2] * 100), 0, 0,
        int(a[0]), int(a[1]), int(a[2]))


def msg_scaled_pressure(view: VehicleView) -> Msg:
    press_hpa = 1013.25 * (1.0 - 2.25577e-5 * _alt_amsl_m(view)) ** 5.25588
    return M.MAVLink_scaled_pressure_message(view.time_boot_ms, press_hpa, 0.0, 3500)


def msg_vibration(view: VehicleView) -> Msg:
    return M.MAVLink_vibration_message(view.time_usec, 0.02, 0.02, 0.02, 0, 0, 0)


def msg_simstate(view: VehicleView) -> Msg:
    r, p, y = R_WB_to_euler(view.R_WB_truth)
    a, g = view.accel_B_m_s2, view.gyro_B_rad_s
    lat, lon, _ = latlon_of(view)
    return M.MAVLink_simstate_message(r, p, y, float(a[0]), float(a[1]), float(a[2]),
                                      float(g[0]), float(g[1]), float(g[2]), lat, lon)


def msg_sim_state(view: VehicleView) -> Msg:
    R = view.R_WB_truth
    q = R_to_quat_wxyz(R)
    r, p, y = R_WB_to_euler(R)
    a, g, v = view.accel_B_m_s2, view.gyro_B_rad_s, view.v_W_m_s
    lat, lon, _ = latlon_of(view)
    # lat / lon: float fields carrying degE7, as ArduPilot's SITL fills them (NOTES.md)
    return M.MAVLink_sim_state_message(
        float(q[0]), float(q[1]), float(q[2]), float(q[3]), r, p, y, float(a[0]), float(a[1]),
        float(a[2]), float(g[0]), float(g[1]), float(g[2]), float(lat), float(lon),
        _alt_amsl_m(view), 0.0, 0.0, float(v[0]), float(v[1]), float(v[2]), lat, lon)


def msg_ahrs2(view: VehicleView) -> Msg:
    r, p, y = R_WB_to_euler(view.R_WB_est)
    lat, lon, _ = latlon_of(view)
    return M.MAVLink_ahrs2_message(r, p, y, _alt_amsl_m(view), lat, lon)


def msg_esc_telemetry(view: VehicleView) -> Msg:
    rpm = int(9000 * view.throttle) if view.armed else 0
    return M.MAVLink_esc_telemetry_1_to_4_message([35] * 4, [1620] * 4, [300] * 4, [0] * 4,
                                                  [rpm] * 4, [0] * 4)


EXTRA_BUILDERS = {
    M.MAVLINK_MSG_ID_ALTITUDE: msg_altitude,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: msg_battery_status,
    M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: msg_estimator_status,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: msg_gps_raw_int,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: msg_servo_output_raw,
    M.MAVLINK_MSG_ID_RC_CHANNELS: msg_rc_channels,
    M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: msg_hil_state_quaternion,
    M.MAVLINK_MSG_ID_SCALED_PRESSURE: msg_scaled_pressure,
    M.MAVLINK_MSG_ID_VIBRATION: msg_vibration,
    M.MAVLINK_MSG_ID_SIMSTATE: msg_simstate,
    M.MAVLINK_MSG_ID_SIM_STATE: msg_sim_state,
    M.MAVLINK_MSG_ID_AHRS2: msg_ahrs2,
    M.MAVLINK_MSG_ID_ESC_TELEMETRY_1_TO_4: msg_esc_telemetry,
}


def build_any(msg_id: int, view: VehicleView) -> Msg | None:
    """Any message either builder table knows; ``None`` when unknown (or, for
    RC_CHANNELS, when there is no RC receiver)."""
    b = BUILDERS.get(msg_id) or EXTRA_BUILDERS.get(msg_id)
    return None if b is None else b(view)


def can_build(msg_id: int) -> bool:
    return msg_id in BUILDERS or msg_id in EXTRA_BUILDERS
