"""Scene-normalised gains and monitors (issue 11 part 2; docs/derivation.md section 10):
the linear model of the section checked against the law's own ``u``, and known answers
that fail if the normalisation is deleted (the same depth rate and inner rate in every
scene, thresholds that follow the desired image, raw gains unchanged)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.config import load_controller
from companion.configtools import ConfigError, load_yaml
from companion.daemon.failsafe import FailsafeParams
from companion.ibvs.backstepping import law_terms
from companion.ibvs.features import bearings_from_points, compute_features, image_length_scale
from companion.ibvs.normalise import M3_at_set_point, linear_closed_loop
from companion.ibvs.observer import FilterState, gain_matrices
from sim_bridge.scenes import REALISTIC, Scene, default_scenes, scenario_dict
from tests.ibvs_fixtures import central_diff
from tests.lawrun_loop import session_params

SCENES = {s.name: s for s in default_scenes()}
FAR = Scene("forward 1 m square, set point 8 m", distance_m=8.0)
SMALL_DOWN = Scene("downward 0.3 m pad, 1.5 m above", camera="downward", distance_m=1.5,
                   size_m=0.3)
BIG = Scene("forward 2 m square, set point 3 m", size_m=2.0)
MANY = Scene("forward 8 marks", marks=8, size_m=1.2)


def _controller(scene: Scene, raw: bool = False):
    d = scenario_dict(scene)
    if raw:  # the former shipped gains, unnormalised
        d["controller"].pop("tuning")
        d["controller"]["gains"] = {"k1": 0.5, "k2": 0.5, "k3": 0.5, "kappa_rho": 0.01,
                                    "kappa_a": 0.01, "kappa0": 0.1}
    return load_controller(d)


def _directions(c):
    """Eigen-directions of Q* (world frame, level attitude): (s_j, e_j, c3_j)."""
    lp = c.law_params()
    g = c.control_gains
    Qs = c.desired_scales.Q_star
    rho0, _ = c.initial_estimates()
    M3 = M3_at_set_point(Qs, g.k1, rho0, lp.coeffs)
    s, V = np.linalg.eigh(Qs)
    c3 = [g.k3 + g.kappa0 * float(V[:, j] @ M3 @ M3.T @ V[:, j]) for j in range(3)]
    return s, V, np.array(c3)


def _slowest_rate(c) -> float:
    """The slowest decay rate (-max real part) of the linearised loop over Q*'s
    directions."""
    g = c.control_gains
    _, a0 = c.initial_estimates()
    s, _, c3 = _directions(c)
    return min(-np.linalg.eigvals(linear_closed_loop(g.k1, g.k2, c3[j], s[j], a0)).real.max()
               for j in range(3))


@pytest.mark.parametrize("scene", [SCENES["realistic.yaml as shipped (1 m, 3 m, hover +1 %)"],
                                   SMALL_DOWN, MANY])
def test_linear_model_is_the_laws_own_feedback(scene) -> None:
    """Section 10's linear loop along each eigen-direction of Q* equals the Jacobian of
    the law's u (law_terms, exact estimates, level at xi*) in position, velocity and
    acceleration, closed by x' = v, v' = acc, acc' = u / m: the same poles to 1e-6."""
    c = _controller(scene)
    lp = c.law_params()
    g = c.control_gains
    m = c.vehicle_mass_kg
    marks = np.asarray(c.desired.marks_W_m)
    eta = np.asarray(c.desired.normal_W)
    xs = np.asarray(c.desired.xi_star_W_m)
    l = image_length_scale(marks)
    a = 1.0 / (m * l)
    q_star = lp.b_star_W
    s, _, c3 = _directions(c)

    def u_of(x: np.ndarray) -> np.ndarray:  # x = (position error, velocity, acc) [9]
        f = compute_features(bearings_from_points(marks, xs + x[0:3], np.eye(3)), eta)
        st = np.zeros((6, 3))
        st[0] = f.q  # q1 = q (q~ = 0), W1 = W, F1 = F: exact estimates (eq. 8)
        st[2] = x[3:6] / l
        st[4] = a * m * x[6:9]
        A = gain_matrices(lp.coeffs, f.Q)
        return law_terms(f, FilterState(st), q_star, m * l, a, A, lp.coeffs, g).u

    J = np.zeros((9, 9))
    J[0:3, 3:6] = np.eye(3)
    J[3:6, 6:9] = np.eye(3)
    for i in range(9):
        e = np.zeros(9)
        e[i] = 1.0
        J[6:9, i] = central_diff(lambda h, e=e: u_of(h * e), 1e-4) / m
    want = np.concatenate([np.linalg.eigvals(linear_closed_loop(g.k1, g.k2, c3[j], s[j], a))
                           for j in range(3)])
    got = np.linalg.eigvals(J)
    # each pole matched (conjugates and repeated poles sort unstably)
    dist = np.abs(got[:, None] - want[None, :])
    tol = 1e-6 * (1.0 + np.abs(want))
    assert np.all(dist.min(axis=0) < tol) and np.all(dist.min(axis=1) < tol.max()), (got, want)
    assert np.sort(np.abs(got)) == pytest.approx(np.sort(np.abs(want)), rel=1e-6)


def test_the_depth_rate_and_the_inner_rate_are_the_same_in_every_scene() -> None:
    """Normalised: k1 lambda_min(Q*) = 0.2 1/s and the fastest inner rate
    k3 + kappa0 lambda_max(M3* M3*^T) = 40 1/s in a far, a small downward, a large and an
    8-mark scene; the raw gains give 0.065 .. 0.55 1/s and 3 .. 459 1/s there."""
    raw_k1s, raw_c3 = [], []
    for sc in (FAR, SMALL_DOWN, BIG, MANY):
        c = _controller(sc)
        s, _, c3 = _directions(c)
        assert c.control_gains.k1 * s[0] == pytest.approx(0.2, rel=1e-12)
        assert c3.max() == pytest.approx(40.0, rel=1e-9)
        cr = _controller(sc, raw=True)
        sr, _, c3r = _directions(cr)
        raw_k1s.append(cr.control_gains.k1 * sr[0])
        raw_c3.append(c3r.max())
    assert min(raw_k1s) < 0.07 and max(raw_c3) > 400.0


def test_the_slowest_closed_loop_rate_stays_within_a_factor_two_across_scenes() -> None:
    """The slowest linearised pole over the scene table's geometries: 0.21 .. 0.38 1/s
    normalised (the spring a s^2 of section 10 is not normalised: the spread that is
    left), where the raw gains range over a factor 9 (0.06 .. 0.54 1/s)."""
    geoms = [SCENES[n] for n in SCENES if "hover -" not in n and "wind" not in n
             and "yawed" not in n and "5.8" not in n] + [SMALL_DOWN]
    norm = [_slowest_rate(_controller(s)) for s in geoms]
    raw = [_slowest_rate(_controller(s, raw=True)) for s in geoms]
    assert min(norm) > 0.18 and max(norm) < 0.4 and max(norm) / min(norm) < 2.0, norm
    assert max(raw) / min(raw) > 5.0, raw


def test_monitor_thresholds_follow_the_desired_image_and_raw_gains_keep_raw_ones() -> None:
    """delta1_max = 0.66 lambda_max(Q0*); sigma_min capped at 0.37 lambda_min(Q*) with a
    floor of 0.2 lambda_min(Q*) (realistic: 2.502, 0.1486, 0.0803; 8 m: 2.62, 0.0477,
    0.0258); raw gains keep 0.15 and 2.5 (no per-session rule); a configured absolute
    value wins."""
    fp = FailsafeParams()
    got = {}
    for name, sc in (("realistic", SCENES["realistic.yaml as shipped (1 m, 3 m, hover +1 %)"]),
                     ("far", FAR)):
        f = session_params(_controller(sc), fp).failsafe
        got[name] = (f.delta1_max, f.sigma_min, f.sigma_min_floor)
    assert got["realistic"] == pytest.approx((2.5020, 0.14861, 0.080327), abs=1e-4)
    assert got["far"] == pytest.approx((2.6196, 0.047679, 0.025772), abs=1e-4)
    raw = session_params(_controller(FAR, raw=True), fp).failsafe
    assert (raw.sigma_min, raw.delta1_max, raw.sigma_min_floor) == (0.15, 2.5, None)
    assert raw.for_session(0.01) == raw
    fixed = session_params(_controller(FAR), FailsafeParams(sigma_min=0.05)).failsafe
    assert fixed.for_session(0.01).sigma_min == 0.05


def test_the_q_bound_of_a_session_follows_its_engage_image() -> None:
    """Realistic scene (lambda_min(Q*) = 0.4016): engaged at its start (lambda 0.184) the
    bound is 0.8 x 0.184 = 0.147 (a fly-away is caught once the image has shrunk by 20 %);
    engaged 5.8 m behind (0.117) it is 0.093; at the set point the cap 0.149; a start
    whose image is below the floor 0.080 is below its own bound (refused at engage)."""
    c = _controller(SCENES["realistic.yaml as shipped (1 m, 3 m, hover +1 %)"])
    fp = session_params(c).failsafe
    assert fp.for_session(0.184).sigma_min == pytest.approx(0.1472)
    assert fp.for_session(0.117).sigma_min == pytest.approx(0.0936)
    assert fp.for_session(0.4016).sigma_min == pytest.approx(0.14861, abs=1e-5)
    low = fp.for_session(0.07).sigma_min
    assert low == pytest.approx(0.080327, abs=1e-6) and low > 0.07
    batch = fp.for_session(np.array([0.184, 0.07]))
    assert batch.sigma_min == pytest.approx([0.1472, 0.080327], abs=1e-6)


def test_tuning_is_the_default_raw_gains_remain_and_both_are_refused() -> None:
    c = load_controller(REALISTIC)
    assert c.normalised and c.gains is None
    assert c.control_gains.k1 == pytest.approx(0.2 / 0.401637, rel=1e-5)
    d = load_yaml(REALISTIC)
    d["controller"].pop("tuning")
    assert load_controller(d).normalised  # no gains: the normalised defaults
    d["controller"]["gains"] = {"k1": 0.5, "k2": 0.5, "k3": 0.5, "kappa_rho": 0.01,
                                "kappa_a": 0.01, "kappa0": 0.1}
    raw = load_controller(d)
    assert not raw.normalised and raw.control_gains is raw.gains
    d["controller"]["tuning"] = {"depth_rate_1_s": 0.3}
    with pytest.raises(ConfigError, match="not both"):
        load_controller(d)
    d["controller"].pop("gains")
    d["controller"]["tuning"] = {"inner_rate_1_s": 80.0}
    with pytest.raises(ConfigError, match="rate_hz"):
        load_controller(d)


def test_the_observer_speeds_up_with_the_desired_images_depth_sensitivity() -> None:
    """Pole placement at 1 rad/s, normalised: x lambda_min(Q*) / 0.4 when above 0.4, at most
    x 2, never slower (realistic 0.4016: 1.004; a 1 m pad 2 m below: 0.7095 -> 1.774;
    a 2 m square at 3 m: 1.105 -> the cap 2; 8 m: 0.129 -> 1). The law, the gains'
    kappa0 and the linear model all use the sped-up one; raw gains keep 1 rad/s."""
    from companion.ibvs.normalise import observer_bandwidth_rad_s

    assert observer_bandwidth_rad_s(1.0, 0.3, 0.4, 2.0) == 1.0
    assert observer_bandwidth_rad_s(1.0, 0.6, 0.4, 2.0) == pytest.approx(1.5)
    assert observer_bandwidth_rad_s(1.0, 1.2, 0.4, 2.0) == 2.0
    pad = Scene("downward 1 m pad, 2 m above", camera="downward", distance_m=2.0)
    want = {"realistic.yaml as shipped (1 m, 3 m, hover +1 %)": 0.401637 / 0.4,
            pad.name: 0.709513 / 0.4, BIG.name: 2.0, FAR.name: 1.0}
    for sc in (SCENES["realistic.yaml as shipped (1 m, 3 m, hover +1 %)"], pad, BIG, FAR):
        c = _controller(sc)
        assert c.observer_gains.bandwidth_rad_s == pytest.approx(want[sc.name], rel=1e-4)
        assert c.law_params().observer == c.observer_gains
        assert _controller(sc, raw=True).law_params().observer.bandwidth_rad_s == 1.0
    d = scenario_dict(pad)
    d["controller"]["tuning"]["observer_speedup_max"] = 0.5
    with pytest.raises(ConfigError, match="observer_speedup_max"):
        load_controller(d)
