"""Argument section and entry point of ``companion analyze`` (thin edge).

``companion analyze LOG... --out DIR [--json] [--csv TYPE[.FIELD,...]]... [--workers N]
[--min-gap S] [--converge-frac F] [--dialect NAME] [--quiet]``

LOG: MAVLink tlogs (ours, MAVProxy, QGroundControl, Mission Planner), ArduPilot DataFlash
``.bin`` or PX4 ``.ulg`` (told apart by their first bytes). One log: its report goes to
DIR. Several: each to ``DIR/<name>/``, processed in parallel (one process per core), with
one line of progress per finished log on stderr. Always: ``DIR/summary.csv`` (one row per
log) and the same table on stdout; with several logs also ``DIR/summary.html``.
Exit 0 when every log was analysed, 1 when some failed or a ``--csv`` could not be met
for some log (each named on stderr; the rest of that log's report is written), 2 on a
usage error. An unreadable or damaged log is a row with its one-line error, never the end
of the batch.
"""

from __future__ import annotations

import argparse
import csv
import html
import io
import json
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

from companion.logs.analyze import FlightSummary, failsafe_texts

SUMMARY_COLUMNS = ("log", "format", "duration_s", "autopilot", "vehicle", "messages", "modes",
                   "armed_s", "crc_errors", "packet_loss", "setpoint_rate_hz",
                   "setpoint_gaps", "ibvs_final_error", "ibvs_t_converge_s", "failsafes",
                   "damaged_bytes", "error")
PROGRESS_MIN_BYTES = 32 << 20  # per-log percentage lines for logs at least this big


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    s = sub.add_parser("analyze", help="flight-log summary, IBVS metrics, plots, HTML report",
                       description=__doc__.splitlines()[0])
    s.add_argument("logs", nargs="+", metavar="LOG", help=".tlog, DataFlash .bin or .ulg")
    s.add_argument("--out", required=True, metavar="DIR", help="output directory")
    s.add_argument("--json", action="store_true", help="also write metrics.json per log "
                   "(and summary.json)")
    s.add_argument("--csv", action="append", default=[], metavar="TYPE[.FIELD,...]",
                   help="export a message type (all fields, or the listed ones) to "
                        "<TYPE>.csv; repeatable")
    s.add_argument("--workers", type=int, default=None,
                   help="processes for several logs (default: one per core)")
    s.add_argument("--min-gap", type=float, default=0.1, metavar="S",
                   help="setpoint gaps are intervals > max(S, 5 x median) (default 0.1)")
    s.add_argument("--converge-frac", type=float, default=0.05, metavar="F",
                   help="IBVS converged when |delta1| stays below F x its initial value "
                        "(default 0.05)")
    s.add_argument("--dialect", default="ardupilotmega", help="pymavlink dialect for tlogs")
    s.add_argument("--quiet", action="store_true", help="no table on stdout")


@dataclass(frozen=True)
class LogResult:
    path: str
    out_dir: str
    summary: FlightSummary | None
    error: str | None
    elapsed_s: float
    warnings: tuple[str, ...] = ()  # the report was written, but not all of it (a --csv)
    plots_missing: str | None = None  # a report without plots by design (slim install)


def _progress_printer(path: str) -> Callable[[int, int], None]:
    state = {"next": 0.1}

    def cb(done: int, total: int) -> None:
        if total and done / total >= state["next"]:
            print(f"analyze: {os.path.basename(path)} {100 * done / total:.0f} %",
                  file=sys.stderr, flush=True)
            state["next"] += 0.1

    return cb


def analyze_one(path: str, out_dir: str, want_json: bool, csv_specs: tuple[str, ...],
                min_gap_s: float, converge_frac: float, dialect: str) -> LogResult:
    """Worker: analyse one log and write its report. Errors are returned, not raised."""
    from companion.logs.analyze_load import AnalyzeOptions, analyze_log
    from companion.logs.report import parse_csv_spec, write_report

    t = time.perf_counter()
    try:
        specs = tuple(parse_csv_spec(c) for c in csv_specs)
        opt = AnalyzeOptions(dialect=dialect, min_gap_s=min_gap_s, converge_frac=converge_frac,
                             extra_types=tuple(s.type for s in specs))
        big = os.path.isfile(path) and os.path.getsize(path) >= PROGRESS_MIN_BYTES
        a = analyze_log(path, opt, _progress_printer(path) if big else None)
        files = write_report(a, out_dir, want_json, specs)
        return LogResult(path, out_dir, a.summary, None, time.perf_counter() - t,
                         tuple(_one_line(p) for p in files.csv_problems), files.plots_missing)
    except (ValueError, OSError) as exc:
        return LogResult(path, out_dir, None, _one_line(str(exc)), time.perf_counter() - t)
    except Exception as exc:  # a bug of ours must not end the batch: one row, one line
        return LogResult(path, out_dir, None,
                         _one_line(f"internal error, please report: {type(exc).__name__}: "
                                   f"{exc}"), time.perf_counter() - t)


def _one_line(text: str) -> str:
    return " ".join(text.split()) or "unknown error"


def summary_row(r: LogResult) -> dict[str, str]:
    s = r.summary
    if s is None:
        return {"log": r.path, "format": "error", "error": r.error or ""}
    v = s.vehicle
    armed = sum(a.t_end_s - a.t_start_s for a in s.arming if a.armed)
    mine = [q for q in s.links if v is not None and (q.sysid, q.compid) == (v.sysid, v.compid)]
    sent = sum(q.received + q.lost for q in mine)  # the vehicle's own stream: not the GCS's
    lost = sum(q.lost for q in mine)  # nor the companion's (all sources: the report's table)
    fs = [f"{t.t_s:.1f}s {t.reason}" for t in s.ibvs.failsafes] if s.ibvs else []
    fs += [f"{t.t_s:.1f}s {t.text}" for t in failsafe_texts(s)]
    b = s.ibvs
    return {
        "log": r.path, "format": s.format, "duration_s": f"{s.duration_s:.2f}",
        "autopilot": v.autopilot if v else "", "vehicle": v.vehicle_type if v else "",
        "messages": str(s.n_messages), "modes": " > ".join(s.mode_sequence),
        "armed_s": f"{armed:.1f}",
        "crc_errors": "" if s.damage is None else str(s.damage.crc_errors),
        "packet_loss": f"{100 * lost / sent:.2f} %" if sent else "",
        "setpoint_rate_hz": f"{s.setpoints.rate_hz:.1f}" if s.setpoints else "",
        "setpoint_gaps": str(len(s.setpoints.gaps)) if s.setpoints else "",
        "ibvs_final_error": f"{b.img_err_final:.4g}" if b and b.n_ticks else "",
        "ibvs_t_converge_s": f"{b.t_converge_s:.2f}" if b and b.t_converge_s is not None else "",
        "failsafes": "; ".join(fs),
        "damaged_bytes": "" if s.damage is None else str(s.damage.garbage_bytes),
        "error": "; ".join(r.warnings),
    }


def _out_dirs(logs: list[str], out: str) -> list[str]:
    if len(logs) == 1:
        return [out]
    seen: dict[str, int] = {}
    dirs = []
    for p in logs:
        stem = os.path.splitext(os.path.basename(p))[0] or "log"
        k = seen.get(stem, 0)
        seen[stem] = k + 1
        dirs.append(os.path.join(out, stem if k == 0 else f"{stem}_{k}"))
    return dirs


def write_summary(results: list[LogResult], out: str, want_json: bool) -> str:
    rows = [summary_row(r) for r in results]
    path = os.path.join(out, "summary.csv")
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=SUMMARY_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    if len(results) > 1:
        th = "".join(f"<th>{c}</th>" for c in SUMMARY_COLUMNS)
        body = ""
        for r, row in zip(results, rows, strict=True):
            link = os.path.relpath(os.path.join(r.out_dir, "report.html"), out)
            cells = [f'<a href="{html.escape(link)}">{html.escape(row["log"])}</a>']
            cells += [html.escape(row.get(c, "")) for c in SUMMARY_COLUMNS[1:]]
            body += "<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>"
        with open(os.path.join(out, "summary.html"), "w") as fh:
            fh.write("<!DOCTYPE html><html><head><meta charset=utf-8><title>summary</title>"
                     "<style>td,th{border:1px solid #bbb;padding:2px 6px}</style></head>"
                     f"<body><h1>{len(results)} logs</h1><table><tr>{th}</tr>{body}</table>"
                     "</body></html>")
    if want_json:
        with open(os.path.join(out, "summary.json"), "w") as fh:
            json.dump(rows, fh, indent=1)
    return path


def _text_table(rows: list[dict[str, str]]) -> str:
    cols = ("log", "format", "duration_s", "autopilot", "modes", "setpoint_rate_hz",
            "packet_loss", "failsafes", "error")
    buf = io.StringIO()
    width = {c: max(len(c), *(min(len(r.get(c, "")), 60) for r in rows)) for c in cols}
    buf.write("  ".join(c.ljust(width[c]) for c in cols).rstrip() + "\n")
    for r in rows:
        buf.write("  ".join(r.get(c, "")[:60].ljust(width[c]) for c in cols).rstrip() + "\n")
    return buf.getvalue()


def run(args: argparse.Namespace) -> int:
    from companion.logs.report import parse_csv_spec

    try:
        for c in args.csv:
            parse_csv_spec(c)
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers {args.workers} must be >= 1")
        if not args.min_gap > 0:
            raise ValueError(f"--min-gap {args.min_gap} must be > 0")
        if not 0 < args.converge_frac < 1:
            raise ValueError(f"--converge-frac {args.converge_frac} must be in (0, 1)")
        os.makedirs(args.out, exist_ok=True)
    except (ValueError, OSError) as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 2
    logs = list(args.logs)
    dirs = _out_dirs(logs, args.out)
    jobs = [(p, d, args.json, tuple(args.csv), args.min_gap, args.converge_frac, args.dialect)
            for p, d in zip(logs, dirs, strict=True)]
    workers = min(len(logs), args.workers or os.cpu_count() or 1)
    results: dict[int, LogResult] = {}

    def done(k: int, r: LogResult) -> None:
        results[k] = r
        what = (f"{r.summary.duration_s:.1f} s of log" if r.summary else f"FAILED: {r.error}")
        print(f"analyze: [{len(results)}/{len(logs)}] {r.path}: {what} ({r.elapsed_s:.1f} s)",
              file=sys.stderr, flush=True)
        for w in (*r.warnings, *filter(None, [r.plots_missing])):
            print(f"analyze: {r.path}: report written without {w}", file=sys.stderr,
                  flush=True)

    if workers <= 1:
        for k, j in enumerate(jobs):
            done(k, analyze_one(*j))
    else:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            futs = {ex.submit(analyze_one, *j): k for k, j in enumerate(jobs)}
            for f in as_completed(futs):
                done(futs[f], f.result())
    ordered = [results[k] for k in range(len(logs))]
    write_summary(ordered, args.out, args.json)
    if not args.quiet:
        print(_text_table([summary_row(r) for r in ordered]), end="")
    return 0 if all(r.summary is not None and not r.warnings for r in ordered) else 1
