"""Outputs of ``companion analyze`` for one log (edge: writes files): PNG plots
(:mod:`companion.logs.report_plots`), a one-page HTML report embedding them as base64
PNG, JSON metrics and CSV export of chosen message types and fields.

CSV (``--csv TYPE[.FIELD,...]``): one file ``<TYPE>.csv`` per spec with ``t_s`` (the
reader's time: UNIX s for tlogs, s since boot for onboard logs), ``sysid``, ``compid``
(tlogs) and the fields (all when none is named; array fields as ``name[i]``). Floats are
written with ``repr`` so they read back bit-exact.
"""

from __future__ import annotations

import base64
import csv
import dataclasses
import html
import json
import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.logs.analyze import FlightSummary, failsafe_texts
from companion.logs.analyze_load import Analysis
from companion.logs.columns import MessageColumns, SeriesColumns
from companion.logs.mavschema import load_dialect


@dataclass(frozen=True)
class CsvSpec:
    type: str
    fields: tuple[str, ...]  # empty: every field


@dataclass(frozen=True)
class ReportFiles:
    out_dir: str
    html: str
    json: str | None
    pngs: tuple[str, ...]
    csvs: tuple[str, ...]
    csv_problems: tuple[str, ...] = ()  # specs this log could not meet, each named
    plots_missing: str | None = None  # why there are no plots (a slim install)


def parse_csv_spec(text: str) -> CsvSpec:
    """``"ATTITUDE"`` or ``"ATTITUDE.roll,pitch"``."""
    name, dot, rest = text.strip().partition(".")
    fields = tuple(f.strip() for f in rest.split(",") if f.strip())
    if not name or (dot and not fields):
        raise ValueError(f"--csv {text!r}: expected TYPE or TYPE.FIELD[,FIELD...]")
    return CsvSpec(name, fields)


# ----------------------------------------------------------------------------- JSON
def _clean(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.generic):
        return _clean(x.item())
    return x


def summary_dict(s: FlightSummary) -> dict[str, Any]:
    """JSON-ready metrics (NaN / inf become null)."""
    d = dataclasses.asdict(s)
    d["rates"] = {r.name: {"count": r.count, "rate_hz": r.rate_hz,
                           "active_rate_hz": r.active_rate_hz} for r in s.rates}
    for ld, lq in zip(d["links"], s.links, strict=True):
        ld["loss_frac"] = lq.loss_frac
    d["failsafe_events"] = [dataclasses.asdict(t) for t in failsafe_texts(s)]
    return _clean(d)


# ------------------------------------------------------------------------------ CSV
def _columns(a: Analysis, name: str) -> SeriesColumns:
    if a.tlog is not None:
        if name in a.tlog.columns:
            return a.tlog.columns[name]
        if name not in load_dialect(a.tlog.dialect).by_name:
            raise ValueError(f"--csv {name}: no such MAVLink message in dialect "
                             f"{a.tlog.dialect!r}")
        raise ValueError(f"--csv {name}: {a.summary.path} has no {name} message "
                         f"(it has {', '.join(sorted(a.tlog.columns))})")
    assert a.onboard is not None
    if name not in a.onboard.columns:
        raise ValueError(f"--csv {name}: {a.summary.path} has no {name} (it has "
                         f"{', '.join(_onboard_names(a))})")
    return a.onboard.columns[name]


def _onboard_names(a: Analysis) -> list[str]:
    """Every type / topic the onboard log holds (not only those read)."""
    from companion.logs.dataflash import DfScan
    from companion.logs.ulog import UlogMeta

    assert a.onboard is not None
    meta = a.onboard.meta
    if isinstance(meta, DfScan):
        return list(meta.names())
    if isinstance(meta, UlogMeta):
        return sorted(meta.topic_counts)
    return sorted(a.onboard.columns)


def write_csv(a: Analysis, spec: CsvSpec, path: str) -> str:
    col = _columns(a, spec.type)
    names = spec.fields or tuple(col.fields)
    bad = [f for f in names if f not in col.fields]
    if bad:
        raise ValueError(f"--csv {spec.type}: no field(s) {bad}; fields are "
                         f"{', '.join(col.fields)}")
    header = ["t_s"]
    data: list[list[Any]] = [col.t_s.tolist()]
    if isinstance(col, MessageColumns):
        header += ["sysid", "compid"]
        data += [col.sysid.tolist(), col.compid.tolist()]
    for f in names:
        arr = np.asarray(col.fields[f])
        if arr.ndim == 2:
            header += [f"{f}[{i}]" for i in range(arr.shape[1])]
            data += [arr[:, i].tolist() for i in range(arr.shape[1])]
        else:
            header.append(f)
            data.append(arr.tolist())
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(zip(*data, strict=True))
    return path


# ----------------------------------------------------------------------------- HTML
def _table(head: list[str], rows: list[list[Any]]) -> str:
    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}" if math.isfinite(v) else "-"
        return html.escape(str(v))

    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>" for r in rows)
    return f"<table><tr>{th}</tr>{body}</table>"


def _sink_text(v: Any, d: Any) -> str:
    if v is None:
        return "-"
    dd = "-" if d is None else f"{d.p95:.2f} / {d.max:.2f}"
    return f"{v.p95:.2f} / {v.max:.2f}, {dd}"


def _ibvs_html(s: FlightSummary) -> str:
    b = s.ibvs
    if b is None:
        return "<p>No IBVS internal state in this log.</p>"
    lat = b.latency_ms
    rows = [["source", b.source], ["law ticks", b.n_ticks], ["law rate [Hz]", b.law_rate_hz],
            ["image error initial", b.img_err_initial], ["image error final", b.img_err_final],
            ["image error min", b.img_err_min], ["convergence threshold", b.converge_threshold],
            ["time to converge [s]", "not converged" if b.t_converge_s is None
             else b.t_converge_s],
            ["a^ initial / final", f"{b.a_hat_initial:.4g} / {b.a_hat_final:.4g}"],
            ["rho^ initial / final", f"{b.rho_hat_initial:.4g} / {b.rho_hat_final:.4g}"],
            ["T final [N]", b.T_N_final],
            ["W_hat final", ", ".join(f"{v:.3g}" for v in b.W_hat_final)],
            ["F_hat final", ", ".join(f"{v:.3g}" for v in b.F_hat_final)],
            ["hover throttle", "-" if b.hover_throttle is None else b.hover_throttle],
            ["hover throttle in flight p50/max", "-" if b.hover_estimate is None else
             f"{b.hover_estimate.p50:.4f} / {b.hover_estimate.max:.4f}"],
            ["vision latency [ms] mean/p50/p95/max", "-" if lat is None else
             f"{lat.mean:.1f} / {lat.p50:.1f} / {lat.p95:.1f} / {lat.max:.1f}"],
            ["sink monitor: sink [m/s] p95/max, thrust deficit [m/s^2] p95/max",
             _sink_text(b.sink_m_s, b.sink_deficit_m_s2)]]
    out = _table(["metric", "value"], rows)
    out += "<h3>State machine</h3>" + _table(
        ["phase", "from [s]", "to [s]"], [[p.phase, p.t_start_s, p.t_end_s] for p in b.phases])
    out += _table(["t [s]", "autopilot t [s]", "from", "to", "reason"],
                  [[t.t_s, t.t_autopilot_s, t.src, t.dst, t.reason] for t in b.transitions])
    fs = "".join(f"<li><b>{t.t_s:.2f} s</b> {html.escape(t.src)} &rarr; FAILSAFE: "
                 f"{html.escape(t.reason)}</li>" for t in b.failsafes)
    return out + f"<h3>Failsafes ({len(b.failsafes)})</h3><ul class=fs>{fs}</ul>"


def _num(v: float | None) -> str:
    return "-" if v is None else f"{v:.7g}"


def _params_html(s: FlightSummary) -> str:
    """Parameters at the start (differences from the default first and marked), and the
    changes during the flight."""
    if not s.params and not s.param_changes:
        return ""
    out = ["<h2>Parameters</h2>"]
    if s.params:
        def differs(p: Any) -> bool:
            return p.default is not None and not math.isclose(p.value, p.default,
                                                              rel_tol=1e-6, abs_tol=1e-9)

        diff = [p for p in s.params if differs(p)]
        known = sum(p.default is not None for p in s.params)
        rows = "".join(
            f"<tr{' class=chg' if differs(p) else ''}><td>{html.escape(p.name)}</td>"
            f"<td>{_num(p.value)}</td><td>{_num(p.default)}</td>"
            f"<td>{'&ne; default' if differs(p) else ''}</td></tr>"
            for p in sorted(s.params, key=lambda p: (not differs(p), p.name)))
        out.append(f"<p>{len(s.params)} parameters, {known} with a default in the log, "
                   f"{len(diff)} different from it (marked, listed first).</p>"
                   f"<details{' open' if len(s.params) <= 60 else ''}><summary>parameter "
                   "table</summary><table><tr><th>name</th><th>value</th><th>default</th>"
                   f"<th></th></tr>{rows}</table></details>")
    if s.param_changes:
        out += [f"<h3>Changed during the log ({len(s.param_changes)})</h3>", _table(
            ["t [s]", "name", "new value"],
            [[c.t_s, c.name, _num(c.value)] for c in s.param_changes])]
    return "".join(out)


def render_html(s: FlightSummary, pngs: list[str], plots_missing: str | None = None) -> str:
    v = s.vehicle
    head = [["file", s.path], ["format", s.format],
            ["date / time of the log start (UTC)", s.start_utc or "not in the log"],
            ["firmware", s.firmware or "-"], ["duration [s]", s.duration_s],
            ["messages", s.n_messages],
            ["autopilot", v.autopilot if v else "-"], ["vehicle", v.vehicle_type if v else "-"],
            ["vehicle sysid/compid", f"{v.sysid}/{v.compid}" if v else "-"],
            ["times in", ("autopilot clock" if s.clock == "autopilot" else "log record time")
             + ("" if s.clock_rate is None else f" (autopilot / log clock rate "
                f"{s.clock_rate:.3f})")]]
    if s.damage is not None:
        d = s.damage
        head.append(["damage", f"{d.crc_errors} CRC errors, {d.garbage_bytes} garbage bytes, "
                     f"{d.truncated} truncated, {d.bad_timestamps} bad timestamps, "
                     f"{d.unknown_msgid} unknown ids"
                     + (f", {d.dropouts} dropouts ({d.dropout_s:.3f} s)" if d.dropouts else "")
                     + (", corrupt data skipped" if d.file_corrupt else "")
                     + (f", {d.resyncs} resynchronisations" if d.resyncs else "")
                     + (f"; {100 * d.damaged_frac:.2f} % of the file's bytes skipped"
                        if d.garbage_bytes and d.file_bytes else "")])
    parts = [f"<h1>Flight log {html.escape(os.path.basename(s.path))}</h1>",
             _table(["", ""], head),
             "<h2>Modes</h2>", _table(["mode", "from [s]", "to [s]"],
                                      [[m.mode, m.t_start_s, m.t_end_s] for m in s.modes]),
             "<h2>Arming</h2>", _table(["armed", "from [s]", "to [s]"],
                                       [[a.armed, a.t_start_s, a.t_end_s] for a in s.arming]),
             _params_html(s)]
    if s.setpoints is not None:
        sp = s.setpoints
        parts += ["<h2>Setpoint stream</h2>", _table(
            ["message", "source", "count", "rate [Hz]", "mean rate [Hz]", "first [s]",
             "last [s]", "max interval [s]", "gaps", "ended before log end [s]"],
            [[sp.message, f"{sp.sysid}/{sp.compid}", sp.count, sp.rate_hz, sp.mean_rate_hz,
              sp.t_first_s, sp.t_last_s, sp.max_interval_s, len(sp.gaps),
              sp.ended_before_log_end_s]]),
            _table([f"gap at [s] (> {sp.gap_threshold_s:.3g} s)", "duration [s]"],
                   [[g.t_start_s, g.duration_s] for g in sp.gaps])]
    if s.links:
        parts += ["<h2>Link quality</h2>", _table(
            ["sysid", "compid", "received", "lost (seq gaps)", "loss", "duplicates",
             "CRC errors (claimed source)", "log-only (no seq)"],
            [[q.sysid, q.compid, q.received, q.lost, f"{100 * q.loss_frac:.2f} %",
              q.duplicates, q.crc_errors, q.unsequenced] for q in s.links])]
    if s.ibvs is not None:  # the daemon's internal state: only in our own logs
        parts += ["<h2>IBVS</h2>", _ibvs_html(s)]
    fs = failsafe_texts(s)
    if fs:
        parts += ["<h2>Autopilot failsafes</h2><ul class=fs>" + "".join(
            f"<li><b>{t.t_s:.2f} s</b> [{t.sysid}/{t.compid}] {html.escape(t.text)}</li>"
            for t in fs) + "</ul>"]
    if s.statustexts:
        parts += ["<h2>STATUSTEXT</h2>" if s.format == "tlog" else "<h2>Logged messages</h2>",
                  _table(["t [s]", "source", "severity", "text"],
                         [[t.t_s, f"{t.sysid}/{t.compid} {t.source}", t.severity, t.text]
                          for t in s.statustexts[:500]])]
    parts += ["<h2>Message rates</h2>", _table(
        ["type", "count", "rate over log [Hz]", "rate while present [Hz]"],
        [[r.name, r.count, r.rate_hz, r.active_rate_hz] for r in s.rates])]
    parts.append("<h2>Plots</h2>")
    if plots_missing:
        parts.append(f"<p>Written without {html.escape(plots_missing)}.</p>")
    for p in pngs:
        with open(p, "rb") as fh:
            b64 = base64.b64encode(fh.read()).decode("ascii")
        parts.append(f'<figure><img alt="{html.escape(os.path.basename(p))}" '
                     f'src="data:image/png;base64,{b64}"><figcaption>'
                     f"{html.escape(os.path.basename(p))}</figcaption></figure>")
    style = ("body{font-family:sans-serif;max-width:1150px;margin:auto}table{border-collapse:"
             "collapse;margin:6px 0}td,th{border:1px solid #bbb;padding:2px 6px;font-size:13px}"
             "img{max-width:100%}.fs li{color:#b00}tr.chg td{background:#fff3c4;font-weight:bold}")
    return (f"<!DOCTYPE html><html><head><meta charset=utf-8><title>{html.escape(s.path)}"
            f"</title><style>{style}</style></head><body>{''.join(parts)}</body></html>")


def write_report(a: Analysis, out_dir: str, want_json: bool = False,
                 csv_specs: tuple[CsvSpec, ...] = ()) -> ReportFiles:
    """Plots, ``report.html``, ``metrics.json`` (if ``want_json``) and CSVs in ``out_dir``.
    A CSV spec this log cannot meet (no such type or field) is not written and named in
    ``ReportFiles.csv_problems``; the rest of the report is written all the same."""
    problems: list[str] = []
    good: list[CsvSpec] = []
    for spec in csv_specs:
        try:
            col = _columns(a, spec.type)
        except ValueError as exc:
            problems.append(str(exc))
            continue
        bad = [f for f in spec.fields if f not in col.fields]
        if bad:
            problems.append(f"--csv {spec.type}: no field(s) {bad}; fields are "
                            f"{', '.join(col.fields)}")
        else:
            good.append(spec)
    os.makedirs(out_dir, exist_ok=True)
    pngs, missing = _plots(a, out_dir)
    page = os.path.join(out_dir, "report.html")
    with open(page, "w") as fh:
        fh.write(render_html(a.summary, pngs, missing))
    js = None
    if want_json:
        js = os.path.join(out_dir, "metrics.json")
        with open(js, "w") as fh:
            json.dump(summary_dict(a.summary), fh, indent=1)
    csvs = tuple(write_csv(a, spec, os.path.join(out_dir, f"{spec.type}.csv"))
                 for spec in good)
    return ReportFiles(out_dir, page, js, tuple(pngs), csvs, tuple(problems), missing)


PLOTS_MISSING = ("the plots: matplotlib is not installed (the daemon's slim install); "
                 "pip install 'ibvs-companion[analysis]' for them")


def _plots(a: Analysis, out_dir: str) -> tuple[list[str], str | None]:
    """The report's PNGs, or none and why, where matplotlib is not installed."""
    try:
        from companion.logs.report_plots import plot_all
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] != "matplotlib":
            raise
        return [], PLOTS_MISSING
    return plot_all(a, out_dir), None
