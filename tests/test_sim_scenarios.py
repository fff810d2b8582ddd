"""Closed-loop scenarios through the in-process simulator (issue 2, "Must show"):
the paper's section 4, unknown parameters, the realistic plant, the hover-thrust
offset sweep. Each run is a real simulation of the plant and the law; the figures
asserted are the issue's."""

from __future__ import annotations

import json
import os
from dataclasses import replace

import numpy as np
import pytest

from companion.daemon.hover_adapt import HoverAdaptParams
from sim_bridge.sim_metrics import compute_metrics, position_error
from sim_bridge.simulate import load_scenario, run, simulate_to_dir, with_simulation
from tests.sim_batch import run_estimate_batch

HERE = os.path.dirname(os.path.abspath(__file__))
CONFIGS = os.path.join(HERE, "..", "configs")


def cfg(name: str) -> str:
    return os.path.join(CONFIGS, name)


@pytest.fixture(scope="module")
def paper_run():
    return run(load_scenario(cfg("paper.yaml")))


def test_paper_scenario_converges_below_5cm(paper_run):
    m = compute_metrics(paper_run)
    assert m.final_position_error_m < 0.05
    assert m.converged and m.failsafe is None and m.fault is None
    # ERRATA sec. 4: y and z settle within ~10 s, depth is the slow direction
    t, p = paper_run.t_s, paper_run.p_W_m
    late = t > 15.0
    assert np.abs(p[late, 1] - 0.0).max() < 0.05
    assert np.abs(p[late, 2] + 3.0).max() < 0.05
    assert abs(p[np.searchsorted(t, 15.0), 0] + 3.0) > 0.3  # x still far at 15 s


def test_paper_lyapunov_41_decreases_at_every_step(paper_run):
    """L = S1 + S2 + S3 + mu L0 (eq. 41, ERRATA forms, mu from (48)) evaluated with the
    true a, W, F never increases from one 20 ms tick to the next (measured: the
    largest change is -1e-9, i.e. a decrease), and falls by > 1000x over the run."""
    L = paper_run.lyapunov
    assert np.all(np.isfinite(L))
    assert np.all(np.diff(L) <= 0.0)
    assert L[-1] < 1e-3 * L[0]


def test_paper_observer_errors_stay_small(paper_run):
    """ERRATA sec. 4 saw |W - W^| and |F - F^| below 1e-3 with a continuous law; our
    50 Hz discrete law gives a peak |W - W^| of 1.14e-3 (first order in dt, see the
    observer tests), asserted below 1.5e-3, i.e. < 0.5 % of max |W| = 0.37."""
    assert np.linalg.norm(paper_run.W - paper_run.W_hat, axis=1).max() < 1.5e-3
    assert np.linalg.norm(paper_run.F - paper_run.F_hat, axis=1)[1:].max() < 1.5e-3


OFF_50 = [(1.5, 0.5), (0.5, 1.5), (1.5, 1.5)]


@pytest.fixture(scope="module")
def estimate_runs(paper_run):
    """The paper's scenario with a^0 and rho^0 50 % off, flown as one batch of the
    daemon's tick on the vectorised ideal plant (tests/sim_batch.py: the four rows cost
    about one run), with the nominal estimates as a fourth row: that row must fly as
    ``run`` does (paper_run). They differ through the features' frame (the batch keeps
    the autopilot's yaw, the single run estimates it from the target) and the plant's
    integrator: 1.4e-5 m after 10 s, measured; 1 mm is asserted, 50 times below the
    bound of the tests."""
    sc = load_scenario(cfg("paper.yaml"))
    cases = [(1.0, 1.0), *OFF_50]
    rows = run_estimate_batch(sc, [a for a, _ in cases], [r for _, r in cases],
                              sc.simulation.duration_s)
    nominal = rows[0]
    assert nominal.t_s.shape == paper_run.t_s.shape
    assert np.abs(nominal.p_W_m - paper_run.p_W_m).max() < 1e-3
    return dict(zip(cases, rows, strict=True))


@pytest.mark.parametrize("a_scale,rho_scale", OFF_50)
def test_unknown_parameters_50_percent_off(a_scale, rho_scale, estimate_runs):
    res = estimate_runs[(a_scale, rho_scale)]
    assert res.a_hat[0] == pytest.approx(a_scale * estimate_runs[(1.0, 1.0)].a_hat[0], rel=0.01)
    assert res.failsafe_cause is None
    assert position_error(res)[-1] < 0.05
    assert np.all(np.diff(res.lyapunov) <= 1e-9 * res.lyapunov[0])


def test_target_of_another_size_than_tuned_for():
    """A 0.5 m target (a = 0.4) while the estimates assume the 1 m one (a^0 = 0.2,
    rho^0 = 5 vs the true 2.5), on the realistic plant."""
    res = run(load_scenario(cfg("small_target.yaml")))
    m = compute_metrics(res)
    assert res.a_true == pytest.approx(0.4)
    assert m.final_position_error_m < 0.05 and m.failsafe is None


def test_realistic_loop_converges_below_10cm_by_120s(tmp_path):
    m = simulate_to_dir(cfg("realistic.yaml"), str(tmp_path), plots=True)
    data = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("final_position_error_m", "max_position_error_m", "settle_time_s", "converged",
                "final_image_error", "observer_error_final", "max_body_rate_rad_s",
                "min_thrust_N", "max_thrust_N"):
        assert key in data
    for png in ("position_attitude.png", "path_3d.png", "image_trajectories.png",
                "observer_W_F.png"):
        assert (tmp_path / png).stat().st_size > 10_000
    assert m.error_at_s["120"] < 0.10
    initial = 2.6926  # |xi0 - xi*|
    assert m.max_position_error_m < initial + 1.0
    # measured 0.016 / 0.011 / 0.011 / 0.011 m at 20 / 40 / 60 / 120 s
    assert m.error_at_s["20"] < 0.10 and m.error_at_s["60"] < 0.05


@pytest.mark.parametrize("offset", [-0.10, 0.10])
def test_hover_thrust_offset_10_percent_converges(offset):
    """Initial T 10 % off the true hover thrust (the controller believes it hovers).

    60 s are flown, not the scenario's 120 s (the 120 s figure is the realistic loop's,
    above): the offset is absorbed in the first ~20 s (measured error 0.014 / 0.016 m at
    30 s, 0.012 m at 60 s and 0.010 m at 120 s for -10 / +10 %), so the run ends at 1/8
    of the bound; a fly-away or a stall 1-3 m off (what an offset did to the paper's law)
    is far above it by 60 s: with the paper's observer a +5 % offset has the error at
    3.8 m after 7.4 s (the failsafe test below)."""
    sc = with_simulation(load_scenario(cfg("realistic.yaml")), hover_thrust_error=offset,
                         duration_s=60.0)
    m = compute_metrics(run(sc))
    assert m.converged and m.final_position_error_m < 0.10, m


def test_paper_gains_on_realistic_plant_fail_safe():
    """The paper's observer (11) on the realistic plant with a 5 % thrust error flies
    away (the force estimate adapts in minutes); the failsafe monitors must catch it
    while the excursion is still small (< 1.5 m beyond the start's error). The in-flight
    hover estimate is off: it would remove the thrust error this test is about."""
    sc = load_scenario(cfg("realistic.yaml"), {"observer": {"design": "paper", "k": 1.0,
                                                          "gamma1": 1.0, "gamma2": 1.0,
                                                          "lam": 0.15}})
    sc = replace(sc, daemon=replace(sc.daemon, hover_adapt=HoverAdaptParams(enabled=False)))
    res = run(with_simulation(sc, hover_thrust_error=0.05, stop_on_failsafe=True,
                              duration_s=60.0))
    assert res.failsafe_cause is not None
    assert position_error(res)[-1] < 2.6926 + 1.5
