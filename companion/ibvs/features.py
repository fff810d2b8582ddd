"""Image features of the IBVS law: bearings -> q, L, Q0, Q and the Lemma 3 matrix M1.

Paper section 1 (eqs. 1a, 3, 4) and Lemma 3 (eq. 53), with the corrections of
ERRATA.md section 1:

- ``p_i``: unit bearings of the N >= 3 coplanar marks, in the body frame.
- ``n``: the unit normal of the target plane in the body frame, pointing from the camera
  towards the target (``n = R^T eta``), so that ``a_i = n^T p_i = d / r_i > 0``.
- ``L = sqrt(S)``, S the area of the polygon ``pbar_i = p_i / (n^T p_i)`` (the marks
  projected on the plane at unit distance along ``n``), so ``L d = l = sqrt(A)``
  (eq. 4 reads ``L d = 1/(m a)``, i.e. ``a = 1/(m l)``).
- ``q = sum_i p_i - n ln L`` (ERRATA: the print's ``+ n ln L`` uses the outward normal).
- ``Q0 = sum_i a_i pi_i + n n^T``, ``pi_i = I - p_i p_i^T``; ``Q = L Q0``.
- With ``W = V / l``: ``dq/dt = -sk(Omega) q - Q W`` (eq. 7a).
- Lemma 3: for ``dx/dt = -sk(Omega) x + y``,
  ``d(Qx)/dt = -sk(Omega) Q x + Q y + M1(x) W`` with
  ``M1(x) = L^2 [Q0 x n^T + sum_i a_i (a_i ((p_i^T x) I + p_i x^T) - pi_i x n^T) pi_i]``.

The arithmetic is in ``feature_kernels`` (and Lemma 3 in ``kernels.m1_k``): one copy,
compiled with numba when installed. Pure: no I/O, no clocks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

import companion.ibvs.feature_kernels as fk
import companion.ibvs.kernels as kn
from companion.ibvs.law_kernels import pack_measurement
from companion.jit import kernel_array

Array = NDArray[np.float64]

#: Smallest accepted ``n^T p_i`` (cosine between a bearing and the plane normal). Below it
#: the mark is at grazing incidence or behind the camera and the features are not defined.
MIN_NORMAL_COSINE = fk.MIN_COS


class FeatureError(ValueError):
    """The measurement cannot give valid IBVS features (named reason in the message)."""


@dataclass(frozen=True)
class Features:
    """Image features at one instant, all in the body frame. Every array may carry
    leading batch dimensions ``...`` (one set of features per initial condition)."""

    p_B: Array  # (..., N, 3) unit bearings of the marks
    n_B: Array  # (..., 3) unit target normal, camera -> target
    a_i: Array  # (..., N) n^T p_i
    L: Array | float  # (...) image length sqrt(S) = l / d
    q: Array  # (..., 3) sum p_i - n ln L
    Q0: Array  # (..., 3, 3)
    Q: Array  # (..., 3, 3) = L Q0
    lambda_min_Q: Array | float  # (...) smallest eigenvalue of Q (the Q > sigma I check)


def mv(A: Array, x: Array) -> Array:
    """Batched matrix-vector product ``A x`` over leading dimensions."""
    return (A @ x[..., None])[..., 0]


def _area(pts: Array, n: Array) -> float:
    """Area of the convex polygon through ``pts`` (N, 3) on the plane of normal ``n``
    (``feature_kernels.area_k``: ordered by angle, so independent of the marks'
    order)."""
    p = kernel_array(np.ascontiguousarray(pts, dtype=float).ravel())
    return float(fk.area_k(p, np.ones(len(pts)), 0, len(pts), float(n[0]), float(n[1]),
                           float(n[2])))


def _run_features(p: Array, n: Array) -> Array:
    """``feature_kernels.features_k`` on one set of bearings or a batch (compiled, or
    as plain Python on lists: the same numbers)."""
    n_marks = p.shape[-2]
    width = fk.NF0 + n_marks
    if fk.KERNELS.compiled:
        out = np.empty(p.shape[:-2] + (width,))
        if p.ndim == 2:
            fk.features_k(kernel_array(np.ascontiguousarray(p).ravel()), kernel_array(n),
                          n_marks, out)
        else:
            fk.features_batch_k(kernel_array(p.reshape(-1, 3 * n_marks)),
                                kernel_array(n.reshape(-1, 3)), n_marks, out.reshape(-1, width))
        return out
    if p.ndim == 2:
        o = [0.0] * width
        fk.features_k(p.ravel().tolist(), n.tolist(), n_marks, o)
        return np.array(o)
    rows = [[0.0] * width for _ in range(int(np.prod(p.shape[:-2])))]
    fk.features_batch_k(p.reshape(-1, 3 * n_marks).tolist(), n.reshape(-1, 3).tolist(),
                        n_marks, rows)
    return np.array(rows).reshape(p.shape[:-2] + (width,))


def compute_features(p_B: Array, n_B: Array, check: bool = True) -> Features:
    """Features from the unit bearings ``p_B`` (..., N, 3) and the normal ``n_B`` (..., 3)
    (``feature_kernels.features_k``).

    With ``check`` (the default) it raises :class:`FeatureError` for fewer than 3 marks,
    non-finite input, a bearing or normal that is not unit length, a mark behind the
    camera or at grazing incidence, or a degenerate (zero-area) target image. Batch
    users pass ``check=False`` and screen entries with :func:`features_valid`.
    """
    p = np.asarray(p_B, dtype=float)
    n = np.asarray(n_B, dtype=float)
    if p.ndim < 2 or p.shape[-1] != 3:
        raise FeatureError(f"bearings must have shape (N, 3), got {p.shape}")
    if p.shape[-2] < 3:
        raise FeatureError(f"need at least 3 marks, got {p.shape[-2]}")
    if n.shape != p.shape[:-2] + (3,):
        raise FeatureError(f"target normal must have shape {p.shape[:-2] + (3,)}, got {n.shape}")
    out = _run_features(p, n)
    if check:
        status = int(out[fk.F_STATUS]) if p.ndim == 2 else int(np.max(out[..., fk.F_STATUS]))
        if status:
            _raise_feature_error(status, p, n, out)
    L, lam = out[..., fk.F_L], out[..., fk.F_LAM]
    mat = p.shape[:-2] + (3, 3)
    return Features(p_B=p, n_B=n, a_i=out[..., fk.F_A:], L=float(L) if p.ndim == 2 else L,
                    q=out[..., fk.F_Q:fk.F_Q + 3],
                    Q0=out[..., fk.F_Q0:fk.F_Q0 + 9].reshape(mat),
                    Q=out[..., fk.F_QM:fk.F_QM + 9].reshape(mat),
                    lambda_min_Q=float(lam) if p.ndim == 2 else lam)


def _raise_feature_error(status: int, p: Array, n: Array, out: Array) -> None:
    """The named reason of a failed check, in the checks' order."""
    if status & fk.BAD_FINITE:
        raise FeatureError("bearings or target normal contain NaN or inf")
    if status & fk.BAD_BEARING_NORM:
        norms = np.sqrt(np.einsum("...ij,...ij->...i", p, p))
        raise FeatureError(f"bearings must be unit vectors (norms {norms})")
    if status & fk.BAD_NORMAL_NORM:
        raise FeatureError("target normal must be a unit vector")
    a = out[..., fk.F_A:]
    if status & fk.BAD_BEHIND:
        raise FeatureError(
            f"mark(s) {np.flatnonzero(a < MIN_NORMAL_COSINE).tolist()} behind the camera "
            f"or at grazing incidence (n^T p = {a.round(4).tolist()})"
        )
    S = out[..., fk.F_S]
    raise FeatureError(f"degenerate target image (area {S:.3g})")


def features_valid(f: Features) -> Array:
    """Per-entry validity for unchecked (batched) features: finite, every mark in
    front of the camera, non-degenerate image."""
    ok = np.all(f.a_i >= MIN_NORMAL_COSINE, axis=-1) & (np.asarray(f.L) > 1e-6)
    return ok & np.all(np.isfinite(f.q), axis=-1)


def M1(f: Features, x: Array) -> Array:
    """Lemma 3 matrix ``M1(x)`` (ERRATA section 1), linear in ``x`` (batched);
    ``kernels.m1_k``."""
    m = pack_measurement(0.0, 0.0, np.eye(3), f, np.zeros(3))
    n_marks = np.shape(f.p_B)[-2]
    xx = np.asarray(x, dtype=float)
    batch = np.broadcast_shapes(m.shape[:-1], xx.shape[:-1])
    m2 = np.broadcast_to(m, batch + m.shape[-1:]).reshape(-1, m.shape[-1])
    x2 = np.broadcast_to(xx, batch + (3,)).reshape(-1, 3)
    out = [kn.m1_k(m2[i], n_marks, tuple(x2[i])) for i in range(len(m2))]
    return np.array(out, dtype=float).reshape(batch + (3, 3))


def bearings_from_points(P_W_m: Array, xi_W_m: Array, R_WB: Array) -> Array:
    """Exact unit bearings ``p_i = R^T (P_i - xi) / |P_i - xi|`` of world points, as a
    perfect camera at the vehicle's origin would see them (simulation ground truth).
    ``xi_W_m`` (..., 3) and ``R_WB`` (..., 3, 3) may be batched."""
    d = np.asarray(P_W_m, dtype=float) - np.asarray(xi_W_m, dtype=float)[..., None, :]
    d = d @ R_WB
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def image_length_scale(P_W_m: Array) -> float:
    """``l = sqrt(A)`` of a planar convex target (its area's square root) [m]."""
    P = np.asarray(P_W_m, dtype=float)
    c = P.mean(axis=0)
    _u, _s, vt = np.linalg.svd(P - c)
    n = vt[2]
    return float(np.sqrt(_area(P, n)))


def derotate_bearings(p_B_capture: Array, R_WB_capture: Array, R_WB_now: Array) -> Array:
    """Re-express bearings measured in the body frame at a frame's capture time in the
    current body frame: ``p_now = R_now^T R_capture p`` (latency compensation for the
    rotation; the translation over the latency is left to the law)."""
    R_now_cap = np.swapaxes(R_WB_now, -1, -2) @ R_WB_capture
    return np.asarray(p_B_capture, dtype=float) @ np.swapaxes(R_now_cap, -1, -2)
