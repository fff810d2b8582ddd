"""A CPU quota for one process (sim_bridge.cpu_quota; `sim-bridge loopback
--daemon-cpu-quota`): a busy process held to a quarter of a core gets a quarter of a
core. Needs root and a writable cgroup cpu controller; skipped otherwise, with the
reason."""

from __future__ import annotations

import subprocess
import sys

import pytest

from sim_bridge.cpu_quota import CpuQuota, CpuQuotaError

BUSY = """
import os, sys, time
sys.stdin.readline()  # moved into the cgroup before it starts spinning
t = time.monotonic()
c = os.times()
while time.monotonic() - t < 2.0:
    pass
e = os.times()
print(e.user + e.system - c.user - c.system, time.monotonic() - t)
"""


def quota_or_skip(fraction: float) -> CpuQuota:
    try:
        return CpuQuota.create(fraction)
    except CpuQuotaError as exc:
        pytest.skip(f"no CPU quota here: {exc}")


def test_a_busy_process_held_to_a_quarter_core_gets_a_quarter_core():
    q = quota_or_skip(0.25)
    try:
        p = subprocess.Popen([sys.executable, "-c", BUSY], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
        q.add(p.pid)
        out, _ = p.communicate("go\n", timeout=60)
        cpu_s, wall_s = (float(x) for x in out.split())
        st = q.stats()
    finally:
        q.close()
    # CFS bandwidth: 25 ms per 100 ms period; a spinning loop uses all of it on an idle
    # machine. Upper bound: the quota plus one period of slack; lower: half of it (a
    # loaded test machine may not even give it its quarter)
    assert cpu_s <= 0.25 * wall_s + 0.1, (cpu_s, wall_s)
    assert cpu_s >= 0.125 * wall_s, (cpu_s, wall_s)
    # it hit the quota in most periods (on a loaded machine it also waits for a core,
    # which is not throttling: no bound on the throttled time)
    assert st.throttled_periods >= 0.5 * st.periods and st.throttled_s > 0.0
    assert not q.path.exists()  # removed on close


def test_a_quota_out_of_range_is_refused():
    with pytest.raises(ValueError, match=r"want 0\.01"):
        CpuQuota.create(0.0)
