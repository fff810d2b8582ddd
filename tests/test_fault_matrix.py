"""The CI subset of the fault matrix (tests/fault_matrix.py; the full matrix and its
table, docs/fault_matrix.md: `python -m tests.fault_matrix --out docs/fault_matrix.md`).

The rows marked ``ci`` in tests/fault_matrix_rows.py, each one loopback flight with
every expectation of the row asserted. Chosen not to repeat tests/test_daemon_loopback.py
(which covers the occlusion and link-outage failsafes and the pilot's mode switch) or
tests/test_data_safety_flight.py (SIGKILL and a passive restart): 30 % packet loss (the
attitude-rate monitor) and a 2 s camera freeze with stuck timestamps (the frame-age
failsafe). A mis-set hover thrust is flown in CI by
tests/test_daemon_loopback.py (ArduPilot with MOT_THST_HOVER off)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.fault_matrix import run_row, slug
from tests.fault_matrix_rows import ROWS, Row

CI_ROWS = [r for r in ROWS if r.ci]


@pytest.mark.slow
@pytest.mark.parametrize("row", CI_ROWS, ids=[slug(r) for r in CI_ROWS])
def test_fault_matrix_row(row: Row, tmp_path: Path) -> None:
    r = run_row(row, tmp_path)
    assert r.passed, f"{row.name} ({row.flavour}): {r.failures()}\nmeasured: {r.measured}"
