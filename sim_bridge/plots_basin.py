"""PNG of the basin map in the style of the paper's Fig. 2 (edge: writes a file)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

if TYPE_CHECKING:
    from sim_bridge.basin import BasinResult


def plot_basin(r: BasinResult, path: str, title: str = "") -> str:
    Y, X = np.meshgrid(r.y_m, r.x_m)
    fig, ax = plt.subplots(figsize=(8, 6))
    ax.contourf(Y, X, (r.converged_monitors_off & ~r.converged).astype(float),
                levels=[0.5, 1.5], colors=["#fdd0a2"])
    ax.contourf(Y, X, r.converged.astype(float), levels=[0.5, 1.5], colors=["#9ecae1"])
    lam = np.where(np.isfinite(r.lambda_min_Q), r.lambda_min_Q, -1.0)
    c1 = ax.contour(Y, X, lam, levels=[r.sigma], colors="g", linewidths=1.5)
    c2 = ax.contour(Y, X, r.delta1_norm, levels=[r.m_delta], colors="m", linewidths=1.5)
    c3 = ax.contour(Y, X, r.L0_estimate, levels=[r.m_delta**2 / 2], colors="k",
                    linestyles="--", linewidths=1.5)
    ax.plot(r.xi_star_W_m[1], r.xi_star_W_m[0], "r*", ms=14)
    handles = [
        plt.Rectangle((0, 0), 1, 1, color="#9ecae1"),
        plt.Rectangle((0, 0), 1, 1, color="#fdd0a2"),
        c1.legend_elements()[0][0], c2.legend_elements()[0][0], c3.legend_elements()[0][0],
    ]
    ax.legend(handles, ["converges in simulation (product: no failsafe)",
                        "the law converges, a failsafe monitor trips", f"D_sigma: Q > {r.sigma} I",
                        f"D_delta: |delta1| < {r.m_delta}",
                        "estimate (46)/(51): L(0) = m_delta^2/2"], loc="lower right")
    ax.set_xlabel("y east [m]")
    ax.set_ylabel("x north [m] (target plane at x = 0)")
    ax.set_title(f"{title}: basin of attraction at z = {r.z_m:g} m "
                 f"({r.n_initial_conditions} initial conditions)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
