"""Deterministic wind: mean + periodic 1-cos gusts + band-limited turbulence + scripted
gust events. Everything is a pure function of time (no state, no global RNG), so a
simulation that samples the wind at any rate, in any order, sees the same field.

- Periodic gusts: gust ``k`` occupies ``[k P, k P + P/2]`` (``P = gust_period_s``) with
  the shape ``A/2 (1 - cos(2 pi (t - k P) / (P/2)))`` (peak ``A = gust_amplitude_m_s``),
  along a horizontal direction drawn (seeded) per gust. The wind is calm in between.
- Turbulence: per axis, a fixed sum of ``N_SINES`` sinusoids with log-spaced frequencies
  in ``[TURB_F_MIN_HZ, TURB_F_MAX_HZ]``, seeded random phases and a Dryden-like
  ``1/(1 + (f/f_c)^2)`` power weighting, scaled so that the long-run standard deviation
  of each axis is exactly ``turbulence_std_m_s``.
- :class:`GustEvent`: one scripted gust for fault scripts ("3 m/s from the east at
  t = 10 s for 2 s"), as a step or a 1-cos pulse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]

N_SINES = 16
TURB_F_MIN_HZ = 0.02
TURB_F_MAX_HZ = 2.0
TURB_F_CORNER_HZ = 0.3
GUST_SHAPES = ("step", "1-cos")


def _num(name: str, v: object, lo: float | None = None, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x}")
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {x}")
    return x


def _vec3(name: str, v: object) -> tuple[float, float, float]:
    try:
        t = tuple(v)  # type: ignore[call-overload]
    except TypeError as exc:
        raise ValueError(f"{name} must be a list of 3 numbers, got {v!r}") from exc
    if len(t) != 3:
        raise ValueError(f"{name} must have 3 elements, got {len(t)}")
    a, b, c = (_num(f"{name}[{i}]", x) for i, x in enumerate(t))
    return a, b, c


@dataclass(frozen=True)
class WindParams:
    """Wind field parameters (NED, m/s). All zero: calm air."""

    mean_W_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_amplitude_m_s: float = 0.0
    gust_period_s: float = 10.0
    turbulence_std_m_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean_W_m_s", _vec3("mean_W_m_s", self.mean_W_m_s))
        object.__setattr__(self, "gust_amplitude_m_s",
                           _num("gust_amplitude_m_s", self.gust_amplitude_m_s, 0.0))
        object.__setattr__(self, "gust_period_s",
                           _num("gust_period_s", self.gust_period_s, 0.0, lo_open=True))
        object.__setattr__(self, "turbulence_std_m_s",
                           _num("turbulence_std_m_s", self.turbulence_std_m_s, 0.0))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        object.__setattr__(self, "seed", int(self.seed))


@dataclass(frozen=True)
class GustEvent:
    """One scripted gust added to the wind: ``amplitude_W_m_s`` from ``start_s`` for
    ``duration_s``; ``shape`` ``"step"`` (rectangular) or ``"1-cos"`` (smooth pulse
    peaking at ``amplitude_W_m_s`` half-way)."""

    start_s: float
    duration_s: float
    amplitude_W_m_s: tuple[float, float, float]
    shape: str = "step"

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_s", _num("start_s", self.start_s))
        object.__setattr__(self, "duration_s",
                           _num("duration_s", self.duration_s, 0.0, lo_open=True))
        object.__setattr__(self, "amplitude_W_m_s",
                           _vec3("amplitude_W_m_s", self.amplitude_W_m_s))
        if self.shape not in GUST_SHAPES:
            raise ValueError(f"shape must be one of {GUST_SHAPES}, got {self.shape!r}")


@dataclass(frozen=True)
class _Tables:
    omega: tuple[float, ...]  # rad/s, per sine
    amp: tuple[tuple[float, ...], ...]  # [axis][sine]
    phase: tuple[tuple[float, ...], ...]
    gust_dir: tuple[tuple[float, float], ...]  # horizontal unit vectors, cycled


@lru_cache(maxsize=64)
def _tables(seed: int, std: float) -> _Tables:
    rng = np.random.default_rng([seed, 0x57494E44])  # "WIND"
    f = np.geomspace(TURB_F_MIN_HZ, TURB_F_MAX_HZ, N_SINES)
    # frequency-band widths (log spacing) times a first-order Dryden-like PSD
    df = f * (math.log(TURB_F_MAX_HZ / TURB_F_MIN_HZ) / (N_SINES - 1))
    w = df / (1.0 + (f / TURB_F_CORNER_HZ) ** 2)
    a = np.sqrt(w / w.sum()) * std * math.sqrt(2.0)  # sum a^2/2 = std^2
    phase = rng.uniform(0.0, 2.0 * math.pi, size=(3, N_SINES))
    ang = rng.uniform(0.0, 2.0 * math.pi, size=256)
    return _Tables(
        omega=tuple((2.0 * math.pi * f).tolist()),
        amp=tuple(tuple(a.tolist()) for _ in range(3)),
        phase=tuple(tuple(p.tolist()) for p in phase),
        gust_dir=tuple((math.cos(x), math.sin(x)) for x in ang.tolist()),
    )


def gust_at(t_s: float, event: GustEvent) -> Vec:
    """Wind contribution [m/s, NED] of one scripted gust at time ``t_s``."""
    return np.array(_gust_scale(float(t_s), event)) * np.array(event.amplitude_W_m_s)


def _gust_scale(t: float, ev: GustEvent) -> float:
    s = (t - ev.start_s) / ev.duration_s
    if s < 0.0 or s >= 1.0:
        return 0.0
    if ev.shape == "step":
        return 1.0
    return 0.5 * (1.0 - math.cos(2.0 * math.pi * s))


def wind_at(t_s: float, params: WindParams, events: tuple[GustEvent, ...] = ()) -> Vec:
    """Wind velocity [m/s, NED] at ``t_s``: mean + periodic gusts + turbulence + the
    scripted ``events``. Pure and deterministic (same inputs, same output)."""
    t = float(t_s)
    if not math.isfinite(t):
        raise ValueError(f"t_s must be finite, got {t_s!r}")
    w0, w1, w2 = params.mean_W_m_s
    A = params.gust_amplitude_m_s
    std = params.turbulence_std_m_s
    if A > 0.0 or std > 0.0:
        tb = _tables(params.seed, std)
        if A > 0.0:
            P = params.gust_period_s
            k = math.floor(t / P)
            tau = t - k * P
            if tau < 0.5 * P:
                g = 0.5 * A * (1.0 - math.cos(4.0 * math.pi * tau / P))
                dx, dy = tb.gust_dir[k % len(tb.gust_dir)]
                w0 += g * dx
                w1 += g * dy
        if std > 0.0:
            om = tb.omega
            acc = [0.0, 0.0, 0.0]
            for ax in range(3):
                am, ph = tb.amp[ax], tb.phase[ax]
                acc[ax] = sum(am[i] * math.sin(om[i] * t + ph[i]) for i in range(N_SINES))
            w0 += acc[0]
            w1 += acc[1]
            w2 += acc[2]
    for ev in events:
        s = _gust_scale(t, ev)
        if s != 0.0:
            a0, a1, a2 = ev.amplitude_W_m_s
            w0 += s * a0
            w1 += s * a1
            w2 += s * a2
    return np.array([w0, w1, w2])
