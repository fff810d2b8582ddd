"""MAVSDK (4.x native binding) accepts `sim-bridge serve` as a PX4 multicopter and its
canonical offboard flow works as on PX4 (connect, arm, ``set_attitude_rate`` then
``offboard.start()`` at once: one setpoint within COM_OF_LOSS_T is enough, issue 10):
real processes, real UDP on loopback."""

from __future__ import annotations

import asyncio
import csv
import time
from pathlib import Path

# mavsdk is a required dependency (pyproject.toml): imported plainly, so a broken install
# is a collection error naming it, never a skipped claim (tests/test_dependencies.py)
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.info import InfoAsync
from mavsdk.asyncio.plugins.offboard import AttitudeRate, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from tests.emulator_helpers import served

HOVER = 0.365  # true hover throttle of the built-in PX4-flavour vehicle


async def _session(port: int) -> dict[str, object]:
    res: dict[str, object] = {}
    cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=20.0)
        assert system is not None, "MAVSDK found no autopilot"
        res["autopilot"] = await system.autopilot_type()
        res["vehicle"] = await system.vehicle_type()
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        res["version"] = await InfoAsync(system).get_version()
        n, t0 = 0, time.monotonic()
        async for _ in tel.subscribe_attitude_euler():
            n += 1
            if time.monotonic() - t0 >= 2.0:
                break
        res["euler_hz"] = n / (time.monotonic() - t0)
        await act.arm()
        await off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, HOVER))
        await off.start()  # at once, as MAVSDK's examples do (raises OffboardError if denied)
        res["started"] = True
        async for fm in tel.subscribe_flight_mode():
            if fm == FlightMode.OFFBOARD:
                res["flight_mode"] = fm
                break
        a0 = None
        async for a in tel.subscribe_attitude_euler():
            a0 = a
            break
        assert a0 is not None
        yaw_rate_deg_s = 30.0
        await off.set_attitude_rate(AttitudeRate(0.0, 0.0, yaw_rate_deg_s, HOVER))
        t0 = time.monotonic()
        await asyncio.sleep(2.0)
        a1 = None
        async for a in tel.subscribe_attitude_euler():
            a1 = a
            break
        assert a1 is not None
        res["yaw_rate_measured"] = (((a1.yaw_deg - a0.yaw_deg + 180.0) % 360.0 - 180.0)
                                    / ((a1.timestamp_us - a0.timestamp_us) * 1e-6))
        res["yaw_rate_cmd"] = yaw_rate_deg_s
        res["roll_pitch_max"] = max(abs(a1.roll_deg), abs(a1.pitch_deg))
        del t0
        await off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, HOVER))
        await asyncio.sleep(0.3)
    return res


def test_mavsdk_sees_px4_multicopter_and_flies_offboard(tmp_path: Path) -> None:
    with served(tmp_path, flavour="px4") as s:
        port = int(s.url.rsplit(":", 1)[1])
        res = asyncio.run(asyncio.wait_for(_session(port), 60.0))
        st = s.stop()
    assert res["autopilot"] == Autopilot.PX4
    assert res["vehicle"] == Vehicle.MULTICOPTER
    assert res["version"].flight_sw_major == 1  # type: ignore[attr-defined]
    assert res["euler_hz"] >= 50.0, res["euler_hz"]  # ATTITUDE 100 Hz + ATTITUDE_QUATERNION 50
    assert res["started"] and res["flight_mode"] == FlightMode.OFFBOARD
    # the emulated attitude follows the commanded yaw rate (30 deg/s) within 10 %
    assert abs(res["yaw_rate_measured"] - 30.0) < 3.0, res  # type: ignore[operator]
    assert res["roll_pitch_max"] < 1.0  # type: ignore[operator]
    assert st["counters"]["setpoints_accepted"] > 20
    assert "OFFBOARD" in [m for _, m in st["mode_log"]]
    # ground truth agrees: the true yaw advanced at the commanded rate while in OFFBOARD
    rows = list(csv.DictReader(s.truth_path.open()))
    yaw = [(float(r["t_s"]), float(r["r_rad_s"])) for r in rows if r["mode"] == "OFFBOARD"]
    peak = max(r for _, r in yaw)
    assert abs(peak - 0.5236) < 0.05, peak  # 30 deg/s in rad/s
