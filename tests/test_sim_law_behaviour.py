"""Closed-loop behaviour of the law's extensions: the yaw loop, saturation without
wind-up, and the law's rate (the states integrate at every tick from 20 to 200 Hz)."""

from __future__ import annotations

import os

import numpy as np
import pytest
import yaml

from sim_bridge.sim_metrics import position_error
from sim_bridge.simulate import load_scenario, run

PAPER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "configs", "paper.yaml")


def paper(**edits) -> dict:
    with open(PAPER, encoding="utf-8") as fh:
        d = yaml.safe_load(fh)
    for dotted, v in edits.items():
        node = d
        *path, last = dotted.split(".")
        for p in path:
            node = node[p]
        node[last] = v
    return d


def test_yaw_loop_turns_to_face_the_target():
    """Start yawed 20 deg away from facing the target: the yaw loop (gain 1 1/s) brings
    the heading within 0.5 deg while the position converges."""
    res = run(load_scenario(paper(**{"initial.euler_deg": [0.0, 0.0, 20.0]})),
              duration_s=60.0)
    yaw = np.degrees(res.euler_rad[:, 2])
    assert yaw[0] == pytest.approx(20.0, abs=1e-6)
    t5 = np.searchsorted(res.t_s, 5.0)
    assert abs(yaw[t5]) < 0.2 * 20.0  # ~e^-5 of it is left after 5 s at 1 1/s, with limits
    assert np.abs(yaw[res.t_s > 20.0]).max() < 0.5
    assert position_error(res)[-1] < 0.25


def test_saturation_freezes_adaptation_and_does_not_wind_up():
    """Rates limited to 0.03 rad/s (the unconstrained law asks for up to 0.074): the
    commands saturate early; while they do, a^ and rho^ do not move, T stays inside its
    limits, and the run still converges (no wind-up of the filter or of T).

    100 s are flown (not the scenario's 150 s): the saturation is over after 0.5 s, and
    the error is 0.030 m at 100 s (measured; 0.20 m at 60 s, 0.079 m at 80 s), so the
    0.1 m bound at the end of the run is passed with a margin of 3, while a wound-up
    state would leave the vehicle far off (or flying away) by then."""
    res = run(load_scenario(paper(**{"controller.limits.rate_max_rad_s": 0.03})),
              duration_s=100.0)
    sat = res.saturated.astype(bool)
    assert sat[:200].sum() >= 10 and not sat[-500:].any()  # measured: 25 ticks (0.5 s)
    d_a = np.diff(res.a_hat)
    d_rho = np.diff(res.rho_hat)
    assert np.all(d_a[sat[:-1]] == 0.0) and np.all(d_rho[sat[:-1]] == 0.0)
    assert np.abs(d_a[~sat[:-1]]).max() > 0.0  # it does adapt when not saturated
    law = res.omega_sp_B_rad_s - res.tracking_corr_B_rad_s  # the law's own command
    assert np.linalg.norm(law[:, :2], axis=1).max() <= 0.03 + 1e-12
    hover = 5.0 * 9.81
    assert 0.2 * hover - 1e-9 <= res.thrust_sp_N.min() and res.thrust_sp_N.max() <= 2 * hover
    assert position_error(res)[-1] < 0.1


# The rate comparison flies 30 s of the paper's run: the trajectories differ most at
# 9.1 s, while the vehicle moves fastest (measured: 8.2 mm at 20 Hz, 4.1 mm at 200 Hz;
# the largest difference over 60 s is the same), and the difference only shrinks after.
RATE_RUN_S = 30.0


def _rate_traj(hz: float) -> tuple[np.ndarray, np.ndarray]:
    d = paper(**{"controller.rate_hz": hz, "sensing.camera_rate_hz": hz})
    r = run(load_scenario(d), duration_s=RATE_RUN_S)
    return r.t_s, r.p_W_m


@pytest.fixture(scope="module")
def traj_50_hz() -> tuple[np.ndarray, np.ndarray]:
    """The 50 Hz reference, flown once for both comparisons."""
    return _rate_traj(50.0)


@pytest.mark.parametrize("rate_hz", [20.0, 200.0])
def test_law_rate_20_to_200_hz_gives_the_same_flight(rate_hz, traj_50_hz):
    """The paper's run with the law (and the exact features) at 20 Hz and 200 Hz against
    50 Hz: the trajectories agree to within 2 cm (the discretisation is first order)."""
    t0, p0 = traj_50_hz
    t1, p1 = _rate_traj(rate_hz)
    assert t0[-1] == pytest.approx(RATE_RUN_S) and t1[-1] == pytest.approx(RATE_RUN_S)
    p1_on_t0 = np.stack([np.interp(t0, t1, p1[:, i]) for i in range(3)], axis=1)
    assert np.linalg.norm(p1_on_t0 - p0, axis=1).max() < 0.02
