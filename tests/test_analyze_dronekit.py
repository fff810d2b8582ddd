"""`analyze` on a real ArduCopter flight recorded by a ground station (with corrupt bytes):
modes, duration and per-type message counts agree with pymavlink's own tlog reading
(``mavutil.mavlink_connection`` + ``recv_match`` loop, ``flightmode`` after each vehicle
HEARTBEAT)."""

from __future__ import annotations

import itertools
from collections import Counter
from pathlib import Path

import pytest
from pymavlink import mavutil

from companion.logs.analyze_load import analyze_log

LOG = Path(__file__).resolve().parents[2] / "shared" / "data" / "dronekit_flight.tlog"
if not LOG.is_file():
    LOG = Path("/work/shared/data/dronekit_flight.tlog")


@pytest.fixture(scope="module")
def reference() -> dict[str, object]:
    if not LOG.is_file():
        pytest.skip(f"shared flight log {LOG} not present")
    m = mavutil.mavlink_connection(str(LOG), dialect="ardupilotmega")
    counts: Counter[str] = Counter()
    modes: list[str] = []
    seqs: dict[tuple[int, int], list[int]] = {}
    t_first = t_last = None
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        counts[msg.get_type()] += 1
        if msg.get_type() == "BAD_DATA":
            continue
        seqs.setdefault((msg.get_srcSystem(), msg.get_srcComponent()), []).append(msg.get_seq())
        t_first = msg._timestamp if t_first is None else t_first
        t_last = msg._timestamp
        if (msg.get_type() == "HEARTBEAT" and m.probably_vehicle_heartbeat(msg)
                and (not modes or modes[-1] != m.flightmode)):
            modes.append(m.flightmode)
    return {"counts": counts, "modes": modes, "duration": t_last - t_first,
            "seqs": seqs}


def test_modes_duration_and_rates_agree_with_pymavlink(reference: dict[str, object]) -> None:
    s = analyze_log(LOG).summary
    ref_counts: Counter[str] = reference["counts"]  # type: ignore[assignment]
    # same mode sequence (9 changes of mode in this flight)
    assert list(s.mode_sequence) == reference["modes"]
    assert s.mode_sequence == ("STABILIZE", "LOITER", "AUTO", "LOITER", "STABILIZE", "LOITER",
                               "STABILIZE", "RTL", "STABILIZE")
    # duration within 1 s (it is equal: same first and last timestamps)
    assert abs(s.duration_s - reference["duration"]) < 1.0  # type: ignore[operator]
    assert abs(s.duration_s - 1377.03) < 0.01
    # per-type counts equal; pymavlink's BAD_DATA are our CRC errors (1314 packets,
    # all msgid 142) -- the only difference
    ours = {r.name: r.count for r in s.rates}
    bad = ref_counts.pop("BAD_DATA", 0)
    assert ours == dict(ref_counts)
    assert s.damage is not None and s.damage.crc_errors == bad == 1314
    assert s.damage.truncated == 1  # the file ends inside a record
    # rates follow: count / duration
    att = s.rate("ATTITUDE")
    assert att.count == 2829 and abs(att.rate_hz - 2829 / s.duration_s) < 1e-9
    assert s.vehicle is not None
    assert (s.vehicle.autopilot, s.vehicle.vehicle_type) == ("ARDUPILOTMEGA", "QUADROTOR")
    assert (s.vehicle.sysid, s.vehicle.compid) == (1, 1)
    # arming: the vehicle armed 7 times; no setpoint stream in a GCS-flown log
    assert sum(a.armed for a in s.arming) == 7 and s.setpoints is None
    # link quality: the corrupt packets claim the GCS (255/0); the vehicle lost 450 of
    # 71427 sequence numbers. Reference: the same gap rule applied to the sequence numbers
    # of pymavlink's decoded messages, per source. (pymavlink's own ``mav_loss`` counter,
    # 3267 here, is not comparable: its ``mav_count`` already jumps by 34 at the first
    # message returned, and it counts a repeated seq as 255 lost, hence skips the SiK
    # radio 51/68, whose RADIO and RADIO_STATUS share one seq: 1370 duplicates.)
    lq = {(q.sysid, q.compid): q for q in s.links}
    assert lq[(255, 0)].crc_errors == 1314 and lq[(1, 1)].lost == 450
    assert lq[(51, 68)].duplicates == 1370
    seqs: dict[tuple[int, int], list[int]] = reference["seqs"]  # type: ignore[assignment]
    assert set(lq) == set(seqs)
    for src, sq in seqs.items():
        d = [(b - a) & 0xFF for a, b in itertools.pairwise(sq)]
        assert lq[src].received == len(sq)
        assert lq[src].lost == sum(x - 1 for x in d if x), src
        assert lq[src].duplicates == d.count(0), src
