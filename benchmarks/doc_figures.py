"""The commands behind the figures quoted in README.md and docs/, each run with its output
committed beside the docs as ``docs/figures/<name>.txt`` (the command line first, then
what it printed, then its exit code and wall time).

    .venv/bin/python -m benchmarks.doc_figures [--only NAME[,NAME]] [--list]

Figures from other committed commands keep their own output files:
``docs/fault_matrix.md`` / ``.json`` (``python -m tests.fault_matrix``),
``docs/fuzz_engaged_campaign.txt``, ``docs/figures/bench_lockstep.txt``; those that need
the log corpus (not in the repository) are written by hand from their commands:
``docs/figures/log_agreement.txt`` (``python -m benchmarks.log_agreement --corpus DIR``),
``docs/figures/bench_onboard_logs_corpus.txt`` (``benchmarks/bench_onboard_logs.py``
on the corpus's largest logs).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIGURES = os.path.join(REPO, "docs", "figures")


@dataclass(frozen=True)
class Figure:
    name: str  # docs/figures/<name>.txt
    argv: tuple[str, ...]  # run from the repository root; "{out}" is a scratch directory
    quoted_in: str  # where the figure is quoted
    keep: tuple[str, ...] = ()  # files of {out} copied to docs/figures/<name>_<file>


def _py(*args: str) -> tuple[str, ...]:
    return (sys.executable, *args)


def _sim(*args: str) -> tuple[str, ...]:
    return _py("-m", "sim_bridge.cli", *args)


FIGS: tuple[Figure, ...] = (
    Figure("simulate_realistic", _sim("simulate", "configs/realistic.yaml", "--out", "{out}"),
           "README.md (the realistic scene), docs/derivation.md section 7"),
    Figure("simulate_jitter", _sim("simulate", "configs/jitter.yaml", "--out", "{out}"),
           "README.md (frames at their capture time), docs/derivation.md section 9"),
    Figure("sweep_realistic", _sim("sweep", "configs/realistic.yaml", "--out", "{out}",
                                   "--offsets=-0.4:0.4:0.05"),
           "README.md (the converging hover-offset range), docs/derivation.md section 7"),
    Figure("bench_heading", _py("benchmarks/bench_heading.py", "--closed-loop"),
           "README.md (compass-free yaw), docs/derivation.md section 8"),
    Figure("bench_timing", _py("benchmarks/bench_timing.py", "--seeds", "0,1,2,3,4,5"),
           "README.md (frames at their capture time), docs/derivation.md section 9"),
    Figure("bench_law_step", _py("benchmarks/bench_law_step.py"),
           "README.md and docs/deploy.md (the step and the features against the naive "
           "reference, compiled and plain; issue 14)"),
    Figure("bench_daemon", _py("benchmarks/bench_daemon.py"),
           "README.md and docs/deploy.md (the daemon's CPU at 30 fps, per thread, and "
           "where the time goes; issue 14)"),
    Figure("mutations", _py("benchmarks/mutations.py", "--jobs", "2"),
           "README.md (mutations.py), docs/derivation.md"),
    Figure("mutations_sink", _py("benchmarks/mutations.py", "--only", "sink", "--jobs", "2"),
           "the sink monitor's mutations alone"),
    Figure("mutations_estimate", _py("benchmarks/mutations.py", "--only", "estimate",
                                     "--jobs", "2"),
           "the hover estimate's mutations alone"),
    Figure("bench_scenes", _py("benchmarks/bench_scenes.py", "--jobs", "2", "--seeds", "0,1,2"),
           "README.md (issue 11's scene table), docs/derivation.md section 10, "
           "companion/daemon/sink.py (the fastest intended sink)"),
    Figure("bench_scenes_level", _py("benchmarks/bench_scenes.py", "--jobs", "2", "--seeds",
                                     "0,1,2", "--attitude-bias-deg", "1,1,0"),
           "docs/derivation.md sections 8 and 10 (the table with a 1 deg level or mount "
           "error)"),
    Figure("bench_scenes_level_off", _py("benchmarks/bench_scenes.py", "--jobs", "2",
                                         "--seeds", "0,1,2", "--attitude-bias-deg", "1,1,0",
                                         "--set", "heading.tilt_offset_prior_deg=0"),
           "docs/derivation.md sections 8 and 10 (the same without the tilt's "
           "information-weighted start: session 28's filter)"),
    Figure("bench_scenes_far12", _py("benchmarks/bench_scenes.py", "--jobs", "2", "--seeds",
                                     ",".join(str(i) for i in range(12)), "--only",
                                     "set point 8 m", "--only", "0.3 m square, set point 3 m"),
           "docs/derivation.md section 10 (the far scenes' misses over 12 seeds, against "
           "the information floor)"),
    Figure("bench_scenes_far12_off", _py("benchmarks/bench_scenes.py", "--jobs", "2",
                                         "--seeds", ",".join(str(i) for i in range(12)),
                                         "--only", "set point 8 m", "--only",
                                         "0.3 m square, set point 3 m", "--set",
                                         "heading.tilt_offset_prior_deg=0"),
           "docs/derivation.md section 10 (the same without the tilt's start)"),
    Figure("bench_scenes_far12_autopilot_bias", _py(
        "benchmarks/bench_scenes.py", "--jobs", "2", "--seeds",
        ",".join(str(i) for i in range(12)), "--only", "set point 8 m", "--only",
        "0.3 m square, set point 3 m", "--set", "heading.autopilot_bias_time_s=120",
        "--set", "heading.fix_noise_exponent=1"),
           "docs/derivation.md sections 8 and 10 (the same with the gyro's bias from the "
           "autopilot's heading and the white-noise gains: the option)"),
    Figure("bench_scenes_design", _py("benchmarks/bench_scenes.py", "--jobs", "2",
                                      "--design", "--seeds", "0,1,2"),
           "docs/derivation.md sections 8 and 10 (the heading filter's design rows)"),
    Figure("bench_damping", _py("benchmarks/bench_damping.py", "--jobs", "2"),
           "docs/derivation.md section 13 (the nonlinear damping's noise bias)"),
    Figure("heading_floor", _py("benchmarks/heading_floor.py"),
           "docs/derivation.md section 10 (the information floor of the far scenes)"),
    Figure("bench_tilt_error", _py("benchmarks/bench_tilt_error.py"),
           "docs/sitl.md (PX4 SIH's wander: its EKF's tilt error through the attitude "
           "tracking, and its rate error)"),
    Figure("hold_floor", _py("benchmarks/hold_floor.py"),
           "docs/reliability.md (fault-matrix row 30: the autopilot's own hold)"),
    Figure("bench_onboard_logs", _py("benchmarks/bench_onboard_logs.py"),
           "docs/flight_logs.md (reading speed against DFReader)"),
    Figure("bench_latency", _py("benchmarks/bench_latency.py"),
           "docs/deploy.md step 6 (companion latency against the emulator held by hand)"),
    Figure("bench_quota", _py("benchmarks/bench_quota.py"),
           "README.md (the daemon on a quarter core), docs/daemon.md (as a service)"),
    Figure("bench_campaign", _py("benchmarks/bench_campaign.py", "--reps", "3"),
           "docs/campaign.md (cases/s against the process-pool basin, overhead per case)"),
    Figure("campaign_hover_latency", _sim("campaign", "configs/campaigns/hover_latency.yaml",
                                          "--out", "{out}"),
           "README.md and docs/campaign.md (the example campaign; its plots are "
           "docs/figures/campaign_hover_latency_*.png)",
           keep=("map_0_1.png", "converged.png", "errors.png", "campaign.json")),
)


def run_figure(f: Figure) -> int:
    """Run one figure's command and write its output file; returns its exit code."""
    os.makedirs(FIGURES, exist_ok=True)
    with tempfile.TemporaryDirectory() as out:
        argv = [a.replace("{out}", out) for a in f.argv]
        shown = " ".join(os.path.relpath(a, REPO) if a == sys.executable else a
                         for a in f.argv)
        print(f"doc_figures: {f.name}: {shown}", flush=True)
        t0 = time.monotonic()
        p = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, check=False)
        wall = time.monotonic() - t0
        for name in f.keep:
            if os.path.exists(os.path.join(out, name)):
                shutil.copyfile(os.path.join(out, name),
                                os.path.join(FIGURES, f"{f.name}_{name}"))
    path = os.path.join(FIGURES, f"{f.name}.txt")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"$ {shown}\n# quoted in: {f.quoted_in}\n\n{p.stdout}")
        if p.stderr.strip():
            fh.write(f"\n# stderr:\n{p.stderr}")
        fh.write(f"\n# exit {p.returncode}, {wall:.0f} s wall\n")
    print(f"doc_figures: {f.name}: exit {p.returncode}, {wall:.0f} s -> "
          f"{os.path.relpath(path, REPO)}", flush=True)
    return p.returncode


def run_figures(only: list[str]) -> int:
    """Run the named figures (all when ``only`` is empty); the number that failed."""
    known = {f.name for f in FIGS}
    bad = [n for n in only if n not in known]
    if bad:
        raise SystemExit(f"doc_figures: unknown figure(s) {bad}; known: {sorted(known)}")
    return sum(run_figure(f) != 0 for f in FIGS if not only or f.name in only)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="comma-separated figure names")
    ap.add_argument("--list", action="store_true", help="list the figures and exit")
    a = ap.parse_args()
    if a.list:
        for f in FIGS:
            print(f"{f.name:20s} {' '.join(f.argv[1:])}  ({f.quoted_in})")
        return 0
    return 1 if run_figures([n for n in a.only.split(",") if n]) else 0


if __name__ == "__main__":
    sys.exit(main())
