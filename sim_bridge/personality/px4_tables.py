"""PX4 v1.15 tables the PX4 personality uses: its onboard-link stream set, the messages
its MAVLink module can stream at all, its parameters, the offboard-loss action table."""

from __future__ import annotations

from collections.abc import Mapping

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_bridge.personality.common import Param

M = mavlink
HOLD, LAND, POSCTL, ALTCTL = (4, 3), (4, 6), (3, 0), (2, 0)  # (main, sub) modes

#: The onboard link's default streams as measured on PX4 1.15.2 SIH (/work/sitl/NOTES.md,
#: probes px4_boot / px4_flight; ``configure_streams_to_default``, MAVLINK_MODE_ONBOARD),
#: restricted to what the emulated vehicle has data for (not sent: DISTANCE_SENSOR,
#: POSITION_TARGET_*, MISSION_CURRENT, OPEN_DRONE_ID_*, PING, LINK_NODE_STATUS,
#: CURRENT_MODE, TIME_ESTIMATE_TO_TARGET, CURRENT_EVENT_SEQUENCE). RC_CHANNELS only with an
#: RC receiver. CAMERA_TRIGGER is in PX4's set but only sent on a trigger: never here.
ONBOARD_RATES_HZ = {
    "TIMESYNC": 10.0, "HIGHRES_IMU": 50.0, "LOCAL_POSITION_NED": 30.0, "ATTITUDE": 100.0,
    "ALTITUDE": 10.0, "ODOMETRY": 30.0, "ATTITUDE_QUATERNION": 50.0, "ATTITUDE_TARGET": 10.0,
    "BATTERY_STATUS": 0.5, "ESTIMATOR_STATUS": 1.0, "EXTENDED_SYS_STATE": 5.0,
    "GLOBAL_POSITION_INT": 50.0, "GPS_RAW_INT": 8.0, "HOME_POSITION": 0.5,
    "RC_CHANNELS": 20.0, "SERVO_OUTPUT_RAW": 10.0, "SYS_STATUS": 5.0, "SYSTEM_TIME": 1.0,
    "VFR_HUD": 10.0, "SCALED_PRESSURE": 1.0, "VIBRATION": 0.5,
}

#: the estimator's outputs: not sent until the EKF has converged (``boot_s``)
ESTIMATOR_STREAMS = frozenset(getattr(M, f"MAVLINK_MSG_ID_{n}") for n in (
    "ATTITUDE", "ATTITUDE_QUATERNION", "ODOMETRY", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
    "ALTITUDE", "VFR_HUD", "HOME_POSITION", "ATTITUDE_TARGET"))

#: every message of ``streams_list`` in mavlink_messages.cpp (v1.15): SET_MESSAGE_INTERVAL
#: is ACCEPTED for these (FAILED otherwise) even when the emulator has nothing to send.
STREAM_NAMES = (
    "HEARTBEAT", "STATUSTEXT", "COMMAND_LONG", "SYS_STATUS", "BATTERY_STATUS",
    "SMART_BATTERY_INFO", "HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3",
    "SCALED_PRESSURE", "SCALED_PRESSURE2", "SCALED_PRESSURE3", "ACTUATOR_OUTPUT_STATUS",
    "ATTITUDE", "ATTITUDE_QUATERNION", "VFR_HUD", "GPS_GLOBAL_ORIGIN", "GPS_RAW_INT",
    "GPS2_RAW", "SYSTEM_TIME", "TIMESYNC", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
    "ODOMETRY", "ESTIMATOR_STATUS", "VIBRATION", "ATT_POS_MOCAP",
    "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE", "GIMBAL_DEVICE_ATTITUDE_STATUS",
    "GIMBAL_MANAGER_INFORMATION", "GIMBAL_MANAGER_STATUS", "GIMBAL_DEVICE_SET_ATTITUDE",
    "HOME_POSITION", "SERVO_OUTPUT_RAW", "HIL_ACTUATOR_CONTROLS", "POSITION_TARGET_GLOBAL_INT",
    "POSITION_TARGET_LOCAL_NED", "ATTITUDE_TARGET", "RC_CHANNELS", "MANUAL_CONTROL",
    "TRAJECTORY_REPRESENTATION_WAYPOINTS", "OPTICAL_FLOW_RAD", "NAMED_VALUE_FLOAT", "DEBUG",
    "DEBUG_VECT", "DEBUG_FLOAT_ARRAY", "NAV_CONTROLLER_OUTPUT", "CAMERA_CAPTURE",
    "CAMERA_TRIGGER", "CAMERA_IMAGE_CAPTURED", "DISTANCE_SENSOR", "EXTENDED_SYS_STATE",
    "ALTITUDE", "ADSB_VEHICLE", "UTM_GLOBAL_POSITION", "COLLISION", "WIND_COV",
    "MOUNT_ORIENTATION", "HIGH_LATENCY2", "HIL_STATE_QUATERNION", "PING",
    "ORBIT_EXECUTION_STATUS", "OBSTACLE_DISTANCE", "ESC_INFO", "ESC_STATUS",
    "AUTOPILOT_VERSION", "PROTOCOL_VERSION", "FLIGHT_INFORMATION", "GPS_STATUS",
    "LINK_NODE_STATUS", "STORAGE_INFORMATION", "COMPONENT_INFORMATION", "RAW_RPM",
)
STREAM_IDS = frozenset(int(getattr(M, f"MAVLINK_MSG_ID_{n}")) for n in STREAM_NAMES
                       if hasattr(M, f"MAVLINK_MSG_ID_{n}"))


def px4_params(hover_reported: float) -> list[Param]:
    """The modelled parameters with PX4 v1.15's defaults and metadata ranges."""
    I32, F = M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_REAL32
    return [
        Param("COM_OF_LOSS_T", 1.0, F, 0.0, 60.0),
        Param("COM_OBL_RC_ACT", 0, I32, 0, 7),  # 0 = Position mode (commander params)
        Param("MPC_THR_HOVER", hover_reported, F, 0.1, 0.8),
        Param("MPC_LAND_SPEED", 0.7, F, 0.6, 3.0),
        Param("MC_ROLLRATE_MAX", 220.0, F, 0.0, 1800.0),
        Param("MC_PITCHRATE_MAX", 220.0, F, 0.0, 1800.0),
        Param("MC_YAWRATE_MAX", 200.0, F, 0.0, 1800.0),
        Param("COM_DISARM_LAND", 2.0, F, -1.0, 20.0),
        Param("MAV_SYS_ID", 1, I32, 1, 250),
        Param("MAV_TYPE", 2, I32, 0, 50),
        Param("SYS_AUTOSTART", 4001, I32, 0, 9999999),
    ]


def stream_ids(rates_hz: Mapping[str, float]) -> dict[int, float]:
    out = {}
    for name, hz in rates_hz.items():
        mid = getattr(M, f"MAVLINK_MSG_ID_{name}", None)
        if mid is None:
            raise ValueError(f"stream_rates_hz: unknown MAVLink message {name!r}")
        out[int(mid)] = float(hz)
    return out


def offboard_loss_mode(action: int) -> tuple[int, int] | None:
    """The mode COM_OBL_RC_ACT picks (``None`` = disarm): 0 Position, 1 Altitude, 2
    Stabilized (emulated as Altitude) -- without manual control these descend and land
    (:meth:`Px4Personality.compute_demand`) --, 4 Land, 3 Return (emulated as Land)."""
    if action in (0, 1, 2):
        return POSCTL if action == 0 else ALTCTL
    if action == 5:
        return HOLD
    if action in (6, 7):  # Terminate / Disarm
        return None
    return LAND  # 3 Return (not emulated), 4 Land
