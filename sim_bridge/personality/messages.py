"""Telemetry message builders (pure): pymavlink message objects from a
:class:`~sim_bridge.personality.common.VehicleView`; the edge packs and sends them."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.frames import R_to_quat_wxyz, R_WB_to_euler
from sim_bridge.personality.common import (
    EARTH_RADIUS_M,
    GRAVITY_M_S2,
    ControlDemand,
    Msg,
    Vec3,
    VehicleView,
)


def euler_est(view: VehicleView) -> tuple[float, float, float]:
    return R_WB_to_euler(view.R_WB_est)


def msg_attitude(view: VehicleView) -> Msg:
    r, p, y = euler_est(view)
    g = view.gyro_B_rad_s
    return mavlink.MAVLink_attitude_message(view.time_boot_ms, r, p, y,
                                            float(g[0]), float(g[1]), float(g[2]))


def msg_attitude_quaternion(view: VehicleView) -> Msg:
    q = R_to_quat_wxyz(view.R_WB_est)
    g = view.gyro_B_rad_s
    return mavlink.MAVLink_attitude_quaternion_message(
        view.time_boot_ms, float(q[0]), float(q[1]), float(q[2]), float(q[3]),
        float(g[0]), float(g[1]), float(g[2]))


def msg_highres_imu(view: VehicleView) -> Msg:
    a, g = view.accel_B_m_s2, view.gyro_B_rad_s
    mag_B = view.R_WB_est.T @ np.array([0.21, 0.01, 0.42])  # gauss, mid-latitude field
    alt_m = view.home_alt_m - float(view.p_W_m[2])
    press_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588
    return mavlink.MAVLink_highres_imu_message(
        view.time_usec, float(a[0]), float(a[1]), float(a[2]), float(g[0]), float(g[1]),
        float(g[2]), float(mag_B[0]), float(mag_B[1]), float(mag_B[2]), press_hpa, 0.0,
        alt_m, 35.0, 0x1FFF)


def msg_local_position_ned(view: VehicleView) -> Msg:
    p, v = view.p_W_m, view.v_W_m_s
    return mavlink.MAVLink_local_position_ned_message(
        view.time_boot_ms, float(p[0]), float(p[1]), float(p[2]),
        float(v[0]), float(v[1]), float(v[2]))


def msg_odometry(view: VehicleView) -> Msg:
    p = view.p_W_m
    v_B = view.R_WB_est.T @ view.v_W_m_s
    q = R_to_quat_wxyz(view.R_WB_est)
    g = view.gyro_B_rad_s
    nan21 = [math.nan] + [0.0] * 20
    return mavlink.MAVLink_odometry_message(
        view.time_usec, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
        float(p[0]), float(p[1]), float(p[2]), [float(x) for x in q],
        float(v_B[0]), float(v_B[1]), float(v_B[2]), float(g[0]), float(g[1]), float(g[2]),
        nan21, nan21, 0, mavlink.MAV_ESTIMATOR_TYPE_VIO, 100)


def latlon_of(view: VehicleView) -> tuple[int, int, int]:
    """Flat-earth lat/lon/alt (degE7, degE7, mm AMSL) of the vehicle around home."""
    lat = view.home_lat_deg + math.degrees(float(view.p_W_m[0]) / EARTH_RADIUS_M)
    lon = view.home_lon_deg + math.degrees(
        float(view.p_W_m[1]) / (EARTH_RADIUS_M * math.cos(math.radians(view.home_lat_deg))))
    alt_mm = int((view.home_alt_m - float(view.p_W_m[2])) * 1000.0)
    return int(lat * 1e7), int(lon * 1e7), alt_mm


def msg_global_position_int(view: VehicleView) -> Msg:
    lat, lon, alt = latlon_of(view)
    v = view.v_W_m_s
    yaw = euler_est(view)[2]
    return mavlink.MAVLink_global_position_int_message(
        view.time_boot_ms, lat, lon, alt, int(-float(view.p_W_m[2]) * 1000.0),
        int(v[0] * 100), int(v[1] * 100), int(v[2] * 100),
        int(math.degrees(yaw) % 360.0 * 100) % 36000)


def msg_home_position(view: VehicleView) -> Msg:
    return mavlink.MAVLink_home_position_message(
        int(view.home_lat_deg * 1e7), int(view.home_lon_deg * 1e7),
        int(view.home_alt_m * 1000), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
        view.time_usec)


def msg_sys_status(view: VehicleView) -> Msg:
    sensors = 0x3F | 0x8000 | 0x200000  # gyro/acc/mag/baro/..., rate & attitude ctrl
    return mavlink.MAVLink_sys_status_message(
        sensors, sensors, sensors, 250, 16200, 1200 if view.armed else 50, 80, 0, 0, 0, 0, 0,
        0)


def msg_extended_sys_state(view: VehicleView) -> Msg:
    landed = (mavlink.MAV_LANDED_STATE_ON_GROUND if view.landed
              else mavlink.MAV_LANDED_STATE_IN_AIR)
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)


def msg_vfr_hud(view: VehicleView) -> Msg:
    v = view.v_W_m_s
    yaw = euler_est(view)[2]
    return mavlink.MAVLink_vfr_hud_message(
        0.0, float(math.hypot(v[0], v[1])), int(math.degrees(yaw) % 360.0),
        round(view.throttle * 100), -float(view.p_W_m[2]), -float(v[2]))


def msg_system_time(view: VehicleView) -> Msg:
    return mavlink.MAVLink_system_time_message(0, view.time_boot_ms)


def msg_raw_imu(view: VehicleView) -> Msg:
    a = view.accel_B_m_s2 / GRAVITY_M_S2 * 1000.0  # mG
    g = view.gyro_B_rad_s * 1000.0  # mrad/s
    return mavlink.MAVLink_raw_imu_message(
        view.time_usec, int(a[0]), int(a[1]), int(a[2]), int(g[0]), int(g[1]), int(g[2]),
        210, 10, 420)


def msg_scaled_imu(view: VehicleView) -> Msg:
    a = view.accel_B_m_s2 / GRAVITY_M_S2 * 1000.0
    g = view.gyro_B_rad_s * 1000.0
    return mavlink.MAVLink_scaled_imu_message(
        view.time_boot_ms, int(a[0]), int(a[1]), int(a[2]), int(g[0]), int(g[1]), int(g[2]),
        210, 10, 420)


def msg_attitude_target(view: VehicleView, demand: ControlDemand, rates: Vec3) -> Msg:
    q = demand.q_sp_wxyz or tuple(float(x) for x in R_to_quat_wxyz(view.R_WB_est))
    return mavlink.MAVLink_attitude_target_message(
        view.time_boot_ms, 0, list(q), float(rates[0]), float(rates[1]), float(rates[2]),
        float(view.throttle))


def msg_timesync_request(view: VehicleView) -> Msg:
    return mavlink.MAVLink_timesync_message(0, int(view.t_s * 1e9))


def timesync_reply(msg: Msg, view: VehicleView) -> Msg | None:
    """Answer a TIMESYNC request (tc1 == 0) with our time_boot in ns."""
    if msg.tc1 != 0:
        return None
    return mavlink.MAVLink_timesync_message(int(view.t_s * 1e9), msg.ts1)


BUILDERS = {
    mavlink.MAVLINK_MSG_ID_ATTITUDE: msg_attitude,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: msg_attitude_quaternion,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: msg_highres_imu,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: msg_local_position_ned,
    mavlink.MAVLINK_MSG_ID_ODOMETRY: msg_odometry,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: msg_global_position_int,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: msg_home_position,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: msg_sys_status,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: msg_extended_sys_state,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: msg_vfr_hud,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: msg_system_time,
    mavlink.MAVLINK_MSG_ID_RAW_IMU: msg_raw_imu,
    mavlink.MAVLINK_MSG_ID_SCALED_IMU: msg_scaled_imu,
    mavlink.MAVLINK_MSG_ID_TIMESYNC: msg_timesync_request,
}


def build(msg_id: int, view: VehicleView) -> Msg | None:
    b = BUILDERS.get(msg_id)
    return None if b is None else b(view)


