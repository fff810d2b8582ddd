"""Agreement of ``companion analyze`` with the reference libraries over a log corpus.

1. references: ``reference.py`` (pymavlink DFReader / mavutil, pyulog), cached JSON per log
   in CORPUS/reference/ (``--cache``); missing ones are computed first.
2. one batch: ``companion analyze <every log> --out OUT --json --quiet`` (OUT emptied first;
   ``--reuse``: judge an existing OUT instead). ``companion`` is the console script next to
   this interpreter (``--companion PATH`` to override).
3. every log judged per criterion, PASS / FAIL / n/a (definitions in ``judge.py``): ran,
   csv, duration (|companion - reference| <= max(0.5 %, 0.2 s); the DataFlash reference
   duration runs from the first record with its own time field), recovery (damaged copies:
   companion's duration within [covered_s - tol, source duration + tol]), modes, texts,
   damage.

Prints the table, the totals per criterion, the batch's exit code and whether a Python
traceback appeared on its stderr; writes the table (``--table``, default
OUT/compare_table.txt) and the details (``--json``, default OUT/compare_result.json).
Exit status 0 when every applicable check passed and the batch exited 0, else 1.
``--selftest`` checks the judging itself: metrics built from each reference must pass
every criterion, and a wrong duration / an extra mode must fail (companion not run).

    .venv/bin/python -m benchmarks.log_agreement.compare --corpus DIR [--cache DIR]
        [--out DIR] [--reuse] [--only SUBSTR] [--workers N] [--table FILE] [--json FILE]
    .venv/bin/python -m benchmarks.log_agreement.compare --corpus DIR --selftest
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

from .corpus import Corpus, companion_command, corpus_parser, repo_root
from .judge import CRITERIA, comp_modes, judge, ref_modes
from .reference import ensure

# files whose presence marks OUT as an earlier run's output (safe to empty)
_OUT_MARKERS = ("summary.csv", "metrics.json", "_rc.txt", "_stderr.txt", "compare_table.txt")


def run_companion(cmd: list[str], logs: list[str], out: str, workers: int | None
                  ) -> tuple[int, str, float]:
    """Empty OUT, run the batch; (exit code, stderr, wall s); rc and stderr also saved."""
    if os.path.isdir(out) and os.listdir(out):
        if not any(os.path.exists(os.path.join(out, m)) for m in _OUT_MARKERS):
            raise SystemExit(f"--out {out} is not empty and not an earlier output; not emptied")
        shutil.rmtree(out)
    full = [*cmd, "analyze", *logs, "--out", out, "--json", "--quiet"]
    if workers:
        full += ["--workers", str(workers)]
    t0 = time.perf_counter()
    p = subprocess.run(full, cwd=repo_root(), capture_output=True, text=True, check=False)
    elapsed = time.perf_counter() - t0
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "_stderr.txt"), "w") as fh:
        fh.write(p.stderr)
    with open(os.path.join(out, "_rc.txt"), "w") as fh:
        fh.write(str(p.returncode))
    return p.returncode, p.stderr, elapsed


def _read(path: str) -> str | None:
    try:
        with open(path) as fh:
            return fh.read()
    except OSError:
        return None


def read_previous(out: str) -> tuple[int | None, str]:
    """--reuse: the saved exit code and stderr of the run that wrote OUT."""
    rc_text = _read(os.path.join(out, "_rc.txt"))
    rc = int(rc_text.strip() or -1) if rc_text is not None else None
    return rc, _read(os.path.join(out, "_stderr.txt")) or ""


def load_outputs(out: str, n_logs: int) -> tuple[dict[str, dict], dict[str, dict]]:
    """({abs log path: metrics.json}, {abs log path: summary.csv row}) from OUT (one log:
    metrics.json in OUT itself, else one sub-directory per log)."""
    if n_logs == 1:
        mp = [os.path.join(out, "metrics.json")]
    elif os.path.isdir(out):
        mp = [os.path.join(out, d, "metrics.json") for d in sorted(os.listdir(out))
              if os.path.isdir(os.path.join(out, d))]
    else:
        mp = []
    metrics = {}
    for f in mp:
        try:
            with open(f) as fh:
                m = json.load(fh)
            metrics[os.path.abspath(m.get("path", ""))] = m
        except (OSError, ValueError):
            pass
    rows = {}
    try:
        with open(os.path.join(out, "summary.csv"), newline="") as fh:
            for r in csv.DictReader(fh):
                rows[os.path.abspath(r["log"])] = r
    except OSError:
        pass
    return metrics, rows


def _mark(v: bool | None) -> str:
    return {True: "ok", False: "FAIL", None: "-"}[v]


def _num(v: object, w: int = 8) -> str:
    return f"{v:{w}.1f}" if isinstance(v, int | float) else " " * (w - 1) + "-"


def table(results: list[dict], totals: dict[str, list[int]], n_damaged: int,
          rc: int | None, elapsed: float | None, traceback_seen: bool) -> str:
    hdr = (f"{'log':58} {'fmt':4} {'ref_s':>8} {'comp_s':>8} {'refcpu':>6} {'comp':>6} "
           + " ".join(f"{c[:5]:>5}" for c in CRITERIA) + "  notes")
    lines = [hdr, "-" * len(hdr)]
    for r in results:
        refd = r["ref_covered_s"] if r["ref_covered_s"] is not None else r["ref_duration_s"]
        lines.append(
            f"{r['log'][:58]:58} {str(r['format'])[:4]:4} {_num(refd)} "
            f"{_num(r['companion_duration_s'])} "
            f"{_num(r['ref_cpu_s'], 6)} {_num(r['companion_s'], 6)} "
            + " ".join(f"{_mark(r['ok_' + c]):>5}" for c in CRITERIA)
            + "  " + "; ".join(r["notes"])[:160])
    lines += ["", "totals (pass / fail; the rest n/a):"]
    for c in CRITERIA:
        lines.append(f"  {c:9} {totals[c][0]:4d} pass {totals[c][1]:4d} fail")
    nfmt: dict[str, int] = {}
    for r in results:
        nfmt[r["format"]] = nfmt.get(r["format"], 0) + 1
    per_fmt = ", ".join(f"{k} {v}" for k, v in sorted(nfmt.items(), key=str))
    lines.append(f"logs: {len(results)} ({per_fmt}), of which damaged copies: {n_damaged}")
    lines.append(f"companion batch exit code: {rc}"
                 + (f"  (wall {elapsed:.0f} s)" if elapsed else "")
                 + f"; traceback on stderr: {'YES' if traceback_seen else 'no'}")
    ref_cpu = sum(r["ref_cpu_s"] or 0 for r in results)
    comp_s = sum(r["companion_s"] or 0 for r in results)
    lines.append(f"reference CPU total {ref_cpu:.0f} s; companion per-log seconds total "
                 f"{comp_s:.0f} s")
    return "\n".join(lines)


def _write(path: str, text: str) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as fh:
        fh.write(text)


def main(argv: list[str] | None = None) -> int:
    ap = corpus_parser(__doc__)
    ap.add_argument("--out", default=None,
                    help="companion's output directory, emptied first (default: a new "
                         "temporary directory)")
    ap.add_argument("--reuse", action="store_true",
                    help="do not re-run companion; judge the existing --out")
    ap.add_argument("--only", default=None, help="only logs whose path contains this")
    ap.add_argument("--workers", type=int, default=None, help="companion analyze --workers")
    ap.add_argument("--companion", default=None,
                    help="companion executable (default: the one next to this Python)")
    ap.add_argument("--table", default=None, help="table file (default OUT/compare_table.txt)")
    ap.add_argument("--json", default=None,
                    help="details file (default OUT/compare_result.json)")
    ap.add_argument("--selftest", action="store_true",
                    help="check the judging logic: metrics built from each reference "
                         "must pass every criterion (with --only: those logs)")
    a = ap.parse_args(argv)
    corpus = Corpus.from_args(a.corpus, a.cache)
    logs = corpus.logs()
    if a.only:
        logs = [p for p in logs if a.only in p]
    if not logs:
        raise SystemExit(f"no logs in {corpus.root}" + (f" matching {a.only!r}" if a.only else ""))
    if a.selftest:
        return selftest(corpus, logs)
    if a.reuse and not a.out:
        raise SystemExit("--reuse needs --out DIR (an earlier run's output)")
    out = os.path.abspath(a.out or tempfile.mkdtemp(prefix="log_agreement_"))
    refs = ensure(corpus, logs, quiet=False)
    dmg_all = corpus.damaged_sources()

    elapsed = None
    if a.reuse:
        rc, stderr = read_previous(out)
    else:
        print(f"companion analyze: {len(logs)} logs -> {out}", file=sys.stderr, flush=True)
        rc, stderr, elapsed = run_companion(companion_command(a.companion), logs, out,
                                            a.workers)
    comp_secs = {}  # companion's per-log seconds from its progress lines
    for line in stderr.splitlines():
        m = re.match(r"analyze: \[\d+/\d+\] (.+?): .* \(([\d.]+) s\)$", line)
        if m:
            comp_secs[os.path.abspath(m.group(1))] = float(m.group(2))
    traceback_seen = "Traceback (most recent call last)" in stderr
    metrics, rows = load_outputs(out, len(logs))

    results = []
    totals = {c: [0, 0] for c in CRITERIA}
    for p in logs:
        ap_ = os.path.abspath(p)
        ref = refs.get(ap_, {})
        fmt, res, notes = judge(ref, metrics.get(ap_), rows.get(ap_), dmg_all.get(ap_))
        if ref.get("error"):
            notes.insert(0, f"ref-reader error: {ref['error'][:60]}")
        for c, v in res.items():
            if v is True:
                totals[c][0] += 1
            elif v is False:
                totals[c][1] += 1
        met = metrics.get(ap_) or {}
        results.append({
            "log": corpus.rel(ap_), "format": fmt, "firmware": ref.get("firmware"),
            "ref_duration_s": ref.get("duration_s"), "ref_covered_s": ref.get("covered_s"),
            "companion_duration_s": met.get("duration_s"),
            "ref_cpu_s": ref.get("cpu_s"), "companion_s": comp_secs.get(ap_),
            "ref_modes": ref_modes(ref), "companion_modes": comp_modes(met, fmt) if met else None,
            "damage": met.get("damage"), **{f"ok_{c}": v for c, v in res.items()},
            "notes": notes})

    n_damaged = sum(1 for p in logs if os.path.abspath(p) in dmg_all)
    text = table(results, totals, n_damaged, rc, elapsed, traceback_seen)
    print(text)
    table_path = a.table or os.path.join(out, "compare_table.txt")
    json_path = a.json or os.path.join(out, "compare_result.json")
    _write(table_path, text + "\n")
    _write(json_path, json.dumps({"exit_code": rc, "traceback_on_stderr": traceback_seen,
                                  "totals": totals, "logs": results}, indent=1, default=str))
    print(f"\ntable: {table_path}\ndetails: {json_path}\ncompanion output: {out}")
    if traceback_seen:
        tb = stderr[stderr.find("Traceback"):][:1500]
        print("\nfirst traceback on stderr:\n" + tb)
    return 0 if all(v[1] == 0 for v in totals.values()) and rc == 0 else 1


# --------------------------------------------------------------------------- selftest
def fake_metrics(ref: dict) -> dict:
    """metrics.json as a perfect reader would write it for this reference."""
    fmt = ref.get("format")
    if fmt == "ulog":
        names = [{15: "STABILIZED"}.get(m["nav_state"], m["mode"].split("|")[0])
                 for m in ref.get("nav_states") or []]
    elif fmt == "dataflash":
        names = [m["mode"] for m in ref.get("modes_sequential") or []]
    else:
        names = [m["mode"] for m in ref.get("modes") or []]
    names = [n for n in names if n != "UNKNOWN"]
    return {"path": ref["path"], "format": fmt, "duration_s": ref.get("duration_s"),
            "modes": [{"mode": n} for n in names],
            "statustexts": [{"text": t["text"]} for t in ref.get("texts") or []],
            "damage": {"garbage_bytes": 1, "truncated": 1, "crc_errors": 1,
                       "file_corrupt": True}}


def _wrong(met: dict) -> dict:
    """The same metrics with a duration 1 % + 0.3 s long and an extra mode at the end
    (an RTL first when the last mode is not one, then ZZZ)."""
    rtl = "RTL" if met["format"] != "ulog" else "AUTO_RTL"
    modes = met["modes"]
    extra = [{"mode": rtl}] if modes and modes[-1]["mode"] not in ("RTL", "AUTO_RTL") else []
    return dict(met, duration_s=met["duration_s"] * 1.01 + 0.3,
                modes=met["modes"] + extra + [{"mode": "ZZZ"}])


def selftest(corpus: Corpus, logs: list[str]) -> int:
    refs = ensure(corpus, logs, quiet=True)
    dmg = corpus.damaged_sources()
    bad = checked = 0
    for p, r in refs.items():
        if r.get("error") or r.get("duration_s") is None:
            continue
        met = fake_metrics(r)
        if p in dmg:
            if r.get("covered_s") is None:
                continue
            met["duration_s"] = r["covered_s"]
        checked += 1
        row = {"format": met["format"], "duration_s": f"{met['duration_s']:.2f}",
               "modes": " > ".join(m["mode"] for m in met["modes"])}
        _, res, notes = judge(r, met, row, dmg.get(p))
        if any(v is False for v in res.values()):
            bad += 1
            print("selftest FAIL", corpus.rel(p), res, notes)
        if p not in dmg:  # negative checks: a wrong duration / an extra mode must fail
            _, res2, _ = judge(r, _wrong(met), None, None)
            if res2["duration"] is not False or res2["modes"] is not False:
                bad += 1
                print("selftest NEG-FAIL", corpus.rel(p), res2)
    print(f"selftest: {len(refs)} references ({checked} judged), {bad} judged wrongly")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
