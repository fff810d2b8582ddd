"""IBVS section of ``companion analyze``: the daemon's internal state in its tlog (pure).

Reads what ``docs/daemon_log_format.md`` / :mod:`companion.daemon.logmsgs` define:

* DEBUG_FLOAT_ARRAY ``ibvs`` (array_id 1): one 58-float vector per law tick
  (:data:`~companion.daemon.logmsgs.IBVS_LAYOUT`): delta1 (image error), the observer's
  W_hat / F_hat, a^, rho^, T, latency, phase ...;
* NAMED_VALUE_FLOAT ``state`` (phase every tick), ``img_err``, ``a_hat``, ``rho_hat``,
  ``T_N``, ``lat_ms``, ``hover_thr`` -- used when the vector is absent;
* STATUSTEXT ``companion: t=<s> SRC -> DST: reason`` -- every state transition, so every
  failsafe with its cause.

Times are tlog record times, seconds since the log's first record (as in
:mod:`companion.logs.analyze`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.daemon.logmsgs import IBVS_ARRAY_ID, IBVS_LAYOUT
from companion.daemon.states import Phase
from companion.logs.analyze import StatusText, runs
from companion.logs.columns import MessageColumns

Array = NDArray[np.float64]
_SLICES = {name: slice(i, i + n) for name, i, n in IBVS_LAYOUT}
_TRANSITION = re.compile(r"^companion: t=(-?[\d.]+) (\w+) -> (\w+): ?(.*)$", re.S)
DEFAULT_CONVERGE_FRAC = 0.05


@dataclass(frozen=True)
class Transition:
    t_s: float  # tlog time of the STATUSTEXT
    t_autopilot_s: float  # the daemon's own stamp (autopilot clock)
    src: str
    dst: str
    reason: str


@dataclass(frozen=True)
class PhaseSpan:
    phase: str
    t_start_s: float
    t_end_s: float


@dataclass(frozen=True)
class Stats:
    mean: float
    p50: float
    p95: float
    max: float


@dataclass(frozen=True)
class IbvsSeries:
    """Per law tick (from the ``ibvs`` vector, or NAMED_VALUE_FLOAT when absent: then the
    vector-only arrays are empty (0, 3))."""

    t_s: Array
    img_err: Array  # |delta1|
    delta1: Array  # (n, 3)
    W_hat: Array  # (n, 3)
    F_hat: Array  # (n, 3)
    a_hat: Array
    rho_hat: Array
    T_N: Array
    latency_ms: Array
    omega_law: Array  # (n, 3) rad/s
    omega_sent: Array  # (n, 3) rad/s
    throttle: Array


@dataclass(frozen=True)
class IbvsSummary:
    source: str  # "DEBUG_FLOAT_ARRAY" or "NAMED_VALUE_FLOAT"
    n_ticks: int
    law_rate_hz: float
    t_first_tick_s: float
    img_err_initial: float
    img_err_final: float
    img_err_min: float
    converge_threshold: float  # max(abs tol, frac x initial error)
    t_converge_s: float | None  # after the first tick; None: not below threshold at the end
    a_hat_initial: float
    a_hat_final: float
    rho_hat_initial: float
    rho_hat_final: float
    T_N_final: float
    W_hat_final: tuple[float, ...]
    F_hat_final: tuple[float, ...]
    latency_ms: Stats | None
    hover_throttle: float | None
    # the sink monitor while servoing (companion.daemon.sink): the autopilot's vertical
    # speed (down +, m/s) and the window's thrust deficit (m/s^2): how near it came to trip
    sink_m_s: Stats | None
    sink_deficit_m_s2: Stats | None
    # the in-flight hover estimate (companion.daemon.hover_adapt) at each of those samples
    hover_estimate: Stats | None
    phases: tuple[PhaseSpan, ...]
    transitions: tuple[Transition, ...]
    failsafes: tuple[Transition, ...]  # transitions into FAILSAFE, with their reasons


def _stats(x: Array) -> Stats | None:
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return None
    return Stats(float(x.mean()), float(np.percentile(x, 50)), float(np.percentile(x, 95)),
                 float(x.max()))


def _phase_name(v: float) -> str:
    try:
        return Phase(round(v)).name
    except ValueError:
        return f"PHASE_{v:g}"


def transitions(texts: tuple[StatusText, ...]) -> tuple[Transition, ...]:
    out = []
    for st in texts:
        m = _TRANSITION.match(st.text)
        if m:
            out.append(Transition(st.t_s, float(m.group(1)), m.group(2), m.group(3),
                                  m.group(4).strip()))
    return tuple(out)


def _named(nvf: MessageColumns | None, name: str, t0: float) -> tuple[Array, Array]:
    if nvf is None or len(nvf) == 0:
        return np.zeros(0), np.zeros(0)
    m = nvf.fields["name"] == name
    return nvf.t_s[m] - t0, nvf.fields["value"][m].astype(np.float64)


def ibvs_series(nvf: MessageColumns | None, dfa: MessageColumns | None, t0: float
                ) -> tuple[str, IbvsSeries] | None:
    if dfa is not None and len(dfa):
        m = (dfa.fields["name"] == "ibvs") & (dfa.fields["array_id"] == IBVS_ARRAY_ID)
        if m.any():
            d = dfa.fields["data"][m].astype(np.float64)
            g = {k: d[:, s] for k, s in _SLICES.items()}
            return "DEBUG_FLOAT_ARRAY", IbvsSeries(
                t_s=dfa.t_s[m] - t0, img_err=np.linalg.norm(g["delta1"], axis=1),
                delta1=g["delta1"], W_hat=g["W_hat"], F_hat=g["F_hat"], a_hat=g["a_hat"][:, 0],
                rho_hat=g["rho_hat"][:, 0], T_N=g["T_N"][:, 0],
                latency_ms=1000.0 * g["latency_s"][:, 0], omega_law=g["omega_law"],
                omega_sent=g["omega_sent"], throttle=g["throttle"][:, 0])
    t, err = _named(nvf, "img_err", t0)
    if len(t) == 0:
        return None

    def same(name: str) -> Array:
        tt, v = _named(nvf, name, t0)
        return v if len(v) == len(t) else np.interp(t, tt, v) if len(v) else np.full(len(t),
                                                                                     np.nan)

    e3 = np.zeros((0, 3))
    return "NAMED_VALUE_FLOAT", IbvsSeries(
        t_s=t, img_err=err, delta1=e3, W_hat=e3, F_hat=e3, a_hat=same("a_hat"),
        rho_hat=same("rho_hat"), T_N=same("T_N"), latency_ms=same("lat_ms"), omega_law=e3,
        omega_sent=e3, throttle=same("thr"))


def _tick_intervals_s(dfa: MessageColumns | None) -> Array:
    """Law tick intervals in the autopilot's clock, as the daemon stamped each tick
    (``time_usec``): exact whatever the log's record times did (a SITL speed-up, a
    lockstep flight whose wall time follows the CPU)."""
    assert dfa is not None
    m = (dfa.fields["name"] == "ibvs") & (dfa.fields["array_id"] == IBVS_ARRAY_ID)
    return np.diff(dfa.fields["time_usec"][m].astype(np.float64) * 1e-6)


def convergence_time(t_s: Array, err: Array, threshold: float) -> float | None:
    """Time after ``t_s[0]`` from which ``err`` stays <= ``threshold``."""
    if len(err) == 0 or not err[-1] <= threshold:
        return None
    above = np.flatnonzero(~(err <= threshold))
    k = 0 if len(above) == 0 else int(above[-1]) + 1
    return float(t_s[k] - t_s[0])


def summarize_ibvs(nvf: MessageColumns | None, dfa: MessageColumns | None,
                   texts: tuple[StatusText, ...], t0: float, t_end_s: float,
                   converge_frac: float = DEFAULT_CONVERGE_FRAC, converge_abs: float = 0.0
                   ) -> tuple[IbvsSummary, IbvsSeries] | None:
    """None when the log holds none of the daemon's state (no ticks and no transitions)."""
    if not 0.0 < converge_frac < 1.0 or converge_abs < 0.0:
        raise ValueError(f"need 0 < converge_frac < 1 and converge_abs >= 0, got "
                         f"{converge_frac}, {converge_abs}")
    got = ibvs_series(nvf, dfa, t0)
    trans = transitions(texts)
    tp, pv = _named(nvf, "state", t0)
    if got is None and not trans and len(tp) == 0:
        return None
    source, s = got if got is not None else ("NAMED_VALUE_FLOAT", ibvs_series_empty())
    phases = tuple(PhaseSpan(str(p), a, b)
                   for p, a, b in runs([_phase_name(v) for v in pv.tolist()], tp, t_end_s))
    _, hv = _named(nvf, "hover_thr", t0)
    n = len(s.t_s)
    nan = float("nan")

    def first(x: Array) -> float:
        return float(x[0]) if len(x) else nan

    def last(x: Array) -> float:
        return float(x[-1]) if len(x) else nan

    e0 = first(s.img_err)
    thr = max(converge_abs, converge_frac * e0) if n else nan
    dt = _tick_intervals_s(dfa) if source == "DEBUG_FLOAT_ARRAY" else np.diff(s.t_s)
    return IbvsSummary(
        source=source, n_ticks=n,
        law_rate_hz=1.0 / float(np.median(dt)) if len(dt) and np.median(dt) > 0 else 0.0,
        t_first_tick_s=first(s.t_s), img_err_initial=e0, img_err_final=last(s.img_err),
        img_err_min=float(np.nanmin(s.img_err)) if n else nan, converge_threshold=thr,
        t_converge_s=convergence_time(s.t_s, s.img_err, thr) if n else None,
        a_hat_initial=first(s.a_hat), a_hat_final=last(s.a_hat),
        rho_hat_initial=first(s.rho_hat), rho_hat_final=last(s.rho_hat), T_N_final=last(s.T_N),
        W_hat_final=tuple(s.W_hat[-1].tolist()) if len(s.W_hat) else (),
        F_hat_final=tuple(s.F_hat[-1].tolist()) if len(s.F_hat) else (),
        latency_ms=_stats(s.latency_ms), hover_throttle=float(hv[-1]) if len(hv) else None,
        sink_m_s=_stats(_named(nvf, "sink_m_s", t0)[1]),
        sink_deficit_m_s2=_stats(_named(nvf, "sink_def", t0)[1]),
        hover_estimate=_stats(_named(nvf, "hover_est", t0)[1]),
        phases=phases, transitions=trans,
        failsafes=tuple(tr for tr in trans if tr.dst == Phase.FAILSAFE.name),
    ), s


def ibvs_series_empty() -> IbvsSeries:
    z, e3 = np.zeros(0), np.zeros((0, 3))
    return IbvsSeries(z, z, e3, e3, e3, z, z, z, z, e3, e3, z)
