"""The camera's latency measured from the motion of the image against the autopilot's
attitude (pure: arrays in, a result out; no I/O, no clocks).

For a source without capture timestamps (GStreamer, RTSP) the daemon stamps each frame
"receive time - ``camera.latency_s``" on the autopilot's clock. This measures that
latency on the bench: the vehicle held by hand in front of the target and turned about
all axes (props off). A fixed direction seen in the body frame moves only by the body's
rotation, so the mean bearing of the marks ``m_k`` of frame ``k`` and that of frame
``k + S`` obey ``m_{k+S} = R_rel^T m_k``, with ``R_rel = R(t_k)^T R(t_{k+S})`` the
attitude's rotation between the two capture times (translation moves them by
``|v| S dt / d``, a few mrad at most for a hand's motion at metres). With the wrong
latency the capture times are shifted, ``R_rel`` is the rotation of another interval,
and the residual grows as ``|omega(t + S dt) - omega(t)| * error``. The fit minimises the
mean squared residual over a grid of latencies (1 ms steps), refined by a parabola
through the three best points.

No estimate (``latency_s`` None, ``reason`` says why) without enough frames, or when the
rotation is too slow to tell latencies apart, or when the best is at the grid's edge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.frames import exp_so3, log_so3

Array = NDArray[np.float64]

SPAN = 3  # frames between the compared pairs (0.1 s at 30 fps)
MIN_FRAMES = 60
MIN_RATE_RAD_S = 0.15  # rms body rate over the record: below, latencies blur together


@dataclass(frozen=True)
class LatencyFit:
    latency_s: float | None  # receive - capture, on the autopilot clock as mapped
    residual_rad: float  # rms residual at the best latency (the floor: noise, translation)
    residual_at_zero_rad: float  # at latency 0, for comparison
    rate_rms_rad_s: float  # the body rate's rms over the frames
    n_pairs: int
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.latency_s is not None


class _AttitudeTrack:
    """Attitude at any instant of the samples' span: geodesic between neighbours
    (``companion.frames.slerp_R`` for arrays of instants, each interval's log computed
    once: the fit asks for every frame at some 300 latencies)."""

    def __init__(self, t_s: Array, R_WB: Array) -> None:
        order = np.argsort(t_s, kind="stable")
        self.t = np.asarray(t_s, dtype=float)[order]
        self.R = np.asarray(R_WB, dtype=float)[order]
        self.w = log_so3(np.swapaxes(self.R[:-1], -1, -2) @ self.R[1:])  # (M-1, 3)

    def at(self, t: Array) -> Array:
        i = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, self.t.size - 2)
        a = (t - self.t[i]) / np.maximum(self.t[i + 1] - self.t[i], 1e-9)
        return self.R[i] @ exp_so3(a[..., None] * self.w[i])


def fit_latency(rx_boot_s: Array, dirs_B: Array, att_t_s: Array, att_R_WB: Array,
                max_latency_s: float = 0.3, step_s: float = 0.001) -> LatencyFit:
    """The latency from frames (receive times mapped to the autopilot clock, ``rx_boot_s``
    (K,); unit mean bearings of the marks in the body frame, ``dirs_B`` (K, 3)) and the
    attitude samples (``att_t_s`` (M,), ``att_R_WB`` (M, 3, 3)); module docstring."""
    rx = np.asarray(rx_boot_s, dtype=float)
    m = np.asarray(dirs_B, dtype=float)
    m = m / np.linalg.norm(m, axis=1, keepdims=True)
    track = _AttitudeTrack(att_t_s, att_R_WB)
    taus = np.arange(0.0, max_latency_s + 0.5 * step_s, step_s)
    # pairs whose capture times stay inside the attitude record for every latency
    ok = (rx[:-SPAN] - max_latency_s >= track.t[0]) & (rx[SPAN:] <= track.t[-1])
    i0 = np.flatnonzero(ok)
    if i0.size < MIN_FRAMES:
        return LatencyFit(None, np.nan, np.nan, np.nan, int(i0.size),
                          f"{i0.size} frame pairs inside the attitude record; at least "
                          f"{MIN_FRAMES} needed (a longer run)")
    i1 = i0 + SPAN
    rate = float(np.sqrt(np.mean(np.sum(
        (log_so3(np.swapaxes(track.at(rx[i0]), -1, -2) @ track.at(rx[i1]))
         / (rx[i1] - rx[i0])[:, None]) ** 2, axis=1))))
    cost = np.empty(taus.size)
    for j, tau in enumerate(taus):
        Ra, Rb = track.at(rx[i0] - tau), track.at(rx[i1] - tau)
        rel = np.swapaxes(Ra, -1, -2) @ Rb  # R(t_a)^T R(t_b)
        pred = np.einsum("kji,kj->ki", rel, m[i0])  # R_rel^T m_a
        cost[j] = float(np.mean(np.sum((m[i1] - pred) ** 2, axis=1)))
    res0 = float(np.sqrt(cost[0]))
    if rate < MIN_RATE_RAD_S:
        return LatencyFit(None, res0, res0, rate, int(i0.size),
                          f"the vehicle turned at {rate:.2f} rad/s rms; turn it by hand "
                          f"about all axes at {MIN_RATE_RAD_S:g} rad/s or more")
    j = int(np.argmin(cost))
    if j == 0 or j == taus.size - 1:
        return LatencyFit(None, float(np.sqrt(cost[j])), res0, rate, int(i0.size),
                          f"the best latency is at the edge of 0..{max_latency_s:g} s "
                          f"({taus[j]:.3f} s): not a minimum")
    c0, c1, c2 = cost[j - 1], cost[j], cost[j + 1]
    den = c0 - 2.0 * c1 + c2
    off = 0.5 * (c0 - c2) / den if den > 0.0 else 0.0
    return LatencyFit(float(taus[j] + off * step_s), float(np.sqrt(c1)), res0, rate,
                      int(i0.size))
