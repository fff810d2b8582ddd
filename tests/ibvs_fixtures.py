"""Shared test fixtures for the IBVS core: the paper's geometry and random poses."""

from __future__ import annotations

import numpy as np

from companion.frames import exp_so3

PAPER_MARKS_W_M = np.array(
    [[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]]
)
PAPER_ETA_W = np.array([1.0, 0.0, 0.0])
PAPER_XI_STAR_W_M = np.array([-3.0, 0.0, -3.0])
PAPER_XI0_W_M = np.array([-4.5, -2.0, -4.0])
PAPER_MASS_KG = 5.0


def random_pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random camera pose in front of the paper's target: 1.5-6 m in front of the
    plane, up to 2 m to the side, attitude up to ~0.4 rad from level."""
    xi = np.array([-rng.uniform(1.5, 6.0), rng.uniform(-2.0, 2.0), -3.0 + rng.uniform(-2, 2)])
    R = exp_so3(rng.normal(size=3) * 0.2)
    return xi, R


def central_diff(fun, h: float):
    """4th-order central difference (Richardson on the 2-point formula) of a function of
    a scalar step ``s`` at ``s = 0``: error O(h^4), rounding O(eps / h)."""
    d1 = (fun(h) - fun(-h)) / (2 * h)
    d2 = (fun(h / 2) - fun(-h / 2)) / h
    return (4 * d2 - d1) / 3
