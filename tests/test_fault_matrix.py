"""The CI subset of the fault matrix (tests/fault_matrix.py; the full matrix, its table
and figures, docs/fault_matrix.md and .json: `python -m benchmarks.reliability_campaign
--matrix-only`), and the matrix's own machinery (the report's hazards, the CPU starver).

The rows marked ``ci`` in tests/fault_matrix_rows.py, each one loopback flight at the
product's daemon settings, in lockstep once ``sim-bridge serve --lockstep`` exists (the
same flight on a loaded machine), with every bound of the row asserted. Three rows that
pass in docs/fault_matrix.md (a known hazard cannot be a green test), chosen not to
repeat tests/test_daemon_loopback.py (occlusion, PX4 link outage, the pilot's mode
switch) or tests/test_data_safety_flight.py (SIGKILL and a passive restart): a 2 s camera
freeze with stuck timestamps (the frame-age failsafe, PX4), a 1.5 s link outage on
ArduPilot (the 0.2 s stale limit, BRAKE when the link returns) and a hover throttle
given 20 % too low (the sink monitor on VFR_HUD; before it the vehicle reached the
ground). A mis-set MOT_THST_HOVER is flown in CI by tests/test_daemon_loopback.py."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.fault_matrix import CI_LOCKSTEP, Check, Result, run_row, slug
from tests.fault_matrix_doc import table
from tests.fault_matrix_rows import ROWS, Row, Starve
from tests.starve import Starver

CI_ROWS = [r for r in ROWS if r.ci]


@pytest.mark.slow
@pytest.mark.parametrize("row", CI_ROWS, ids=[slug(r) for r in CI_ROWS])
def test_fault_matrix_row(row: Row, tmp_path: Path) -> None:
    r = run_row(row, tmp_path, lockstep=CI_LOCKSTEP)
    assert r.passed, f"{row.name} ({row.flavour}): {r.status}: {r.failures()}\n" \
        f"measured: {r.measured}"


def test_a_row_over_its_bound_is_a_known_hazard_with_its_figure() -> None:
    """The table lists a row over a bound as a hazard, with the measured value and the
    bound, in the "Known hazards" section; a void check (a measurement problem) is not a
    hazard; the requirement's text is in the report."""
    ok = Result(ROWS[0], (Check("react", True, value=0.21, bound=0.3),), "fine", 1.0, "")
    bad = Result(ROWS[1], (Check("excursion", False, "0.734 m > 0.5 m", 0.734, 0.5),),
                 "FAILSAFE +0.21 s; excursion 0.734 m", 1.0, "")
    void = Result(ROWS[2], (Check("emulator real-time factor >= 0.9", False, "0.7",
                                  void=True),), "slow", 1.0, "")
    assert (ok.status, bad.status, void.status) == ("pass", "hazard", "void")
    md = table([ok, bad, void], 60.0, "cmd")
    hz = md[md.index("## Known hazards"):md.index("## Void rows")]
    assert "Row 2, link outage 1.5 s (px4)" in hz and "0.734 m > 0.5 m" in hz
    assert "Row 1" not in hz and "Row 3" not in hz
    assert "**1 / 3 rows pass, 1 known hazards**, 1 void" in md
    assert "FS_SINK_M" in md  # the requirement, from the rows module
    assert bad.as_json()["checks"][0] == {"name": "excursion", "ok": False, "value": 0.734,
                                          "bound": 0.5, "detail": "0.734 m > 0.5 m",
                                          "void": False}


def test_starver_stops_the_process_in_its_duty_cycle_and_lets_it_go() -> None:
    """60 ms of every 200 ms for 1 s: 5 stalls (+-1 for the thread's start), 0.3 s
    stopped (+-0.1 s: sleep granularity on a loaded machine); the process runs after."""
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"], text=True)
    try:
        s = Starver(p, Starve(stop_s=0.06, period_s=0.2))
        time.sleep(1.0)
        s.release()
        f = s.figures()
        assert 4 <= f["stalls"] <= 6, f
        assert f["stopped_s"] == pytest.approx(0.06 * f["stalls"], abs=0.1)
        state = Path(f"/proc/{p.pid}/stat").read_text().split(") ")[1].split()[0]
        assert state != "T", "left stopped"
    finally:
        p.kill()
        p.wait()
