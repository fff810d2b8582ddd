"""The law's and the features' kernels (issue 14): compiled by numba and run as plain
Python they give the same numbers bit for bit; and they agree with an independent naive
implementation (benchmarks/naive_law.py: the law's Delta3 and M3 by numerical
Jacobians of F2^d along the dynamics, dense-matrix propagation, numpy features)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import companion.ibvs.feature_kernels as fk
import companion.ibvs.kernels as kn
from benchmarks import naive_law
from companion.frames import euler_to_R_WB
from companion.ibvs.features import _run_features, bearings_from_points
from companion.ibvs.law import LawInput, LawParams, init_state, run_step_kernel
from companion.ibvs.law import step as law_step
from companion.ibvs.law_kernels import compile_all, pack_measurement
from companion.jit import jit_enabled
from tests.ibvs_fixtures import PAPER_ETA_W, PAPER_MARKS_W_M
from tests.test_ibvs_backstepping import closed_loop_snapshots, feats, params

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CASES = [dict(k=0.5, lam=0.15), dict(k=0.5, design="pole_placement", bw=1.5)]


def _cases(p: LawParams, n_snap: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(state, measurement) pairs along a closed loop, each measurement 10 ms after its
    state with a slightly turned attitude, some of them 60 ms old (the prediction)."""
    snaps, _l = closed_loop_snapshots(p, n_snap=n_snap)
    rng = np.random.default_rng(3)
    out = []
    for k, (xi, V, R, s, _om, _T) in enumerate(snaps):
        R2 = R @ euler_to_R_WB(*(0.01 * rng.normal(size=3)))
        f = feats(xi + 0.01 * V, R2)
        out.append((s.v, pack_measurement(s.t_s + 0.01, 0.06 * (k % 2), R2, f,
                                          0.1 * rng.normal(size=3))))
    return out


def _plain_outputs(tmp_path, states, meas, prm, bearings, normals) -> dict:
    """The same kernels run as plain Python, in a process without numba's compilation."""
    np.savez(tmp_path / "in.npz", states=states, meas=meas, prm=prm, bearings=bearings,
             normals=normals)
    code = (
        "import numpy as np, sys\n"
        "from companion.ibvs.law import run_step_kernel\n"
        "from companion.ibvs.law_kernels import compile_all\n"
        "from companion.ibvs.features import _run_features\n"
        "assert not compile_all()\n"
        "d = np.load(sys.argv[1])\n"
        "steps = [run_step_kernel(s, m, d['prm']) for s, m in zip(d['states'], d['meas'])]\n"
        "fs = [_run_features(p, n) for p, n in zip(d['bearings'], d['normals'])]\n"
        "np.savez(sys.argv[2], steps=np.array(steps), feats=np.array(fs),\n"
        "         batch=run_step_kernel(d['states'], d['meas'], d['prm']))\n")
    env = dict(os.environ, COMPANION_JIT="0", PYTHONPATH=REPO)
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "in.npz"),
                        str(tmp_path / "out.npz")], env=env, capture_output=True, text=True,
                       timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stderr
    return dict(np.load(tmp_path / "out.npz"))


@pytest.mark.parametrize("gains", CASES, ids=["paper", "pole_placement"])
def test_compiled_kernels_equal_plain_python_bit_for_bit(tmp_path, gains) -> None:
    """Every output word of a step (state, setpoint, terms, status) and of the features,
    for one vehicle and for a batch, is identical compiled and as plain Python (the
    compiled form is checked, not trusted)."""
    if not jit_enabled():
        pytest.skip("numba is not installed, or COMPANION_JIT=0: nothing compiled to check")
    assert compile_all(), "numba is installed and not disabled: the kernels must compile"
    p = params(**gains)
    pairs = _cases(p, 8)
    states = np.array([s for s, _ in pairs])
    meas = np.array([m for _, m in pairs])
    rng = np.random.default_rng(5)
    R = [euler_to_R_WB(*(0.2 * rng.normal(size=3))) for _ in range(12)]
    xi = np.array([-4.5, -2.0, -4.0]) + rng.normal(size=(12, 3))
    bearings = np.array([bearings_from_points(PAPER_MARKS_W_M, x, r)
                         for x, r in zip(xi, R, strict=True)])
    normals = np.array([r.T @ PAPER_ETA_W for r in R])
    plain = _plain_outputs(tmp_path, states, meas, p.packed, bearings, normals)
    compiled = np.array([run_step_kernel(s, m, p.packed) for s, m in pairs])
    assert np.array_equal(compiled, plain["steps"], equal_nan=True)
    assert np.array_equal(run_step_kernel(states, meas, p.packed), plain["batch"])
    assert np.array_equal(run_step_kernel(states, meas, p.packed), compiled)
    cf = np.array([_run_features(b, n) for b, n in zip(bearings, normals, strict=True)])
    assert np.array_equal(cf, plain["feats"])
    assert np.all(plain["steps"][:, kn.O_STATUS] == 0.0)  # valid steps, not NaN-equal ones


def _naive_state(s) -> dict:
    return {"t": s.t_s, "R": s.R_WB, "x": s.filt.x, "rho": s.rho_hat, "a": s.a_hat,
            "T": s.T_N, "q": s.q, "Q": s.Q, "q_star": s.q_star,
            "omega": s.omega_applied_B_rad_s, "T_dot": s.T_dot_N_s, "rho_dot": s.rho_dot,
            "a_dot": s.a_dot}


@pytest.mark.parametrize("gains", CASES, ids=["paper", "pole_placement"])
def test_step_agrees_with_the_naive_numerical_jacobian_law(gains) -> None:
    """From the same states, the product's step and the naive one give the same filter,
    estimates and command. Tolerances: the filter and estimates 1e-10 relative (the
    same Taylor-4 propagation, another operation order); u 1e-6 relative (central
    differences with h = 1e-5 s: truncation ~1e-10, round-off ~1e-11, measured
    below 1e-8)."""
    p = params(**gains)
    snaps, _l = closed_loop_snapshots(p, n_snap=8)
    rng = np.random.default_rng(7)
    worst_u = 0.0
    for xi, V, R, s, _om, _T in snaps:
        R2 = R @ euler_to_R_WB(*(0.01 * rng.normal(size=3)))
        f = feats(xi + 0.01 * V, R2)
        out = law_step(s, LawInput(s.t_s + 0.01, f, R2, np.zeros(3)), p)
        nf = naive_law.features(f.p_B, f.n_B)
        new, nout = naive_law.step(p, _naive_state(s), s.t_s + 0.01, nf, R2)
        x = out.state.filt.x
        assert np.linalg.norm(x - new["x"]) <= 1e-10 * np.linalg.norm(x)
        assert abs(out.state.rho_hat - new["rho"]) <= 1e-10 * abs(new["rho"])
        assert abs(out.state.a_hat - new["a"]) <= 1e-10 * abs(new["a"])
        u = out.terms.u
        err = np.linalg.norm(u - nout["u"]) / np.linalg.norm(nout["u"])
        worst_u = max(worst_u, err)
        assert err <= 1e-6
        assert out.saturated == nout["sat"]
        np.testing.assert_allclose(out.setpoint.omega_B_rad_s, nout["omega"], rtol=1e-6,
                                   atol=1e-9)
        assert abs(out.setpoint.thrust_N - nout["T_send"]) <= 1e-6 * nout["T_send"]
    print(json.dumps({"worst_u_rel": worst_u}))


def test_features_agree_with_the_naive_ones() -> None:
    """q, Q, L and lambda_min of the kernel against numpy's (eigvalsh): 1e-12 relative
    (the same sums in another order; the closed-form eigenvalue loses no more)."""
    rng = np.random.default_rng(11)
    for _ in range(50):
        R = euler_to_R_WB(*(0.3 * rng.normal(size=3)))
        xi = np.array([-4.5, -2.0, -4.0]) + rng.normal(size=3)
        p = bearings_from_points(PAPER_MARKS_W_M, xi, R)
        n = R.T @ PAPER_ETA_W
        f = feats(xi, R)
        nf = naive_law.features(p, n)
        for key in ("q", "Q"):
            a, b = getattr(f, key), nf[key]
            assert np.linalg.norm(a - b) <= 1e-12 * np.linalg.norm(b)
        assert abs(f.L - nf["L"]) <= 1e-12 * nf["L"]
        assert abs(f.lambda_min_Q - nf["lam"]) <= 1e-12 * np.linalg.norm(nf["Q"])


def test_eigenvalue_closed_form_on_known_matrices() -> None:
    """The smallest eigenvalue of rotated diagonal matrices (known answers): distinct
    eigenvalues to 1e-14 of the norm; a repeated eigenvalue to 1e-7 of the norm (the
    cubic's angle ``acos(r)`` at ``r = +-1`` turns the rounding of ``r`` into
    sqrt(eps) ~ 1.5e-8: ample for the monitors' ``lambda_min > sigma`` threshold)."""
    rng = np.random.default_rng(2)
    for d, tol in (([3.0, 1.0, 2.0], 1e-14), ([2.0, 2.0, 2.0], 1e-14), ([0.5, 0.5, 4.0], 1e-7),
                   ([1e-3, 1.0, 1.0], 1e-14), ([0.2, 0.7, 4.0], 1e-14)):
        U = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        A = U @ np.diag(d) @ U.T
        A = 0.5 * (A + A.T)
        lam = fk.eig_min_sym(tuple(A.ravel()))
        assert abs(lam - min(d)) <= tol * max(d), (d, lam)


def test_init_state_round_trips_through_the_packed_fields() -> None:
    """Every field of the packed state reads back what was put in (the layout)."""
    p = params()
    R = euler_to_R_WB(0.1, -0.2, 0.3)
    f = feats(np.array([-4.5, -2.0, -4.0]), R)
    s = init_state(LawInput(1.5, f, R, np.zeros(3)), p, 49.05, 5.0, 0.2)
    s2 = s.updated(rho_hat=2.5, a_dot=0.125, omega_applied_B_rad_s=[0.1, 0.2, 0.3])
    assert (s.t_s, s.rho_hat, s.a_hat, s.T_N) == (1.5, 5.0, 0.2, 49.05)
    np.testing.assert_array_equal(s.R_WB, R)
    np.testing.assert_array_equal(s.q, f.q)
    np.testing.assert_array_equal(s.Q, f.Q)
    assert (s2.rho_hat, s2.a_dot, s.rho_hat) == (2.5, 0.125, 5.0)
    np.testing.assert_array_equal(s2.omega_applied_B_rad_s, [0.1, 0.2, 0.3])
    with pytest.raises(TypeError, match="no field 'rho'"):
        s.updated(rho=1.0)


def test_nothing_compiles_inside_the_daemons_ticks() -> None:
    """After compile_all (the daemon's start), the daemon's first ticks (engage, step,
    command, on both heading sources) call only kernels compiled already: a kernel
    compiled lazily (or loaded from numba's cache) inside a tick stalls the loop (a cold
    compile took 2 s and tripped "target lost" in a real-time flight)."""
    pytest.importorskip("numba")
    code = """
import numpy as np
import numba.core.dispatcher as D
from companion.config import load_controller
from companion.daemon import lawrun
from companion.daemon.failsafe import FailsafeParams
from companion.frames import euler_to_R_WB
from companion.ibvs.features import bearings_from_points

seen = []
orig = D.Dispatcher._compile_for_args
def spy(self, *a, **k):
    seen.append(self.py_func.__name__)
    return orig(self, *a, **k)
for source in ("target", "autopilot"):
    cfg = load_controller("configs/realistic.yaml", {"heading.source": source})
    sp = lawrun.SessionParams.from_config(cfg, FailsafeParams(), True, 2.0, 0.0, 0.2)
    D.Dispatcher._compile_for_args = spy
    marks = np.array(cfg.desired.marks_W_m)
    sess = None
    for k in range(3):
        p = lawrun.f32(bearings_from_points(marks, np.array([-4.5, -2.0, -4.0]),
                                            euler_to_R_WB(0.01, -0.02, 0.1)))
        inp = lawrun.TickInput(0.02 * k, (0.01, -0.02, 0.1), (0.0, 0.0, 0.0), p, 0.5,
                               k == 0, 0.0)
        f = lawrun.features(inp, sp, sess)
        sess = sess or lawrun.start(sp, inp, f)
        out, err, sess = lawrun.step(sp, sess, inp, f)
        assert out is not None, err
        sess, _ = lawrun.command(sp, sess, inp, out)
    D.Dispatcher._compile_for_args = orig
print("LAZY", sorted(set(seen)))
"""
    r = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=REPO),
                       capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert "LAZY []" in r.stdout, r.stdout
