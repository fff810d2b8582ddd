"""``benchmarks/bench_scenes.py``'s options (sim_bridge.scenes.bench_main): a wrong
``--attitude-bias-deg`` or ``--set`` is refused by name before any row flies, and both
reach the rows that do fly."""

from __future__ import annotations

import math

import pytest

from sim_bridge.scenes import bench_main

ROW = "forward 1 m square, set point 1.5 m"


@pytest.mark.parametrize("args,says", [
    (["--attitude-bias-deg", "1,2"], "--attitude-bias-deg needs ROLL,PITCH,YAW"),
    (["--attitude-bias-deg", "a,b,c"], "--attitude-bias-deg needs ROLL,PITCH,YAW"),
    (["--attitude-bias-deg", "nan,0,0"], "--attitude-bias-deg needs ROLL,PITCH,YAW"),
    (["--set", "heading.tilt_gain_1_s"], "--set needs KEY=VALUE"),
    (["--set", "heading.nope=1"], "controller.heading.nope: unknown key"),
    (["--set", "heading.tilt_offset_prior_deg=-1"], "tilt_offset_prior_deg must be in"),
])
def test_a_wrong_option_is_refused_by_name_before_a_row_flies(args, says, capsys) -> None:
    with pytest.raises(SystemExit) as e:
        bench_main(["--only", ROW, *args])
    err = capsys.readouterr().err
    assert e.value.code == 2 and says in err
    assert "PASS" not in err and "FAIL" not in err  # no row's progress line


def test_the_bias_and_the_key_reach_the_row(capsys) -> None:
    """The autopilot's yaw 3 deg off and ``--set heading.source=autopilot`` (the paper's
    frame): the 1.5 m row ends about 1.5 m x sin(3 deg) = 0.079 m from its set point, the
    goal turned about the target, with no failsafe (measured 0.086 m; 0.03 m either side,
    because the rotated image's equilibrium is a rotation about the target only to first
    order; the compass-free default holds the same row at 0.0025 m, and the autopilot's
    frame with no yaw error at 0.0002 m)."""
    code = bench_main(["--only", ROW, "--attitude-bias-deg", "0,0,3",
                       "--set", "heading.source=autopilot"])
    out = capsys.readouterr().out
    assert code == 1
    assert "sensing.attitude_bias_deg: [0.0, 0.0, 3.0]" in out
    assert "controller.heading.source: autopilot" in out
    row = next(line for line in out.splitlines() if line.startswith(f"| {ROW} |"))
    cells = [c.strip() for c in row.split("|")]
    assert cells[7] == "none"  # no failsafe
    assert float(cells[6]) == pytest.approx(1.5 * math.sin(math.radians(3.0)), abs=0.03)
