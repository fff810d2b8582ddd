"""The compass-free heading's image fix as a kernel (issue 14): it agrees with the numpy
code it replaced (benchmarks/naive_heading.py) on random scenes, rejections included, and
compiled by numba it equals plain Python bit for bit."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from benchmarks.naive_heading import naive_heading_fix
from companion.frames import euler_to_R_WB
from companion.ibvs.heading import DesiredView, desired_bearings_W, heading_fix
from companion.ibvs.law_kernels import compile_all
from companion.jit import jit_enabled

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _scenes(n_cases: int, seed: int = 0) -> list[tuple]:
    """(bearings, roll, pitch, view, prior, max_misfit): forward and downward cameras,
    3-8 marks on a convex polygon 0.4-2 m across, set points 1.5-8 m away, the vehicle
    0.3 m (std) off it, yawed, tilted, 2 mrad of bearing noise, the marks in any order;
    every fifth case with a misfit bound below that noise (mostly no fit: the
    rejection)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_cases):
        n = int(rng.integers(3, 9))
        ang = np.sort(rng.uniform(0.0, 2.0 * np.pi, n))
        rad = rng.uniform(0.2, 1.0)
        if k % 3 == 0:  # downward over a pad
            marks = np.stack([rad * np.cos(ang), rad * np.sin(ang), np.zeros(n)], 1)
            eta, xi = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -rng.uniform(1.5, 8.0)])
        else:
            marks = np.stack([np.zeros(n), rad * np.cos(ang), -3.0 + rad * np.sin(ang)], 1)
            eta, xi = np.array([1.0, 0.0, 0.0]), np.array([-rng.uniform(1.5, 8.0), 0.0, -3.0])
        view = DesiredView.of(desired_bearings_W(marks, xi), eta)
        yaw, (roll, pitch) = rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 0.2, 2)
        d = marks - (xi + rng.normal(0.0, 0.3, 3))
        p = (d / np.linalg.norm(d, axis=1, keepdims=True)) @ euler_to_R_WB(roll, pitch, yaw)
        p += rng.normal(0.0, 2e-3, p.shape)
        p = p[rng.permutation(n)] / np.linalg.norm(p, axis=1, keepdims=True)
        out.append((p, roll, pitch, view, yaw + rng.uniform(-0.3, 0.3),
                    0.003 if k % 5 == 4 else 0.1))
    return out


def test_the_kernel_agrees_with_the_numpy_fix_it_replaced() -> None:
    """Same verdict, same number of equal fits, same reason; heading and residual to
    1e-8 rad: the kernel's 4x4 elimination rounds differently from LAPACK's, and the far
    scenes' nuisance block is ill-conditioned (a keystone of 1e-3 rad), which amplifies
    1e-16 to about 1e-9 (measured worst 1.4e-9) -- a thousandth of a 1 mrad fix noise."""
    scenes = _scenes(240)
    ok = rejected = 0
    for p, roll, pitch, view, prior, mm in scenes:
        a = heading_fix(p, roll, pitch, view, prior, mm)
        b = naive_heading_fix(p, roll, pitch, view, prior, mm)
        assert (a.ok, a.n_fits, a.reason) == (b.ok, b.n_fits, b.reason)
        if a.ok:
            ok += 1
            assert abs(a.yaw_rad - b.yaw_rad) < 1e-8
            assert abs(a.residual_rad - b.residual_rad) < 1e-8
        else:
            rejected += 1
    assert ok >= 150 and rejected >= 20, (ok, rejected)  # both paths exercised


def test_a_fix_recovers_the_true_heading_of_a_noise_free_view() -> None:
    """Closed form: noise-free bearings of the 1 m square from 0.2 m off the set point,
    yawed 0.4 rad and tilted, give the yaw to 1e-9 rad and a zero residual."""
    marks = np.array([[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5],
                      [0.0, 0.5, -2.5]])
    xi = np.array([-3.0, 0.0, -3.0])
    view = DesiredView.of(desired_bearings_W(marks, xi), np.array([1.0, 0.0, 0.0]))
    d = marks - (xi + np.array([0.1, -0.15, 0.05]))
    p = (d / np.linalg.norm(d, axis=1, keepdims=True)) @ euler_to_R_WB(0.05, -0.03, 0.4)
    f = heading_fix(p[[2, 0, 3, 1]], 0.05, -0.03, view, 0.0, 0.1)
    assert f.ok and abs(f.yaw_rad - 0.4) < 1e-9 and f.residual_rad < 1e-9


def test_compiled_equals_plain_python_bit_for_bit(tmp_path) -> None:
    if not jit_enabled():
        pytest.skip("numba is not installed, or COMPANION_JIT=0: nothing compiled to check")
    assert compile_all(), "numba is installed and not disabled: the kernels must compile"
    scenes = _scenes(60, seed=1)
    compiled = np.array([[f.yaw_rad, f.residual_rad, f.n_fits] for f in
                         (heading_fix(*s) for s in scenes)])
    np.savez(tmp_path / "in.npz", p=np.array([s[0] for s in scenes], dtype=object),
             rp=np.array([s[1:3] for s in scenes]), prior=np.array([s[4] for s in scenes]),
             b=np.array([s[3].b_W for s in scenes], dtype=object),
             eta=np.array([s[3].eta_W for s in scenes]), mm=np.array([s[5] for s in scenes]))
    code = (
        "import numpy as np, sys\n"
        "from companion.ibvs.heading import DesiredView, heading_fix\n"
        "from companion.ibvs.law_kernels import compile_all\n"
        "assert not compile_all()\n"
        "d = np.load(sys.argv[1], allow_pickle=True)\n"
        "out = []\n"
        "for p, (r, q), pr, b, e, mm in zip(d['p'], d['rp'], d['prior'], d['b'], d['eta'],\n"
        "                                   d['mm']):\n"
        "    f = heading_fix(p, r, q, DesiredView(b, e), pr, mm)\n"
        "    out.append([f.yaw_rad, f.residual_rad, f.n_fits])\n"
        "np.save(sys.argv[2], np.array(out))\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "in.npz"),
                        str(tmp_path / "out.npy")], env=dict(os.environ, COMPANION_JIT="0",
                                                             PYTHONPATH=REPO),
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stderr
    plain = np.load(tmp_path / "out.npy")
    assert np.array_equal(compiled, plain, equal_nan=True)
    assert np.isfinite(compiled[:, 0]).sum() >= 40  # mostly fits, not NaN-equal rejections
