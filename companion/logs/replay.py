"""`companion replay`: run the observer and law again from a daemon tlog's logged inputs
and compare with its logged outputs.

The daemon logs, for every law step, the step's complete input (DEBUG_FLOAT_ARRAY
``ibvs_in``; :func:`companion.daemon.logmsgs.parse_input`) and, at start, the law's
configuration (ENCAPSULATED_DATA; :func:`companion.daemon.logmsgs.parse_config`). The
replay feeds those inputs through the same code the daemon ran
(:mod:`companion.daemon.lawrun`), so with the logged configuration it reproduces the
logged outputs (DEBUG_FLOAT_ARRAY ``ibvs``) exactly. The log keeps float32; the replay
computes in float64, so the documented tolerance is float32 rounding: a value matches when
``float32(replayed) == logged`` (a difference of at most half a float32 ulp, 6e-8 relative).

With changed settings (``--set gains.k1=0.8``) the replay shows what the law would have
commanded from the *same measurements*: an open-loop replay (the vehicle's response to the
different commands is not simulated), the standard way to compare a change on a field log.

Sessions (engagements) are replayed as logged: an input record flagged ``init`` starts
one, every step advances it (the daemon sends every step's command while servoing; a step
it does not send ends the session), and the steps with a logged output are compared. An
output whose input record was lost to log damage is counted (``lost_input_t_s``): the
replay skipped that step, so it may differ from there on.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.daemon import lawrun, logmsgs
from companion.ibvs.features import FeatureError
from companion.ibvs.law import LawOutput
from companion.logs.reader import read_tlog

Array = NDArray[np.float64]

#: compared output fields: (name, slice of the 58-float ``ibvs`` vector)
COMPARED: tuple[tuple[str, int, int], ...] = tuple(
    (n, i, k) for n, i, k in logmsgs.IBVS_LAYOUT
    if n not in ("latency_s", "phase", "q_star"))


class ReplayError(ValueError):
    """The log cannot be replayed (the reason is named)."""


@dataclass(frozen=True)
class FieldDiff:
    name: str
    max_abs: float  # largest |replayed - logged|
    n_mismatch: int  # ticks where float32(replayed) != logged
    first_mismatch_t_s: float | None  # autopilot clock


@dataclass(frozen=True)
class ReplaySeries:
    """Per compared tick (autopilot clock)."""

    t_s: Array
    omega_sent_logged: Array  # (n, 3) rad/s
    omega_sent_replayed: Array
    throttle_logged: Array
    throttle_replayed: Array
    img_err_logged: Array


@dataclass(frozen=True)
class ReplayResult:
    path: str
    config_source: str  # "embedded" or the YAML path
    overrides: tuple[tuple[str, str], ...]
    n_inputs: int
    n_compared: int
    n_sessions: int
    n_faults: int  # steps the replayed law refused (non-finite, bad dt, bad features)
    lost_input_t_s: tuple[float, ...]  # logged outputs without their input (log damage):
    # the replay skipped those steps, so it may differ from the first of them on
    fields: tuple[FieldDiff, ...]
    first_divergence_t_s: float | None  # first tick where any field mismatches
    first_divergence_field: str | None
    replayed_trip: str | None  # failsafe the replayed monitors trip (first), with time
    series: ReplaySeries

    @property
    def reproduced(self) -> bool:
        return self.n_compared > 0 and self.first_divergence_t_s is None

    @property
    def max_abs_diff(self) -> float:
        return max((f.max_abs for f in self.fields), default=0.0)


@dataclass(frozen=True)
class _Logged:
    inputs: tuple[lawrun.TickInput, ...]
    outputs: tuple[NDArray[np.float32] | None, ...]  # the 58 floats logged after each input
    config_text: str | None
    lost_input_t_s: tuple[float, ...]  # outputs whose input record is missing (damage)


def _load(path: str) -> _Logged:
    data = read_tlog(path, ["DEBUG_FLOAT_ARRAY", "ENCAPSULATED_DATA"])
    dfa = data.columns.get("DEBUG_FLOAT_ARRAY")
    if dfa is None or not len(dfa):
        raise ReplayError(f"{path}: no DEBUG_FLOAT_ARRAY: not a companion tlog")
    name, aid = dfa.fields["name"], dfa.fields["array_id"]
    tus, arr = dfa.fields["time_usec"], dfa.fields["data"]
    m_in = (name == "ibvs_in") & (aid == logmsgs.INPUT_ARRAY_ID)
    m_out = (name == "ibvs") & (aid == logmsgs.IBVS_ARRAY_ID)
    if not m_in.any():
        raise ReplayError(f"{path}: no law-input records (DEBUG_FLOAT_ARRAY ibvs_in): the "
                          "log is from a daemon without replay support, or never servoed")
    inputs: list[lawrun.TickInput] = []
    outputs: list[NDArray[np.float32] | None] = []
    lost: list[float] = []
    for k in np.flatnonzero(m_in | m_out):  # file order: each output follows its input
        t = int(tus[k])
        if m_in[k]:
            try:
                inputs.append(logmsgs.parse_input(t, arr[k]))
            except ValueError:
                continue
            outputs.append(None)
        elif inputs and outputs[-1] is None and round(inputs[-1].t_s * 1e6) == t:
            outputs[-1] = arr[k]
        else:
            lost.append(t * 1e-6)
    enc = data.columns.get("ENCAPSULATED_DATA")
    text = None
    if enc is not None and len(enc):
        chunks = [(int(s), bytes(np.asarray(d, dtype=np.uint8)))
                  for s, d in zip(enc.fields["seqnr"], enc.fields["data"], strict=True)]
        text = logmsgs.parse_config(chunks)
    return _Logged(tuple(inputs), tuple(outputs), text, tuple(lost))


def _vector(cmd: lawrun.Command, inp: lawrun.TickInput, feats: Any) -> Array:
    rec = logmsgs.TickRecord(inp.t_s, 0, cmd.out, feats, cmd.omega_sent_B_rad_s, cmd.throttle,
                             0.0, cmd.tracking_corr_B_rad_s)
    return np.asarray(logmsgs.ibvs_vector(rec), dtype=np.float64)


def replay(path: str | os.PathLike[str], overrides: dict[str, Any] | None = None,
           config_yaml: str | None = None) -> ReplayResult:
    """Replay a daemon tlog; ``overrides`` as ``--set``; ``config_yaml``: a daemon YAML to
    use instead of the configuration embedded in the log."""
    p = os.fspath(path)
    lg = _load(p)
    ov = dict(overrides or {})
    if config_yaml is not None:
        from companion.daemon.config import load_run_config

        rc = load_run_config(config_yaml, overrides=ov)
        sp = lawrun.SessionParams.from_daemon(rc.controller, rc.daemon,
                                              rc.link.attitude_stale_s)
        src = config_yaml
    elif lg.config_text is not None:
        sp = lawrun.params_from_json(lg.config_text, p, ov)
        src = "embedded"
    else:
        raise ReplayError(f"{p}: no embedded configuration record; pass --config YAML")
    return _run(p, lg, sp, src, ov)


@dataclass(frozen=True)
class ReplayedTick:
    """One logged input through the daemon's tick (lawrun): its features, the step's
    output and the command sent (None: the tick's fault), the session after it, and the
    output record logged for it (None: lost)."""

    inp: lawrun.TickInput
    feats: Any
    out: LawOutput | None
    cmd: lawrun.Command | None
    sess: lawrun.Session | None
    logged: NDArray[np.float32] | None
    new_session: bool = False

    @property
    def fault(self) -> bool:
        return self.cmd is None


def _ticks(lg: _Logged, sp: lawrun.SessionParams) -> Iterator[ReplayedTick]:
    """Every logged input that the replay runs (the ones before the log's first engage
    are skipped: it starts mid-session)."""
    sess: lawrun.Session | None = None
    for inp, logged_out in zip(lg.inputs, lg.outputs, strict=True):
        try:
            feats = lawrun.features(inp, sp, None if inp.init else sess)
        except FeatureError:
            yield ReplayedTick(inp, None, None, None, sess, logged_out)
            continue
        if inp.init:
            sess = lawrun.start(sp, inp, feats)
        if sess is None:
            continue  # the log starts mid-session
        out, _, sess = lawrun.step(sp, sess, inp, feats)
        if out is None:  # the step's fault
            yield ReplayedTick(inp, feats, None, None, sess, logged_out, inp.init)
            continue
        # the daemon sends every step's command while servoing (a step it does not send
        # ends the session), so the state advances even where the output record was lost
        sess, cmd = lawrun.command(sp, sess, inp, out)
        yield ReplayedTick(inp, feats, out, cmd, sess, logged_out, inp.init)


def ticks(path: str | os.PathLike[str]) -> Iterator[ReplayedTick]:
    """A daemon tlog's ticks replayed with its embedded configuration, one by one (for
    analyses that need the session's state, e.g. ``benchmarks/sitl_tilt_budget.py``)."""
    p = os.fspath(path)
    lg = _load(p)
    if lg.config_text is None:
        raise ReplayError(f"{p}: no embedded configuration record; pass --config YAML")
    return _ticks(lg, lawrun.params_from_json(lg.config_text, p))


def _run(path: str, lg: _Logged, sp: lawrun.SessionParams, src: str,
         ov: dict[str, Any]) -> ReplayResult:
    ts, logged, replayed = [], [], []
    n_sessions = n_faults = 0
    trip: str | None = None
    for k in _ticks(lg, sp):
        n_sessions += k.new_session
        fs = k.sess.fs if k.sess is not None and k.feats is not None else None
        if fs is not None and fs.tripped is not None and trip is None:
            trip = f"t={fs.tripped_at_s:.2f} s: {fs.tripped}"
        if k.cmd is None:
            n_faults += 1
            continue
        if k.logged is None:
            continue
        ts.append(k.inp.t_s)
        logged.append(k.logged.astype(np.float64))
        replayed.append(_vector(k.cmd, k.inp, k.feats))
    if not ts:
        raise ReplayError(f"{path}: no logged law output matches a replayed step")
    t = np.asarray(ts)
    L, R = np.stack(logged), np.stack(replayed)
    fields, first_t, first_f = [], None, None
    for name, i, k in COMPARED:
        a, b = L[:, i:i + k], R[:, i:i + k]
        mism = np.any(b.astype(np.float32).astype(np.float64) != a, axis=1)
        bad = np.flatnonzero(mism)
        t_first = float(t[bad[0]]) if bad.size else None
        fields.append(FieldDiff(name, float(np.max(np.abs(b - a))), int(bad.size), t_first))
        if t_first is not None and (first_t is None or t_first < first_t):
            first_t, first_f = t_first, name
    sl = {n: (i, k) for n, i, k in logmsgs.IBVS_LAYOUT}
    (io, _), (it, _), (id1, _) = sl["omega_sent"], sl["throttle"], sl["delta1"]
    series = ReplaySeries(t, L[:, io:io + 3], R[:, io:io + 3], L[:, it], R[:, it],
                          np.linalg.norm(L[:, id1:id1 + 3], axis=1))
    return ReplayResult(path, src, tuple((k, str(v)) for k, v in ov.items()),
                        len(lg.inputs), len(ts), n_sessions, n_faults, lg.lost_input_t_s,
                        tuple(fields), first_t,
                        first_f, trip, series)
