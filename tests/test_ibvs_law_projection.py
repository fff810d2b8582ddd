"""Parameter projection of the adaptive estimates (companion/ibvs/law.py; docs/derivation.md
section 6): rho^ and a^ never leave their configured intervals, whatever the adaptation
rate asks, and an estimate inside them is integrated unchanged."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.frames import euler_to_R_WB
from companion.ibvs.law import LawInput, init_state, step
from tests.ibvs_fixtures import PAPER_XI0_W_M
from tests.test_ibvs_backstepping import feats, params

DT = 0.02


def _state(rho_dot: float, a_dot: float):
    p = params(k=0.3)
    R = euler_to_R_WB(0.01, -0.02, 0.0)
    s = init_state(LawInput(0.0, feats(PAPER_XI0_W_M, R), R, np.zeros(3)), p, 49.05, 5.0, 0.2)
    return p, R, replace(s, rho_dot=rho_dot, a_dot=a_dot)


@pytest.mark.parametrize("sign", [-1.0, 1.0])
def test_estimates_stay_inside_their_intervals(sign):
    """Adaptation rates of +-1e6 per second over one 20 ms step would move rho^ and a^
    by 2e4: they stop exactly at the interval's end."""
    p, R, s = _state(sign * 1e6, sign * 1e6)
    out = step(s, LawInput(DT, feats(PAPER_XI0_W_M, R), R, np.zeros(3)), p)
    pr = p.projection
    assert out.state.rho_hat == (pr.rho_max if sign > 0 else pr.rho_min)
    assert out.state.a_hat == (pr.a_max if sign > 0 else pr.a_min)


def test_estimates_inside_are_integrated():
    """a^ is explicit Euler (eq. 39): 0.2 + 0.02 x 0.5 = 0.21 exactly as integrated."""
    p, R, s = _state(0.0, 0.5)
    out = step(s, LawInput(DT, feats(PAPER_XI0_W_M, R), R, np.zeros(3)), p)
    assert out.state.a_hat == pytest.approx(0.2 + DT * 0.5, rel=1e-12)
    assert out.state.rho_hat == pytest.approx(5.0, rel=1e-12)  # frozen rate stays frozen
