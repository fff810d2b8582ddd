"""`companion doctor`: measure, judge, print the table (stdout), write the JSON file,
return the exit code (0: nothing failed, warnings allowed; 1: a check failed). Progress
goes to stderr."""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Sequence
from typing import Any

from companion.daemon.config import RunConfig
from companion.doctor.checks import (
    Check,
    Status,
    clock_check,
    host_checks,
    hover_check,
    link_check,
    param_checks,
    safe_mode_check,
    skip,
    stream_check,
)
from companion.doctor.checks_camera import calibration_check, camera_checks
from companion.doctor.facts import Facts
from companion.doctor.probe import probe
from companion.vision.calibration import CameraCalibration, load_calibration

DEFAULT_WINDOW_S = 10.0  # --timeout: the most the measurements take (ends early when done)


def _progress(text: str) -> None:
    print(f"doctor: {text}", file=sys.stderr, flush=True)


def table(checks: Sequence[Check]) -> str:
    """The checks as aligned text rows (check, status, value, detail)."""
    w_name = max(len("check"), *(len(c.name) for c in checks))
    w_val = min(30, max(len("value"), *(len(c.value) for c in checks)))
    lines = [f"{'check':<{w_name}}  status  {'value':<{w_val}}  detail"]
    for c in checks:
        lines.append(f"{c.name:<{w_name}}  {c.status.value:<6}  {c.value:<{w_val}}  {c.detail}")
    return "\n".join(lines)


def exit_code(checks: Sequence[Check]) -> int:
    return 1 if any(c.status is Status.FAIL for c in checks) else 0


def summary(checks: Sequence[Check]) -> str:
    n = {s: sum(c.status is s for c in checks) for s in Status}
    skip = f", {n[Status.SKIP]} SKIP" if n[Status.SKIP] else ""
    return (f"doctor: {n[Status.PASS]} PASS, {n[Status.WARN]} WARN, {n[Status.FAIL]} FAIL"
            f"{skip} -> exit {exit_code(checks)}")


def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {("x".join(map(str, k)) if isinstance(k, tuple) else str(k)): _jsonable(v)
                for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, Status):
        return x.value
    return x


def run_doctor(rc: RunConfig, window_s: float = DEFAULT_WINDOW_S, json_path: str = "") -> int:
    """The preflight of ``rc`` (the daemon's config, with the command line's overrides)."""
    fh = None
    if json_path:  # a path that cannot be written is refused before anything opens
        try:
            fh = open(json_path, "w", encoding="utf-8")  # noqa: SIM115 - closed below
        except OSError as exc:
            print(f"companion: error: --json {json_path}: {exc.strerror or exc}",
                  file=sys.stderr)
            return 2
    try:
        return _run(rc, window_s, fh)
    except KeyboardInterrupt:
        print("companion: doctor interrupted: no verdict", file=sys.stderr)
        return 1
    finally:
        if fh is not None:
            fh.close()


def all_checks(rc: RunConfig, calib: CameraCalibration, f: Facts) -> list[Check]:
    """Every row, in the table's order."""
    out = [link_check(f)]
    if f.link.error:
        out += [skip(n, "no link") for n in ("streams", "parameters", "hover", "safe mode",
                                              "clock sync")]
    else:
        out += [stream_check(rc, s) for s in f.streams]
        out += param_checks(f)
        out.append(hover_check(rc, f))
        out.append(safe_mode_check(rc, f))
        out.append(clock_check(f))
    out += camera_checks(rc, calib, f.camera)
    out.append(calibration_check(calib))
    out += host_checks(rc, f.host)
    return out


def _run(rc: RunConfig, window_s: float, fh: Any) -> int:
    calib = load_calibration(rc.camera.calibration)
    facts = probe(rc, window_s, _progress)
    checks = all_checks(rc, calib, facts)
    print(f"companion doctor {rc.source}: link {rc.link.url}, camera {rc.camera.source} "
          f"({facts.window_s:.1f} s measured)")
    print(table(checks))
    print(summary(checks), flush=True)
    code = exit_code(checks)
    if fh is not None:
        json.dump({"config": rc.source, "exit": code, "checks": _jsonable(checks),
                   "facts": _jsonable(facts)}, fh, indent=1)
    return code
