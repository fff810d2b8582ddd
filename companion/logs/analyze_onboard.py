"""Flight summary of onboard logs (ArduPilot DataFlash ``.bin``, PX4 ``.ulg``); pure.

Only what those logs carry: duration, autopilot (and vehicle where the log says it),
mode and arming timelines, per-type rates of the types read. No link quality (no MAVLink
packets) and no setpoint stream. Times are seconds since the log's first sample (the
autopilot's boot clock, so ``t0_unix_s`` is None).
"""

from __future__ import annotations

import re

import numpy as np
from pymavlink import mavutil

from companion.logs.analyze import (
    ArmSpan,
    FlightSummary,
    ModeSpan,
    Vehicle,
    message_rates,
    runs,
)
from companion.logs.other_formats import FlightLog

DATAFLASH_TYPES = ("ATT", "RATE", "MODE", "MSG", "ARM", "IMU", "GPS", "BARO", "CTUN", "RCOU")
ULOG_TOPICS = ("vehicle_attitude", "vehicle_angular_velocity", "vehicle_rates_setpoint",
               "vehicle_status", "vehicle_attitude_setpoint", "vehicle_local_position",
               "actuator_motors", "sensor_combined")
# PX4 v1.14 vehicle_status.nav_state
PX4_NAV_STATES = {0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO_MISSION", 4: "AUTO_LOITER",
                  5: "AUTO_RTL", 10: "ACRO", 12: "DESCEND", 13: "TERMINATION", 14: "OFFBOARD",
                  15: "STABILIZED", 17: "AUTO_TAKEOFF", 18: "AUTO_LAND",
                  19: "AUTO_FOLLOW_TARGET", 20: "AUTO_PRECLAND", 21: "ORBIT",
                  22: "AUTO_VTOL_TAKEOFF"}
PX4_VEHICLE_TYPES = {0: "UNKNOWN", 1: "ROTARY_WING", 2: "FIXED_WING", 3: "ROVER", 4: "AIRSHIP"}
PX4_ARMED = 2  # vehicle_status.arming_state ARMING_STATE_ARMED
_AP_FIRMWARE = re.compile(r"^(ArduCopter|ArduPlane|ArduRover|Rover|ArduSub|Blimp|"
                          r"AntennaTracker)\b")
_AP_MODE_MAPS = {"ArduCopter": mavutil.mode_mapping_acm, "ArduPlane": mavutil.mode_mapping_apm,
                 "ArduRover": mavutil.mode_mapping_rover, "Rover": mavutil.mode_mapping_rover,
                 "ArduSub": mavutil.mode_mapping_sub,
                 "AntennaTracker": mavutil.mode_mapping_tracker}
_AP_TYPES = {"ArduCopter": "QUADROTOR", "ArduPlane": "FIXED_WING", "ArduRover": "GROUND_ROVER",
             "Rover": "GROUND_ROVER", "ArduSub": "SUBMARINE", "AntennaTracker": "ANTENNA_TRACKER"}


def _span(log: FlightLog) -> tuple[float, float]:
    firsts = [float(c.t_s[0]) for c in log.columns.values() if len(c)]
    lasts = [float(c.t_s[-1]) for c in log.columns.values() if len(c)]
    if not firsts:
        return 0.0, 0.0
    return min(firsts), max(lasts)


def summarize_dataflash(log: FlightLog) -> FlightSummary:
    t0, t1 = _span(log)
    dur = t1 - t0
    cols = log.columns
    firmware = "ArduCopter"  # MODE numbers are Copter's unless a MSG says otherwise
    known = False
    if "MSG" in cols:
        for text in cols["MSG"].fields["Message"].tolist():
            m = _AP_FIRMWARE.match(str(text))
            if m:
                firmware, known = m.group(1), True
                break
    vehicle = Vehicle(0, 0, "ARDUPILOTMEGA", _AP_TYPES.get(firmware, "GENERIC") if known
                      else "UNKNOWN", 3, -1)
    modes: tuple[ModeSpan, ...] = ()
    if "MODE" in cols and len(cols["MODE"]):
        mc = cols["MODE"]
        table = _AP_MODE_MAPS.get(firmware, mavutil.mode_mapping_acm)  # number -> name
        names = [table.get(int(v), f"Mode({int(v)})") for v in mc.fields["Mode"].tolist()]
        modes = tuple(ModeSpan(str(a), b, c) for a, b, c in runs(names, mc.t_s - t0, dur))
    arms: tuple[ArmSpan, ...] = ()
    if "ARM" in cols and len(cols["ARM"]):
        ac = cols["ARM"]
        arms = tuple(ArmSpan(bool(a), b, c) for a, b, c in
                     runs([bool(v) for v in ac.fields["ArmState"].tolist()], ac.t_s - t0, dur))
    return FlightSummary(
        path=log.path, format="dataflash", t0_unix_s=None, duration_s=dur,
        n_messages=sum(len(c) for c in cols.values()), vehicle=vehicle, modes=modes,
        arming=arms, rates=message_rates(cols, dur), links=(), damage=None, setpoints=None,
        statustexts=(), ibvs=None)


def summarize_ulog(log: FlightLog) -> FlightSummary:
    t0, t1 = _span(log)
    dur = t1 - t0
    cols = log.columns
    vtype = "UNKNOWN"
    modes: tuple[ModeSpan, ...] = ()
    arms: tuple[ArmSpan, ...] = ()
    if "vehicle_status" in cols and len(cols["vehicle_status"]):
        vs = cols["vehicle_status"]
        t = vs.t_s - t0
        if "vehicle_type" in vs.fields:
            vtype = PX4_VEHICLE_TYPES.get(int(vs.fields["vehicle_type"][-1]), "UNKNOWN")
        navs = [PX4_NAV_STATES.get(int(v), f"NAV_STATE({int(v)})")
                for v in vs.fields["nav_state"].tolist()]
        modes = tuple(ModeSpan(str(a), b, c) for a, b, c in runs(navs, t, dur))
        armed = (np.asarray(vs.fields["arming_state"]) == PX4_ARMED).tolist()
        arms = tuple(ArmSpan(bool(a), b, c) for a, b, c in runs(list(armed), t, dur))
    return FlightSummary(
        path=log.path, format="ulog", t0_unix_s=None, duration_s=dur,
        n_messages=sum(len(c) for c in cols.values()),
        vehicle=Vehicle(0, 0, "PX4", vtype, 12, -1), modes=modes, arming=arms,
        rates=message_rates(cols, dur), links=(), damage=None, setpoints=None,
        statustexts=(), ibvs=None)
