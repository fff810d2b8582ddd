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

Pure numpy: no I/O, no clocks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: Smallest accepted ``n^T p_i`` (cosine between a bearing and the plane normal). Below it
#: the mark is at grazing incidence or behind the camera and the features are not defined.
MIN_NORMAL_COSINE = 1e-3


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


def _polygon_area_one(pbar: Array, n: Array) -> float:
    """:func:`_polygon_area_on_plane` for one polygon (``pbar`` (N, 3), ``n`` (3,)): the
    same construction with a fraction of the numpy calls (the daemon's hot path)."""
    r = pbar - pbar.mean(axis=0)
    i_far = int(np.argmax(np.einsum("ij,ij->i", r, r)))
    e1 = r[i_far] - n * float(n @ r[i_far])
    ne1 = float(np.sqrt(e1 @ e1))
    if not ne1 > 1e-12:
        return 0.0
    e1 = e1 / ne1
    e2 = np.array([n[1] * e1[2] - n[2] * e1[1], n[2] * e1[0] - n[0] * e1[2],
                   n[0] * e1[1] - n[1] * e1[0]])
    xy = r @ np.stack([e1, e2], axis=1)  # (N, 2)
    xy = xy[np.argsort(np.arctan2(xy[:, 1], xy[:, 0]))]
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * abs(float(x[:-1] @ y[1:] - y[:-1] @ x[1:]) + float(x[-1] * y[0] - y[-1] * x[0]))


def _polygon_area_on_plane(pbar: Array, n: Array) -> Array:
    """Area of the convex polygon through the points ``pbar`` (..., N, 3) lying on a
    plane of normal ``n`` (..., 3); the vertices are ordered by angle around their
    centroid, so the result does not depend on the order of the marks."""
    if pbar.ndim == 2:
        return np.asarray(_polygon_area_one(pbar, n))
    r = pbar - pbar.mean(axis=-2, keepdims=True)
    # an orthonormal basis (e1, e2) of the plane, e1 along the farthest vertex
    i_far = np.argmax(np.einsum("...ij,...ij->...i", r, r), axis=-1)
    e1 = np.take_along_axis(r, i_far[..., None, None], axis=-2)[..., 0, :]
    e1 = e1 - n * np.einsum("...i,...i->...", n, e1)[..., None]
    ne1 = np.sqrt(np.einsum("...i,...i->...", e1, e1))
    e1 = e1 / np.where(ne1 > 1e-12, ne1, 1.0)[..., None]
    e2 = np.cross(n, e1)
    x = np.einsum("...ij,...j->...i", r, e1)
    y = np.einsum("...ij,...j->...i", r, e2)
    order = np.argsort(np.arctan2(y, x), axis=-1)
    x = np.take_along_axis(x, order, axis=-1)
    y = np.take_along_axis(y, order, axis=-1)
    area = 0.5 * np.abs(np.sum(x * np.roll(y, -1, axis=-1) - y * np.roll(x, -1, axis=-1),
                               axis=-1))
    return np.where(ne1 > 1e-12, area, 0.0)


def compute_features(p_B: Array, n_B: Array, check: bool = True) -> Features:
    """Features from the unit bearings ``p_B`` (..., N, 3) and the normal ``n_B`` (..., 3).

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
    if check:
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(n))):
            raise FeatureError("bearings or target normal contain NaN or inf")
        norms = np.sqrt(np.einsum("...ij,...ij->...i", p, p))
        if np.any(np.abs(norms - 1.0) > 1e-6):
            raise FeatureError(f"bearings must be unit vectors (norms {norms})")
        if np.any(np.abs(np.sqrt(np.einsum("...i,...i->...", n, n)) - 1.0) > 1e-6):
            raise FeatureError("target normal must be a unit vector")
    a = np.einsum("...ij,...j->...i", p, n)
    if check and np.any(a < MIN_NORMAL_COSINE):
        raise FeatureError(
            f"mark(s) {np.flatnonzero(a < MIN_NORMAL_COSINE).tolist()} behind the camera "
            f"or at grazing incidence (n^T p = {a.round(4).tolist()})"
        )
    pbar = p / np.where(a > MIN_NORMAL_COSINE, a, MIN_NORMAL_COSINE)[..., None]
    S = _polygon_area_on_plane(pbar, n)
    if check and not np.all(S > 1e-12):
        raise FeatureError(f"degenerate target image (area {S:.3g})")
    L = np.sqrt(np.maximum(S, 1e-300))
    q = p.sum(axis=-2) - n * np.log(L)[..., None]
    # Q0 = sum a_i (I - p_i p_i^T) + n n^T
    Q0 = (a.sum(axis=-1)[..., None, None] * np.eye(3)
          - np.einsum("...i,...ij,...ik->...jk", a, p, p) + n[..., :, None] * n[..., None, :])
    Q = L[..., None, None] * Q0
    lam_min = np.linalg.eigvalsh(Q)[..., 0]
    if p.ndim == 2:
        L, lam_min = float(L), float(lam_min)
    return Features(p_B=p, n_B=n, a_i=a, L=L, q=q, Q0=Q0, Q=Q, lambda_min_Q=lam_min)


def features_valid(f: Features) -> Array:
    """Per-entry validity for unchecked (batched) features: finite, every mark in
    front of the camera, non-degenerate image."""
    ok = np.all(f.a_i >= MIN_NORMAL_COSINE, axis=-1) & (np.asarray(f.L) > 1e-6)
    return ok & np.all(np.isfinite(f.q), axis=-1)


def M1(f: Features, x: Array) -> Array:
    """Lemma 3 matrix ``M1(x)`` (ERRATA section 1), linear in ``x`` (batched)."""
    p, n, a = f.p_B, f.n_B, f.a_i
    px = np.einsum("...ij,...j->...i", p, x)  # (..., N)
    pix = x[..., None, :] - p * px[..., None]  # pi_i x
    pin = n[..., None, :] - p * a[..., None]  # pi_i n
    a2 = a * a
    # sum a_i^2 (p_i^T x) pi_i
    T1 = (np.sum(a2 * px, axis=-1)[..., None, None] * np.eye(3)
          - np.einsum("...i,...ij,...ik->...jk", a2 * px, p, p))
    # sum a_i^2 p_i (pi_i x)^T   (x^T pi_i = (pi_i x)^T)
    T2 = np.einsum("...i,...ij,...ik->...jk", a2, p, pix)
    # sum a_i (pi_i x) (pi_i n)^T
    T3 = np.einsum("...i,...ij,...ik->...jk", a, pix, pin)
    L2 = (np.asarray(f.L) ** 2)[..., None, None]
    return L2 * (mv(f.Q0, x)[..., :, None] * n[..., None, :] + T1 + T2 - T3)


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
    return float(np.sqrt(_polygon_area_on_plane(P, n)))


def derotate_bearings(p_B_capture: Array, R_WB_capture: Array, R_WB_now: Array) -> Array:
    """Re-express bearings measured in the body frame at a frame's capture time in the
    current body frame: ``p_now = R_now^T R_capture p`` (latency compensation for the
    rotation; the translation over the latency is left to the law)."""
    R_now_cap = np.swapaxes(R_WB_now, -1, -2) @ R_WB_capture
    return np.asarray(p_B_capture, dtype=float) @ np.swapaxes(R_now_cap, -1, -2)
