"""Reference readers: one log's metrics with the reference libraries only (pymavlink's
DFReader / mavutil, pyulog), for ``reference.py``.

* DataFlash (``.bin``): ``DFReader.DFReader_binary`` (``zero_time_base=False``), every
  message read with ``recv_msg()``. ``duration_s`` = last ``_timestamp`` minus the
  ``_timestamp`` of the first record that has its own time field (TimeUS / TimeMS / TimeMs /
  Time): FMT/UNIT/... records before it get DFReader's unset clock 0; the literal last - first
  over every message is kept as ``duration_s_literal``. Counts per type; the mode sequence
  from reading MODE sequentially (``dfr.flightmode``, raw ModeNum / Mode kept) and from
  ``flightmode_list()`` on a fresh reader; MSG texts; the firmware banner; CPU time.
* ULog (``.ulg``): ``pyulog.ULog(path)``; ``duration_s`` = (last_timestamp -
  start_timestamp) / 1e6; ``vehicle_status.nav_state`` sequence (multi_id 0); logged
  messages; dropouts; file_corruption; the PX4 release from ver_sw_release.
* tlog: ``mavutil.mavlink_connection(path)``, ``recv_match()`` loop; ``duration_s`` over the
  non-BAD_DATA messages; the vehicle's (most frequent non-GCS autopilot HEARTBEAT source)
  mode sequence through ``mode_string_v10`` and its STATUSTEXTs.

With ``keep_times`` a reader also returns ``_times`` (every timed message's time), from
which ``covered_seconds`` measures what a damaged copy recovered.
"""

from __future__ import annotations

import contextlib
import io
import re
import time
import traceback
from collections import Counter
from collections.abc import Callable
from typing import Any

_BANNER = re.compile(r"^(ArduCopter|ArduPlane|ArduRover|Rover|ArduSub|APM:Copter|APM:Plane|"
                     r"APM:Rover|APM:Sub|AntennaTracker|Blimp|ArduHeli)\b.*[Vv]\d")
_TIME_FIELDS = ("TimeUS", "TimeMS", "TimeMs", "Time")

PX4_NAV = {0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO_MISSION", 4: "AUTO_LOITER",
           5: "AUTO_RTL", 6: "AUTO_RCRECOVER|POSITION_SLOW", 7: "AUTO_RTGS",
           8: "AUTO_LANDENGFAIL", 9: "AUTO_LANDGPSFAIL", 10: "ACRO", 11: "UNUSED",
           12: "DESCEND", 13: "TERMINATION", 14: "OFFBOARD", 15: "STAB",
           16: "RATTITUDE", 17: "AUTO_TAKEOFF", 18: "AUTO_LAND", 19: "AUTO_FOLLOW_TARGET",
           20: "AUTO_PRECLAND", 21: "ORBIT", 22: "AUTO_VTOL_TAKEOFF"}


def covered_seconds(times: list[float], t_first: float, t_last: float,
                    max_gap: float = 1.0) -> float:
    """Seconds of [t_first, t_last] covered by ``times``: the sum of the gaps <= max_gap
    between the sorted times inside that range."""
    import numpy as np

    if not times:
        return 0.0
    a = np.asarray(times, dtype=float)
    a = a[np.isfinite(a) & (a >= t_first) & (a <= t_last)]
    if a.size < 2:
        return 0.0
    a.sort()
    d = np.diff(a)
    return float(d[d <= max_gap].sum())


def _finish(res: dict, c0: float, w0: float, err: str | None) -> None:
    """The reader's CPU and wall time since (c0, w0), and its error (None: it read)."""
    res["cpu_s"] = time.process_time() - c0
    res["wall_s"] = time.perf_counter() - w0
    res["error"] = err


def _failed(res: dict, exc: Exception) -> str:
    """The reference reader itself failed: its traceback into ``res``; the error line."""
    res["traceback"] = traceback.format_exc(limit=6)
    return f"{type(exc).__name__}: {exc}"


def _span(res: dict, first: float | None, last: float | None) -> None:
    res["t_first"] = first
    res["t_last"] = last
    res["duration_s"] = (last - first) if first is not None and last is not None else None


def _banner(texts: list[dict]) -> str | None:
    return next((x["text"] for x in texts if _BANNER.match(x["text"])), None)


# --------------------------------------------------------------------------- DataFlash
def _timed(m: Any) -> bool:
    f = getattr(m, "_fieldnames", ())
    return any(x in f for x in _TIME_FIELDS)


def ref_dataflash(path: str, keep_times: bool) -> dict:
    from pymavlink import DFReader

    res: dict = {"format": "dataflash"}
    sink = io.StringIO()
    times: list[float] = []
    counts: Counter = Counter()
    texts: list[dict] = []
    modes_seq: list[dict] = []
    first = last = first_any = None
    n = 0
    err = None
    c_open: float | None = None
    c0 = time.process_time()
    w0 = time.perf_counter()
    dfr = None
    try:
        with contextlib.redirect_stdout(sink):
            dfr = DFReader.DFReader_binary(path, zero_time_base=False)
            c_open = time.process_time() - c0
            while True:
                m = dfr.recv_msg()
                if m is None:
                    break
                n += 1
                t = getattr(m, "_timestamp", None)
                typ = m.get_type()
                counts[typ] += 1
                if t is not None:
                    if first_any is None:
                        first_any = t
                    if first is None and _timed(m):
                        first = t
                    last = t
                    if keep_times and _timed(m):
                        times.append(t)
                if typ == "MSG":
                    texts.append({"t": t, "text": str(getattr(m, "Message", ""))})
                elif typ == "MODE":
                    raw = getattr(m, "ModeNum", None)
                    if raw is None:
                        raw = getattr(m, "Mode", None)
                    modes_seq.append({"t": t, "mode": dfr.flightmode,
                                      "raw": raw if isinstance(raw, int | str) else str(raw)})
    except Exception as exc:  # the reference reader itself failed
        err = _failed(res, exc)
    _finish(res, c0, w0, err)
    res["cpu_open_s"] = c_open
    res["n_messages"] = n
    # duration from the first message that carries its own time field (see the docstring)
    _span(res, first, last)
    res["t_first_any"] = first_any
    res["duration_s_literal"] = (last - first_any) if first_any is not None else None
    res["counts"] = dict(sorted(counts.items()))
    res["texts"] = texts
    res["modes_sequential"] = modes_seq
    res["reader_stdout_lines"] = sink.getvalue().count("\n")
    res["mav_type"] = getattr(dfr, "mav_type", None) if dfr is not None else None
    res["firmware"] = _banner(texts)
    try:  # flightmode_list on a fresh reader (it rewinds)
        with contextlib.redirect_stdout(sink):
            d2 = DFReader.DFReader_binary(path, zero_time_base=False)
            fl = d2.flightmode_list()
        res["flightmode_list"] = [{"mode": m, "t0": a, "t1": b} for (m, a, b) in fl]
    except Exception as exc:
        res["flightmode_list"] = None
        res["flightmode_list_error"] = f"{type(exc).__name__}: {exc}"
    res["_times"] = times if keep_times else None
    return res


# --------------------------------------------------------------------------- ULog
def px4_release(v: object) -> str | None:
    """ver_sw_release (0xMMmmppTT) as vX.Y.Z[-rc|-beta|-alpha|-dev]; None for 0 / junk."""
    try:
        v = int(v)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        return None
    if v == 0:
        return None
    major, minor, patch, typ = (v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF
    kind = {255: "", 192: "-rc", 128: "-beta", 64: "-alpha", 0: "-dev"}.get(typ, f"-t{typ}")
    return f"v{major}.{minor}.{patch}{kind}"


_INFO_KEYS = ("sys_name", "ver_hw", "ver_sw", "ver_sw_release", "ver_sw_branch",
              "sys_os_name", "sys_toolchain_ver", "time_ref_utc")


def ref_ulog(path: str, keep_times: bool) -> dict:
    from pyulog import ULog

    res: dict = {"format": "ulog"}
    err = None
    c0 = time.process_time()
    w0 = time.perf_counter()
    u = None
    sink = io.StringIO()
    try:
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            u = ULog(path)
    except Exception as exc:
        err = _failed(res, exc)
    _finish(res, c0, w0, err)
    res["reader_output"] = sink.getvalue()[-2000:]
    if u is None:
        return res
    _span(res, u.start_timestamp / 1e6, u.last_timestamp / 1e6)
    res["duration_s"] = (u.last_timestamp - u.start_timestamp) / 1e6  # integer us first
    info = u.msg_info_dict
    res["info"] = {k: (v if isinstance(v, int | float | str) else str(v))
                   for k, v in info.items() if k in _INFO_KEYS}
    res["firmware"] = px4_release(info.get("ver_sw_release"))
    res["n_logged_messages"] = len(u.logged_messages)
    res["n_logged_messages_tagged"] = sum(len(v) for v in
                                          getattr(u, "logged_messages_tagged", {}).values())
    res["texts"] = [{"t": m.timestamp / 1e6, "level": m.log_level, "text": m.message}
                    for m in u.logged_messages]
    res["dropouts"] = len(u.dropouts)
    res["dropout_s"] = sum(d.duration for d in u.dropouts) / 1e3
    res["file_corruption"] = bool(u.file_corruption)
    res["topics"] = dict(sorted(Counter(d.name for d in u.data_list).items()))
    res["n_data_points"] = int(sum(len(d.data["timestamp"]) for d in u.data_list))
    seq = []
    for d in u.data_list:
        if d.name == "vehicle_status" and d.multi_id == 0 and "nav_state" in d.data:
            prev = None
            for t, v in zip(d.data["timestamp"].tolist(), d.data["nav_state"].tolist(),
                            strict=False):
                if v != prev:
                    seq.append({"t": t / 1e6, "nav_state": int(v),
                                "mode": PX4_NAV.get(int(v), f"NAV_STATE({int(v)})")})
                    prev = v
            break  # multi_id 0 only
    res["nav_states"] = seq
    times = None
    if keep_times:
        times = []
        for d in u.data_list:
            times.extend((d.data["timestamp"] / 1e6).tolist())
    res["_times"] = times
    return res


# --------------------------------------------------------------------------- tlog
def ref_tlog(path: str, keep_times: bool) -> dict:
    from pymavlink import mavutil

    res: dict = {"format": "tlog"}
    err = None
    c0 = time.process_time()
    w0 = time.perf_counter()
    n = bad = 0
    first = last = None
    times: list[float] = []
    counts: Counter = Counter()
    hb: list[tuple] = []
    texts: list[dict] = []
    sink = io.StringIO()
    try:
        with contextlib.redirect_stdout(sink):
            mlog = mavutil.mavlink_connection(path)
            while True:
                m = mlog.recv_match()
                if m is None:
                    break
                typ = m.get_type()
                if typ == "BAD_DATA":
                    bad += 1
                    continue
                n += 1
                counts[typ] += 1
                t = getattr(m, "_timestamp", None)
                if t is not None:
                    if first is None:
                        first = t
                    last = t
                    if keep_times:
                        times.append(t)
                if typ == "HEARTBEAT":
                    if m.type != mavutil.mavlink.MAV_TYPE_GCS and \
                            m.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID:
                        hb.append((m.get_srcSystem(), m.get_srcComponent(), t,
                                   mavutil.mode_string_v10(m), m.autopilot, m.type))
                elif typ == "STATUSTEXT":
                    texts.append({"t": t, "sysid": m.get_srcSystem(),
                                  "text": str(m.text).rstrip("\x00")})
    except Exception as exc:
        err = _failed(res, exc)
    _finish(res, c0, w0, err)
    res["n_messages"] = n
    res["bad_data"] = bad
    _span(res, first, last)
    res["counts"] = dict(sorted(counts.items()))
    vc = Counter((s, c) for s, c, *_ in hb)
    veh = vc.most_common(1)[0][0] if vc else None
    res["vehicle"] = list(veh) if veh else None
    seq: list[dict] = []
    if veh:
        for s, c, t, mode, ap, ty in hb:
            if (s, c) == veh and (not seq or seq[-1]["mode"] != mode):
                seq.append({"t": t, "mode": mode, "autopilot": ap, "type": ty})
    res["modes"] = seq
    res["texts"] = [x for x in texts if veh is None or x["sysid"] == veh[0]]
    res["firmware"] = _banner(res["texts"])
    res["_times"] = times if keep_times else None
    return res


READERS: dict[str, Callable[[str, bool], dict]] = {
    "dataflash": ref_dataflash, "ulog": ref_ulog, "tlog": ref_tlog}
