"""PNG plots of a closed-loop run in the style of the paper's Fig. 3 and Fig. 4 (edge:
writes files)."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

if TYPE_CHECKING:
    from sim_bridge.simulate import SimResult


def plot_all(res: SimResult, out_dir: str, title: str = "") -> list[str]:
    """Write position/attitude, 3-D path, image trajectories and observer plots."""
    paths = [
        _pos_att(res, os.path.join(out_dir, "position_attitude.png"), title),
        _path3d(res, os.path.join(out_dir, "path_3d.png"), title),
        _image(res, os.path.join(out_dir, "image_trajectories.png"), title),
        _observer(res, os.path.join(out_dir, "observer_W_F.png"), title),
    ]
    return paths


def _pos_att(res: SimResult, path: str, title: str) -> str:
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    t = res.t_s
    for i, n in enumerate("xyz"):
        ax[0].plot(t, res.p_W_m[:, i], label=f"{n} [m]")
        if np.all(np.isfinite(res.xi_star_W_m)):
            ax[0].axhline(res.xi_star_W_m[i], ls=":", lw=0.8, color=f"C{i}")
    ax[0].set_ylabel("position NED [m]")
    ax[0].legend(loc="right")
    for i, n in enumerate(("roll", "pitch", "yaw")):
        ax[1].plot(t, np.degrees(res.euler_rad[:, i]), label=n)
    ax[1].set_ylabel("attitude [deg]")
    ax[1].legend(loc="right")
    ax[2].plot(t, res.thrust_N, label="thrust (true)")
    ax[2].plot(t, res.thrust_sp_N, "--", label="thrust setpoint")
    ax[2].set_ylabel("thrust [N]")
    ax[2].set_xlabel("time [s]")
    ax[2].legend(loc="right")
    fig.suptitle(f"{title}: position and attitude (Fig. 3 style)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _path3d(res: SimResult, path: str, title: str) -> str:
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    p = res.p_W_m
    ax.plot(p[:, 0], p[:, 1], -p[:, 2], label="path")
    ax.scatter(*p[0, :2], -p[0, 2], color="g", label="start")
    if np.all(np.isfinite(res.xi_star_W_m)):
        s = res.xi_star_W_m
        ax.scatter(s[0], s[1], -s[2], color="r", marker="*", s=80, label="xi*")
    ax.set_xlabel("x north [m]")
    ax.set_ylabel("y east [m]")
    ax.set_zlabel("height [m]")
    ax.legend()
    ax.set_title(f"{title}: 3-D motion")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _image(res: SimResult, path: str, title: str) -> str:
    """The marks in the scaled image plane of the camera's optical axis (body x for the
    forward camera): (p_y / p_x, p_z / p_x)."""
    b = res.bearings_B
    axis = np.argmax(np.abs(b[0].mean(axis=0)))
    others = [i for i in range(3) if i != axis]
    u = b[:, :, others[0]] / b[:, :, axis]
    v = b[:, :, others[1]] / b[:, :, axis]
    fig, ax = plt.subplots(figsize=(6, 6))
    for i in range(b.shape[1]):
        ax.plot(u[:, i], v[:, i], lw=1)
        ax.plot(u[0, i], v[0, i], "go", ms=4)
        ax.plot(u[-1, i], v[-1, i], "r*", ms=8)
    ax.set_xlabel("image right (scaled)")
    ax.set_ylabel("image down (scaled)")
    ax.invert_yaxis()
    ax.set_aspect("equal")
    ax.set_title(f"{title}: target image (start o, end *)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _observer(res: SimResult, path: str, title: str) -> str:
    fig, ax = plt.subplots(3, 2, figsize=(10, 7), sharex=True)
    for i, n in enumerate("xyz"):
        ax[i, 0].plot(res.t_s, res.W[:, i], "b", label=f"W_{n}")
        ax[i, 0].plot(res.t_s, res.W_hat[:, i], "r--", label=f"W^_{n}")
        ax[i, 1].plot(res.t_s, res.F[:, i], "b", label=f"F_{n}")
        ax[i, 1].plot(res.t_s, res.F_hat[:, i], "r--", label=f"F^_{n}")
        ax[i, 0].legend(loc="right")
        ax[i, 1].legend(loc="right")
    ax[2, 0].set_xlabel("time [s]")
    ax[2, 1].set_xlabel("time [s]")
    fig.suptitle(f"{title}: observer (Fig. 4 style; true blue, estimate red dashed)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
