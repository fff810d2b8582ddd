"""`companion analyze` on a tlog written by a real `sim-bridge serve --tlog` run (PX4 flavour,
real UDP): a pymavlink client streams SET_ATTITUDE_TARGET at 50 Hz, switches to OFFBOARD,
stops streaming for 2 s (PX4's offboard loss, COM_OF_LOSS_T = 1 s: COM_OBL_RC_ACT 0,
POSCTL, which without RC descends; PX4 sends no STATUSTEXT on this link), then streams
again for 0.6 s. The emulator runs in lockstep and the script drives simulated time
(``tests.lockstep_client``): the stream is exactly 50 Hz in the autopilot's clock on an
idle or a loaded machine (``--speed 1``: simulated time never runs ahead of the wall
clock, so the tlog's wall stamps follow it; analyze re-stamps them in the autopilot's
clock where they do not)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from companion.logs.analyze_load import analyze_log
from companion.logs.reader import read_tlog
from tests.emulator_helpers import client, served
from tests.lockstep_client import Lockstep
from tests.test_analyze_cli import run_cli

RATE_HZ = 50.0
GAP_S = 2.0


def _stream(ls: Lockstep, sim_s: float) -> int:
    """Hover setpoints (rates 0, throttle 0.39) every 1/50 simulated s for ``sim_s``."""
    n = round(sim_s * RATE_HZ)
    for _ in range(n):
        ls.c.mav.set_attitude_target_send(0, 1, 1, 128, [1.0, 0.0, 0.0, 0.0],
                                          0.0, 0.0, 0.0, 0.39)
        ls.advance(1.0 / RATE_HZ)
    return n


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, float]]:
    tmp = tmp_path_factory.mktemp("emu")
    tlog = tmp / "serve.tlog"
    with served(tmp, "--tlog", str(tlog), "--lockstep", speed=0.0) as s:
        ls = Lockstep(client(s))
        ls.start()
        n1 = _stream(ls, 1.5)
        ack = ls.command(176, 1.0, 6.0, 0.0)  # MAV_CMD_DO_SET_MODE custom OFFBOARD
        assert ack is not None and ack.result == 0, ack
        n2 = _stream(ls, 1.0)
        ls.advance(GAP_S)
        n3 = _stream(ls, 0.6)
        status = s.stop()
    assert status["mode"] != "OFFBOARD"
    return tlog, {"sent": float(n1 + n2 + n3)}


def test_setpoint_rate_gap_and_failsafe(flight: tuple[Path, dict[str, float]]) -> None:
    tlog, info = flight
    s = analyze_log(tlog).summary
    assert s.vehicle is not None and s.vehicle.autopilot == "PX4"
    assert s.vehicle.vehicle_type == "QUADROTOR"
    sp = s.setpoints
    assert sp is not None and (sp.sysid, sp.compid) == (255, 190)
    assert sp.count == info["sent"]  # loopback UDP: every setpoint logged
    assert abs(sp.rate_hz - RATE_HZ) < 2.5, sp  # nominal rate from the median interval
    assert abs(sp.mean_rate_hz - RATE_HZ) < 5.0, sp
    # the 2 s pause is the one long gap (a loaded machine may add sub-second hiccups of
    # the client's loop; none seen when idle)
    long = [g for g in sp.gaps if g.duration_s > 0.5]
    assert len(long) == 1 and len(sp.gaps) <= 3, sp.gaps
    assert abs(long[0].duration_s - GAP_S) < 0.3, sp.gaps
    # the mode timeline: Hold -> OFFBOARD -> Position (offboard loss after COM_OF_LOSS_T)
    assert s.mode_sequence == ("LOITER", "OFFBOARD", "POSCTL")  # pymavlink's names
    land = s.modes[-1]
    t_gap = long[0].t_start_s
    assert 0.9 <= land.t_start_s - t_gap <= 1.5, (land, t_gap)  # COM_OF_LOSS_T 1 s + latency
    assert not any(t.sysid == 1 for t in s.statustexts)  # PX4: no STATUSTEXT
    assert s.damage is not None and s.damage.crc_errors == 0 and s.damage.garbage_bytes == 0
    lq = {(q.sysid, q.compid): q for q in s.links}
    assert lq[(1, 1)].lost == 0 and lq[(255, 190)].lost == 0
    # ATTITUDE at PX4's default 100 Hz (the emulator's stream)
    assert abs(s.rate("ATTITUDE").active_rate_hz - 100.0) < 10.0


def test_report_shows_gap_and_failsafe(flight: tuple[Path, dict[str, float]],
                                       tmp_path: Path) -> None:
    tlog, _ = flight
    out = tmp_path / "out"
    assert run_cli([str(tlog), "--out", str(out), "--json",
                    "--csv", "SET_ATTITUDE_TARGET.body_roll_rate,thrust"]) == 0
    page = (out / "report.html").read_text()
    assert "OFFBOARD" in page and "POSCTL" in page and "Setpoint stream" in page
    m = json.loads((out / "metrics.json").read_text())
    assert abs(m["setpoints"]["rate_hz"] - RATE_HZ) < 2.5
    assert len([g for g in m["setpoints"]["gaps"] if g["duration_s"] > 0.5]) == 1
    assert m["failsafe_events"] == []  # PX4 sent no text; the mode timeline shows it
    sp = read_tlog(tlog, ["SET_ATTITUDE_TARGET"])["SET_ATTITUDE_TARGET"]
    rows = np.genfromtxt(out / "SET_ATTITUDE_TARGET.csv", delimiter=",", names=True)
    assert np.array_equal(rows["thrust"].astype(np.float32), sp.fields["thrust"])
    # the times are the analysis' (re-stamped in the autopilot's clock if it ran at
    # another rate than the log's)
    t_an = analyze_log(tlog).tlog.columns["SET_ATTITUDE_TARGET"].t_s  # type: ignore[union-attr]
    assert np.array_equal(rows["t_s"], t_an)
