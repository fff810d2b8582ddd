"""The law's outputs over a fixed input sequence (2 x 299 steps: the realistic and the
paper gains, a drifting vehicle, a turning attitude, frames 0-60 ms old), saved to a .npy:
rows (omega_B (3), thrust_N, filter (18), rho^, a^). `law_outputs_vs.sh REV` runs it on
an earlier commit and here and prints the largest relative differences (the kernels
against the numpy code they replaced: rounding, not behaviour).

    .venv/bin/python benchmarks/law_outputs.py OUT.npy
"""

import sys

import numpy as np

from companion.config import load_controller
from companion.frames import euler_to_R_WB
from companion.ibvs.features import bearings_from_points, compute_features
from companion.ibvs.law import LawInput, init_state, step

MARKS = np.array([[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]])
ETA_W = np.array([1.0, 0.0, 0.0])


def main() -> None:
    out = []
    for name in ("realistic.yaml", "paper.yaml"):
        cfg = load_controller("configs/" + name)
        lp = cfg.law_params()
        rho0, a0 = cfg.initial_estimates()
        R, xi = np.eye(3), np.array([-4.5, -2.0, -4.0])
        f = compute_features(bearings_from_points(MARKS, xi, R), R.T @ ETA_W)
        s = init_state(LawInput(0.0, f, R, np.zeros(3)), lp, cfg.hover_thrust_N, rho0, a0)
        for k in range(1, 300):
            R = euler_to_R_WB(*(0.02 * np.sin(0.1 * k + np.arange(3))))
            xi = xi + 0.003 * np.array([1.0, 0.5, 0.2])
            f = compute_features(bearings_from_points(MARKS, xi, R), R.T @ ETA_W)
            o = step(s, LawInput(0.02 * k, f, R, np.zeros(3), 0.03 * (k % 3)), lp)
            s = o.state
            out.append(np.r_[o.setpoint.omega_B_rad_s, o.setpoint.thrust_N, s.filt.x.ravel(),
                             s.rho_hat, s.a_hat])
    np.save(sys.argv[1], np.array(out))


if __name__ == "__main__":
    main()
