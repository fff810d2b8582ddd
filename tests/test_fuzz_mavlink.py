"""MAVLink fuzzing, the CI subset (docs/reliability.md, "Fuzzing"): seeded random and
mutated byte streams into the daemon's receive path (MavlinkLink.recv + Daemon._handle +
the tick) and the emulator's (Serve._receive: parse, signature filter, personality),
MAVLink 1 and 2, signed and unsigned, in-process and over real UDP sockets.

The full campaign (10^5 cases per receive path) is `benchmarks/fuzz_campaign.py`."""

from __future__ import annotations

import contextlib
import io
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.link.clock import JUMP_TOL_S, ClockMap
from tests import fuzz_daemon, fuzz_emulator

DAEMON = [("px4", False, "command", "measure"), ("ardupilot", True, "rc", "param")]
EMULATOR = [("px4", False), ("px4", True), ("ardupilot", False), ("ardupilot", True)]


@pytest.mark.parametrize(("flavour", "signed", "engage", "hover"), DAEMON)
def test_daemon_receive_path(tmp_path: Path, flavour: str, signed: bool, engage: str,
                             hover: str) -> None:
    t = fuzz_daemon.DaemonTarget(tmp_path, flavour, signed, engage, hover)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            s = fuzz_daemon.run(t, 800, seed=7)
    finally:
        t.close()
    assert s.cases == 800 and s.accepted > 3000 and s.bad_data > 500
    assert s.signature_rejects > 50 if signed else s.signature_rejects == 0
    assert t.d.bad_values > 0  # nasty values were met and dropped
    # the recovery check ran after most cases (skipped while the parser resynchronises)
    assert s.recovery_checks + s.recovery_skipped == 800 and s.recovery_checks >= 600, s


def test_daemon_receive_path_over_udp(tmp_path: Path) -> None:
    t = fuzz_daemon.DaemonTarget(tmp_path, "px4", signed=True, use_socket=True)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            s = fuzz_daemon.run(t, 250, seed=8)
    finally:
        t.close()
    assert s.cases == 250 and s.accepted > 1000 and s.bad_data > 100
    assert s.recovery_checks + s.recovery_skipped == 250 and s.recovery_checks >= 180, s


@pytest.mark.parametrize(("flavour", "signed"), EMULATOR)
def test_emulator_receive_path(tmp_path: Path, flavour: str, signed: bool) -> None:
    t = fuzz_emulator.EmulatorTarget(tmp_path, flavour, signed)
    try:
        s = fuzz_emulator.run(t, 600, seed=9)
    finally:
        t.close()
    c = t.p.counters
    assert s.cases == 600 and s.bad_data > 500 and c.commands > 50
    assert s.signature_rejects > 100 if signed else s.signature_rejects == 0
    assert c.nan_setpoints + c.rejected_setpoints + c.bad_params > 0


def test_emulator_receive_path_over_udp(tmp_path: Path) -> None:
    t = fuzz_emulator.EmulatorTarget(tmp_path, "px4", signed=False, use_socket=True)
    try:
        s = fuzz_emulator.run(t, 250, seed=10)
    finally:
        t.close()
    assert s.cases == 250 and s.bad_data > 100 and t.p.counters.packets_in > 200


FAR = st.one_of(st.floats(JUMP_TOL_S + 0.01, 1e12), st.floats(-1e12, -1.02),
                st.sampled_from([math.nan, math.inf, -math.inf]))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.floats(0.001, 0.5), FAR), min_size=1, max_size=30))
def test_a_lie_among_genuine_times_never_moves_the_clock(lies: list[tuple[float, float]]
                                                         ) -> None:
    """Genuine samples with lies in between (offsets from the genuine time of more than
    JUMP_TOL_S ahead or 1 s back, non-finite): every lie is refused and counted, every
    genuine sample taken, the map keeps the genuine time."""
    c, local = ClockMap(), 0.0
    for _ in range(20):
        c, _ = c.add_checked(local, 50.0 + local)
        local += 0.01
    for gap, off in lies:
        c, ok = c.add_checked(local, 50.0 + local + off)
        assert not ok
        local += gap
        c, ok = c.add_checked(local, 50.0 + local)
        assert ok and abs(c.boot_at(local) - (50.0 + local)) < 1e-6
    assert c.rejected == len(lies) and c.resets == 0
