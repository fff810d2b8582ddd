"""`companion doctor`'s judgement (pure): the measured :class:`Facts` against what the
daemon needs, one :class:`Check` a row. Every row that is not a PASS names the problem
and the fix in one line. The bounds, and what each rests on:

- streams: ATTITUDE as the daemon itself requires (``link.attitude_rate_min_ratio`` x
  ``link.attitude_rate_hz``, no autopilot-time gap beyond ``link.attitude_stale_s``);
  ATTITUDE_TARGET enough for the hover window (``daemon.hover.min_samples`` per
  ``duration_s``); VFR_HUD 2 samples per sink window (``daemon.sink.window_s``); below
  ``attitude_rate_min_ratio`` of the requested rate a warning;
- hover parameter (MPC_THR_HOVER / MOT_THST_HOVER) against the hover measured as the
  daemon measures it: within :data:`HOVER_WARN` (10 %) a pass, beyond
  :data:`HOVER_FAIL` (15 %) a failure. The daemon's own thrust map does not rest on the
  parameter (it measures the hover, and estimates it in flight within +-35 %:
  companion/daemon/hover_adapt.py); the autopilot's does: its safe mode starts from the
  parameter when the daemon hands over, and with ``link.hover_throttle: param`` the
  daemon engages with it. Without the in-flight estimate the sweep of
  configs/realistic.yaml converged from -10 % of hover thrust and the sink monitor
  handed over at -15 % (docs/figures/sweep_realistic.txt before it): the bounds keep
  that margin;
- GUID_OPTIONS bit 3 clear is a failure (thrust would be a climb rate); the offboard
  time-outs and COM_OBL_RC_ACT, which the daemon sets itself before it engages, warnings;
- camera, calibration, target: :mod:`companion.doctor.checks_camera`;
- CPU headroom is a warning at most (the load at the bench is not the load in flight).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from companion.daemon.config import RunConfig
from companion.doctor.facts import Facts, HostFacts, StreamFacts
from companion.link import safemode
from companion.link.autopilot import (
    GUID_OPTIONS_THRUST_IS_THRUST,
    GUID_TIMEOUT_S,
    Flavour,
    sw_version,
    sw_version_text,
)

HOVER_WARN, HOVER_FAIL = 0.10, 0.15  # |parameter / measured - 1|
RTT_WARN_S = 0.05
CPU_WARN_IDLE_CORES = 1.0  # the daemon needs most of a Pi 4 core (issue 14)
#: the daemon's tlog bytes per received link byte while servoing (its setpoints and its
#: 50 Hz records beside the link's packets): measured 114 kB/s of tlog (2.62 MB in 23 s,
#: a PX4 emulator flight of the fault matrix) for 24 kB/s received
TLOG_GROWTH = 4.7
LINK_BYTES_PER_S = 24e3
SESSION_H = 1.0  # hours of one session's tlog that must fit
COM_OF_LOSS_T_MAX_S = 1.0


class Status(Enum):
    PASS = "PASS"
    WARN = "WARN"
    FAIL = "FAIL"
    SKIP = "SKIP"  # not measured: an earlier check failed


@dataclass(frozen=True)
class Check:
    name: str
    status: Status
    value: str  # the measured value, as printed
    detail: str  # one line: what it means, and the fix when it is not a PASS
    number: float | None = None  # the measured number (JSON, tests)


def skip(name: str, why: str) -> Check:
    return Check(name, Status.SKIP, "-", why)


def fmt(x: float | None, unit: str, digits: int = 1) -> str:
    return "-" if x is None else f"{x:.{digits}f} {unit}".strip()


def firmware(flight_sw_version: int | None) -> str:
    """AUTOPILOT_VERSION.flight_sw_version as ``v4.5.7`` (+ the release type)."""
    if not flight_sw_version:
        return "firmware not answered"
    return sw_version_text(sw_version(flight_sw_version))


# ------------------------------------------------------------------------- link
def link_check(f: Facts) -> Check:
    lf = f.link
    if lf.error:
        return Check("link", Status.FAIL, "no heartbeat", f"{lf.error}: check link.url / "
                     "--mavlink, the wiring and the autopilot's MAVLink port (docs/deploy.md)")
    return Check("link", Status.PASS, f"{lf.flavour} {firmware(lf.flight_sw_version)}",
                 f"sysid {lf.system_id} compid {lf.component_id}, "
                 f"{'armed' if lf.armed else 'disarmed'}, mode {lf.mode_name}")


def stream_check(rc: RunConfig, s: StreamFacts) -> Check:
    name, lk, r = f"stream {s.message}", rc.link, s.rate_hz
    warn_hz = lk.attitude_rate_min_ratio * s.requested_hz
    if s.message == "ATTITUDE":
        need_hz, why = warn_hz, ("the daemon's own bound (link.attitude_rate_min_ratio x "
                                 "link.attitude_rate_hz): below it, no engage")
    elif s.message == "ATTITUDE_TARGET":
        hp = rc.daemon.hover
        need_hz = hp.min_samples / hp.duration_s if lk.hover_throttle == "measure" else 0.0
        why = "the hover measurement's daemon.hover.min_samples per duration_s"
    else:
        sk = rc.daemon.sink
        need_hz = 2.0 / sk.window_s if sk.enabled else 0.0
        why = "2 samples per daemon.sink.window_s for the sink monitor"
    value = fmt(r, "Hz") + f" / {s.requested_hz:g}"
    fix = ("the autopilot does not stream it at the requested rate: raise the link's "
           "baud / stream rates (SRn_* / MAV_n_RATE) or free the link")
    if r is None:
        return Check(name, Status.FAIL if need_hz > 0 else Status.WARN, value,
                     f"no {s.message} after the daemon's request: {fix}", None)
    if r < need_hz:
        return Check(name, Status.FAIL, value, f"{r:.1f} Hz < {need_hz:.3g} Hz, {why}: "
                     f"{fix}", r)
    if s.max_gap_s is not None and s.max_gap_s > lk.attitude_stale_s and \
            s.message == "ATTITUDE":
        return Check(name, Status.FAIL, value, f"a {s.max_gap_s:.3f} s gap (autopilot "
                     f"time) > link.attitude_stale_s {lk.attitude_stale_s:g}: the daemon "
                     "would fail safe on it; check the link for losses", r)
    if r < warn_hz:
        return Check(name, Status.WARN, value, f"below {warn_hz:.3g} Hz "
                     f"(link.attitude_rate_min_ratio of the request): {fix}", r)
    gap = f", largest gap {1e3 * s.max_gap_s:.0f} ms" if s.max_gap_s is not None else ""
    return Check(name, Status.PASS, value, f"requested as the daemon does{gap}", r)


# ------------------------------------------------------------------------- parameters
def _param(f: Facts, name: str) -> float | None:
    return f.params.get(name)


def _missing(name: str) -> Check:
    return Check(f"param {name}", Status.FAIL, "no answer", f"no PARAM_VALUE for {name} "
                 "to PARAM_REQUEST_READ: a lossy link, or not the firmware the daemon knows")


def _timeout(f: Facts, name: str, max_s: float, means: str, fix: str) -> Check:
    """An offboard time-out: a pass up to ``max_s``, else a warning."""
    v = _param(f, name)
    if v is None:
        return _missing(name)
    if v <= max_s + 1e-6:
        return Check(f"param {name}", Status.PASS, f"{v:g} s", means, v)
    return Check(f"param {name}", Status.WARN, f"{v:g} s", f"{means}; over {max_s:g} s: "
                 f"{fix} ({name} = {max_s:g})", v)


def param_checks(f: Facts) -> list[Check]:
    fl = Flavour(f.link.flavour)
    out: list[Check] = []
    if fl is Flavour.ARDUPILOT:
        g = _param(f, "GUID_OPTIONS")
        if g is None:
            out.append(_missing("GUID_OPTIONS"))
        elif round(g) & GUID_OPTIONS_THRUST_IS_THRUST:
            out.append(Check("param GUID_OPTIONS", Status.PASS, f"{g:g}", "bit 3 (8) set: "
                             "SET_ATTITUDE_TARGET thrust is a throttle", g))
        else:
            out.append(Check("param GUID_OPTIONS", Status.FAIL, f"{g:g}", "bit 3 (8) clear: "
                             "SET_ATTITUDE_TARGET thrust is a climb rate, not a throttle; "
                             f"set GUID_OPTIONS = {round(g) | 8} in the ground station", g))
        out.append(_timeout(f, "GUID_TIMEOUT", GUID_TIMEOUT_S, "a dead daemon's last "
                            "setpoint is flown this long", "the daemon sets it before it "
                            "engages: set it now"))
    else:
        out.append(_timeout(f, "COM_OF_LOSS_T", COM_OF_LOSS_T_MAX_S, "PX4 acts on lost "
                            "setpoints after this", "set it now"))
        a = _param(f, "COM_OBL_RC_ACT")
        if a is None:
            out.append(_missing("COM_OBL_RC_ACT"))
        else:
            act = safemode.PX4_OBL_ACTIONS.get(round(a), f"action {a:g}")
            ok = round(a) == 5
            out.append(Check("param COM_OBL_RC_ACT", Status.PASS if ok else Status.WARN,
                             f"{a:g} ({act})", "Hold on lost setpoints" if ok else
                             f"{act} on lost setpoints descends without RC; the daemon sets "
                             "5 (Hold) before it engages: set COM_OBL_RC_ACT = 5 now", a))
    return out


def hover_check(rc: RunConfig, f: Facts) -> Check:
    fl = Flavour(f.link.flavour)
    pname = "MPC_THR_HOVER" if fl is Flavour.PX4 else "MOT_THST_HOVER"
    name = f"hover {pname}"
    p = _param(f, pname)
    h = f.hover
    if p is None:
        return _missing(pname)
    if h is None or h.throttle is None:
        why = h.problem if h is not None else "not measured"
        return Check(name, Status.WARN, f"{p:.3f} / -", f"{pname} {p:.3f} not checked: "
                     f"{why}; run doctor again with the vehicle hovering in Hold / LOITER",
                     None)
    d = p / h.throttle - 1.0
    value = f"{p:.3f} / {h.throttle:.3f} ({100 * d:+.1f} %)"
    use = (" and the daemon flies it (link.hover_throttle: param)"
           if rc.link.hover_throttle == "param" else "")
    if abs(d) > HOVER_FAIL:
        return Check(name, Status.FAIL, value, f"stale hover parameter: {pname} {p:.3f} is "
                     f"{100 * d:+.1f} % off the measured hover {h.throttle:.3f} (beyond "
                     f"{100 * HOVER_FAIL:.0f} %): the safe mode starts from it{use}; set "
                     f"{pname} = {h.throttle:.3f}", d)
    if abs(d) > HOVER_WARN:
        return Check(name, Status.WARN, value, f"{pname} is {100 * d:+.1f} % off the "
                     f"measured hover (beyond {100 * HOVER_WARN:.0f} %){use}; set {pname} = "
                     f"{h.throttle:.3f}", d)
    return Check(name, Status.PASS, value, f"parameter / measured ({h.samples} "
                 "ATTITUDE_TARGET samples in a steady hover)", d)


def safe_mode_check(rc: RunConfig, f: Facts) -> Check:
    fl = Flavour(f.link.flavour)
    c = safemode.choose(fl, rc.link.safe_mode,
                        safemode.Sensors(f.has_position, f.rc_throttle_us, dict(f.params)))
    if not c.safe:
        return Check("safe mode", Status.FAIL, f"none ({c.mode})", c.line())
    if fl is Flavour.PX4:  # its one warning, COM_OBL_RC_ACT, is that parameter's row
        return Check("safe mode", Status.PASS, c.mode, c.reason)
    return Check("safe mode", Status.WARN if c.warnings else Status.PASS, c.mode,
                 "; ".join((c.reason, *c.warnings)))


# ------------------------------------------------------------------------- clock
def clock_check(f: Facts) -> Check:
    c = f.clock
    if c is None:
        return skip("clock sync", "no link")
    rtt = float(np.median(c.timesync_rtt_s)) if c.timesync_rtt_s else None
    lag = f", ATTITUDE {1e3 * c.attitude_lag_s:.1f} ms behind" \
        if c.attitude_lag_s is not None else ""
    rate = f", rate {c.rate:.4f}" if c.rate is not None else ""
    if rtt is None:
        return Check("clock sync", Status.WARN, f"0 of {c.timesync_sent} TIMESYNC",
                     "no TIMESYNC answer: the clock map follows ATTITUDE's time_boot alone "
                     "and lags by the link's delay (frames look that much older)")
    value = f"rtt {1e3 * rtt:.1f} ms"
    detail = f"{len(c.timesync_rtt_s)} TIMESYNC answers{lag}{rate}"
    if rtt > 0.2:
        return Check("clock sync", Status.FAIL, value, f"{detail}: the daemon takes no "
                     "TIMESYNC sample with a round trip over 200 ms; a saturated link?", rtt)
    if rtt > RTT_WARN_S or c.rejected:
        return Check("clock sync", Status.WARN, value, f"{detail}; {c.rejected} time jumps "
                     "refused" if c.rejected else f"{detail}: a slow link", rtt)
    if c.rate is not None and abs(c.rate - 1.0) > 0.01:
        return Check("clock sync", Status.WARN, value, f"{detail}: the autopilot's clock "
                     "runs at another rate than ours (a SITL speed-up?)", rtt)
    return Check("clock sync", Status.PASS, value, detail, rtt)


# ------------------------------------------------------------------------- host
def host_checks(rc: RunConfig, hf: HostFacts | None) -> list[Check]:
    if hf is None:
        return []
    out = []
    if hf.idle_fraction is None:
        out.append(Check("cpu", Status.WARN, "-", "no /proc/stat: CPU headroom not measured"))
    else:
        idle = hf.idle_fraction * hf.cpus
        load = f", load {hf.load_avg_1min:.2f}" if hf.load_avg_1min is not None else ""
        value = f"{idle:.2f} of {hf.cpus} cores idle"
        if idle < CPU_WARN_IDLE_CORES:
            out.append(Check("cpu", Status.WARN, value, f"less than {CPU_WARN_IDLE_CORES:g} "
                             f"core idle while doctor read the camera{load}: the daemon "
                             "needs most of a Pi 4 core; stop what else runs", idle))
        else:
            out.append(Check("cpu", Status.PASS, value, f"idle over the window{load}", idle))
    out.append(_disk(rc, hf))
    return out


def _disk(rc: RunConfig, hf: HostFacts) -> Check:
    if not hf.tlog_path:
        return Check("disk", Status.PASS, "no tlog", "daemon.tlog is \"\": nothing is logged")
    if hf.tlog_dir_free_mb is None:
        return Check("disk", Status.FAIL, "-", f"cannot stat the directory of {hf.tlog_path}")
    free = hf.tlog_dir_free_mb
    rate = hf.link_bytes_per_s or LINK_BYTES_PER_S  # no link measured: the emulator's
    session_mb = rate * TLOG_GROWTH * 3600.0 * SESSION_H / 1e6
    keep_mb = max(0.0, rc.daemon.tlog_keep_total_mb - hf.tlog_existing_mb)
    value = f"{free:.0f} MB free"
    where = f"where {hf.tlog_path} goes"
    if free < session_mb:
        return Check("disk", Status.FAIL, value, f"{where}: less than one hour's tlog "
                     f"(~{session_mb:.0f} MB at this link's traffic); free space or move "
                     "daemon.tlog", free)
    if free < session_mb + keep_mb:
        return Check("disk", Status.WARN, value, f"{where}: the kept tlogs may grow "
                     f"{keep_mb:.0f} MB more (daemon.tlog_keep_total_mb) plus "
                     f"~{session_mb:.0f} MB an hour; lower the cap or free space", free)
    return Check("disk", Status.PASS, value, f"{where}: room for the kept tlogs' cap "
                 f"({rc.daemon.tlog_keep_total_mb:g} MB) and ~{session_mb:.0f} MB an hour",
                 free)
