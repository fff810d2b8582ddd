"""Basin map (paper Fig. 2, eqs. 45/46/51) on the paper's scenario, coarse grid."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.daemon.failsafe import MONITORS
from sim_bridge.basin import _extents, basin_to_dir

CFG = os.path.join(os.path.dirname(__file__), "..", "configs", "paper.yaml")


@pytest.fixture(scope="module")
def basin(tmp_path_factory):
    out = tmp_path_factory.mktemp("basin")
    # the paper's scenario on a 13 x 13 grid over x in [-6, -1], y in [-4.5, 4.5]
    # (0.42 m x 0.75 m spacing), 60 s per run: enough to classify the paper's region
    # (depth converges with a ~25 s time constant at these gains)
    text = Path(CFG).read_text(encoding="utf-8").split("\nbasin:")[0]
    cfg = out / "paper_basin.yaml"
    cfg.write_text(text + "\nbasin: {x_range_m: [-6.0, -1.0], y_range_m: [-4.5, 4.5]}\n")
    return basin_to_dir(str(cfg), str(out), grid=13, duration_s=60.0, workers=2), out


def test_basin_outputs_written(basin):
    res, out = basin
    js = json.loads((out / "basin.json").read_text())
    assert len(js["converged"]) == 13 and len(js["converged"][0]) == 13
    assert (out / "basin.png").stat().st_size > 20_000
    assert res.n_initial_conditions == 169


def test_simulated_basin_covers_the_papers_extent(basin):
    """The paper reports a basin of about 6 m along y and 3 m along x around xi* for the
    law: every initial condition in that box converges with the monitors off, and the
    law's converged set through xi* is at least that large (measured on the 50 x 50 map:
    19 m x 9 m)."""
    res, _ = basin
    X, Y = np.meshgrid(res.x_m, res.y_m, indexing="ij")
    box = (np.abs(Y - 0.0) <= 3.0) & (np.abs(X + 3.0) <= 1.5)
    assert box.sum() >= 4
    assert np.all(res.converged_monitors_off[box])
    lo = replace(res, converged=res.converged_monitors_off)
    ex_x, ex_y = _extents(lo, lo.converged)
    assert ex_y >= 6.0 and ex_x >= 3.0


def test_the_map_is_the_products_with_its_monitors_on(basin):
    """`converged` is what the product does: the law converges and no monitor of the
    daemon (at its defaults) trips. The |delta1| monitor (delta1_max 2.5 = the paper's
    m_delta) refuses at once exactly the starts outside D_delta; measured on this grid:
    66 of 169 converge with the monitors on, 128 with them off, 72 delta1 and 22 Q > sigma I
    trips (at 0.5 s), none on saturation."""
    res, _ = basin
    np.testing.assert_array_equal(res.converged,
                                  res.converged_monitors_off & (res.failsafe_code == 0))
    d1_trip = res.failsafe_code == 1 + MONITORS.index("delta1")
    np.testing.assert_array_equal(d1_trip, res.delta1_norm >= 2.5)
    assert np.all(res.failsafe_t_s[d1_trip] == 0.0)
    q_trip = res.failsafe_code == 1 + MONITORS.index("q_low")
    assert q_trip.any() and np.all(res.failsafe_t_s[q_trip] >= 0.5)
    assert res.converged.sum() < res.converged_monitors_off.sum()


def test_d_sigma_region_matches_Q_at_set_point(basin):
    """D_sigma (Q > 0.3 I) around xi*: Q_xx = 0.40 at 3 m falls as 1/d, so D_sigma ends
    about 1 m behind xi* (d = 4 m); laterally ~+-1.3 m at the set point's depth."""
    res, _ = basin
    assert 1.5 <= res.d_sigma_extent_x_m <= 4.5
    assert 1.5 <= res.d_sigma_extent_y_m <= 4.5
    # the estimate of (46)/(51) is a sub-level set of |delta1|: the converged set
    # contains its part inside D_sigma
    inside = (res.L0_estimate < res.m_delta**2 / 2) & (res.lambda_min_Q > res.sigma)
    assert np.all(res.converged[inside])
