"""The engaged fuzz target in CI (one seed, ~20 s real time; run under
``flock /tmp/loopback.lock``): the servoing daemon gets 2 s of invalid ATTITUDE angles,
times, gyro rates and camera frames (half of each hit), and every check of
:mod:`tests.fuzz_engaged` runs, none skipped, and passes: it must recover or fail safe.
Plausible wrong values (which it cannot tell from genuine ones, and which can leave it
oscillating: a known hazard) are the campaign's. The campaign is
``benchmarks/fuzz_campaign.py --engaged N`` (docs/reliability.md)."""

from __future__ import annotations

from pathlib import Path

from tests import fuzz_engaged as fe


def test_the_servoing_daemon_survives_fuzzed_attitude_gyro_and_frames(tmp_path: Path) -> None:
    r = fe.fly(tmp_path, seed=1, bursts=(("all", 0.5),), burst_s=2.0, plausible=False)
    s = r.summary()
    assert not r.failures, (r.failures[:10], r.outcomes, r.stdout[-3000:])
    # nothing skipped: the burst came while the daemon servoed, and was judged
    assert s["checks_skipped"] == 0, (s, r.stdout[-3000:])
    assert r.run["recovery"] == 1 and r.run["alive"] == 1 and r.run["exit"] == 1, s
    # the fuzz reached the law: >= 20 law steps (0.4 s at 50 Hz) on fuzzed input before
    # it recovered or failed safe (both seen with this seed: the plausible wrong attitudes
    # can drive |delta1| past the 2.5 monitor), and every law input and setpoint was checked
    assert r.law_inputs_in_bursts >= 20, s
    assert r.run["law_input"] == r.law_inputs and r.run["setpoint"] == r.setpoints >= 80, s
    # what was fuzzed (2 s at 100 Hz ATTITUDE, 30 Hz frames, half of each hit): some 100
    # ATTITUDE mutations (4/5 of them invalid, 1/5 reordered), 30 bad frames
    assert r.delivered["invalid"] >= 40 and r.delivered["valid"] == 0, s
    assert sum(r.fuzzed.values()) >= 60, s
    assert sum(v for k, v in r.frames.items() if k != "genuine") >= 15, s
