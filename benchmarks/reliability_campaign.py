"""The whole reliability campaign of docs/reliability.md in one command: the fault matrix
(rewrites docs/fault_matrix.md and docs/fault_matrix.json: rows, bounds from the
requirement, measured figures, known hazards), the fuzzing campaign (10^5 cases per
receive path and 12 engaged flights, ~8 min) and the SIGKILL / disk campaign (25 kills,
~5 min), one after the other (the flights never overlap). Exit 0 only if all three pass
(a known hazard of the matrix is a failure: it is reported, not bounded away).

    flock /tmp/loopback.lock .venv/bin/python -m benchmarks.reliability_campaign
    flock /tmp/loopback.lock .venv/bin/python -m benchmarks.reliability_campaign --matrix-only

The matrix flies in lockstep (``--lockstep`` on both processes) but for its real-time
rows; ``--realtime`` flies every row in real time.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=100_000, help="fuzz cases per path")
    ap.add_argument("--kills", type=int, default=25)
    ap.add_argument("--out", "--table", dest="table",
                    default=str(ROOT / "docs" / "fault_matrix.md"), help="the matrix's table")
    ap.add_argument("--json", default=str(ROOT / "docs" / "fault_matrix.json"),
                    help="the matrix's measured figures")
    ap.add_argument("--matrix-only", action="store_true", help="only the fault matrix")
    ap.add_argument("--realtime", action="store_true",
                    help="the fault matrix in real time (default: lockstep)")
    a = ap.parse_args()
    py = sys.executable
    matrix = [py, "-m", "tests.fault_matrix", "--out", a.table, "--json", a.json,
              *([] if a.realtime else ["--lockstep"])]
    steps = [
        ("fault matrix", matrix),
        ("fuzzing", [py, "-m", "benchmarks.fuzz_campaign", "--cases", str(a.cases),
                     "--engaged", "3"]),
        ("SIGKILL and disks", [py, "-m", "benchmarks.kill_campaign", "--kills",
                               str(a.kills)]),
    ]
    results = []
    for name, cmd in steps[:1] if a.matrix_only else steps:
        t0 = time.monotonic()
        print(f"reliability campaign: {name}: {' '.join(cmd[1:])}", flush=True)
        rc = subprocess.call(cmd, cwd=ROOT)
        results.append((name, rc, time.monotonic() - t0))
    for name, rc, dt in results:
        print(f"reliability campaign: {name}: {'PASS' if rc == 0 else f'FAIL (exit {rc})'} "
              f"in {dt / 60:.1f} min")
    return 0 if all(rc == 0 for _, rc, _ in results) else 1


if __name__ == "__main__":
    sys.exit(main())
