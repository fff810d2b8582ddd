"""The vectorised ideal plant used by the basin map agrees with the reference plant."""

from __future__ import annotations

import numpy as np

from companion.frames import exp_so3
from sim_bridge import plant


def test_batch_ideal_step_matches_reference_plant():
    vp = plant.VehicleParams(mass_kg=5.0, inertia_kg_m2=(0.1, 0.1, 0.2), drag_1_s=0.25)
    rng = np.random.default_rng(1)
    B = 5
    p0 = rng.normal(size=(B, 3))
    v0 = rng.normal(size=(B, 3))
    R0 = exp_so3(rng.normal(size=(B, 3)) * 0.3)
    om = rng.normal(size=(B, 3)) * 0.3
    T = 49.05 * (1 + 0.1 * rng.normal(size=B))
    p, v, R = p0, v0, R0
    for _ in range(50):  # 1 s at 20 ms
        p, v, R = plant.step_ideal_batch(p, v, R, om, T, 0.02, vp, n_sub=2)
    for b in range(B):
        s = plant.initial_state(p0[b], R0[b], v0[b], params=vp)
        cmd = plant.PlantCommand(om[b], float(T[b]))
        for _ in range(1000):
            s = plant.step(s, cmd, 1e-3, vp)
        # RK4 at 10 ms vs RK4 at 1 ms: both ~1e-9 accurate on this smooth motion
        assert np.abs(s.p_W_m - p[b]).max() < 1e-7
        assert np.abs(s.v_W_m_s - v[b]).max() < 1e-7
        assert np.abs(s.R_WB - R[b]).max() < 1e-12
