"""One control step of the IBVS law: features from bearings, then observer + law
(`companion.ibvs.law.step`), on the realistic scenario's gains (pole-placement
observer) and on the paper's, against the naive numpy implementation of
`benchmarks/naive_law.py` (numerical Jacobians, dense propagation, numpy features)
measured in the same run (issue 14: step <= 50 us, features <= 30 us on this machine,
shown as ratios); and the daemon's whole tick (`companion.daemon.lawrun`: features in
the law's frame, step, command) with the compass-free heading
(`controller.heading.source: target`: the image fix and its fusion) and with the
autopilot's yaw; with a current frame and with a frame 100 ms old (the prediction over
its age). Prints medians and 90th percentiles in microseconds: first with the kernels
compiled (numba, the `[fast]` extra), then, from a second process with
COMPANION_JIT=0, as the slim install runs them (plain Python).

    .venv/bin/python benchmarks/bench_law_step.py [--plain]
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np

from companion.config import load_controller
from companion.ibvs.features import bearings_from_points, compute_features
from companion.ibvs.law import LawInput, LawParams, LawState, init_state, step
from companion.ibvs.law_kernels import compile_all

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import naive_law

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MARKS = np.array([[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]])
ETA = np.array([1.0, 0.0, 0.0])


def _setup(config: str, n: int) -> tuple[LawParams, list[np.ndarray], LawState]:
    """The law's parameters, ``n`` bearings near (-4.5, -2, -4) (level, yaw 0) and the
    state engaged on the first."""
    cfg = load_controller(os.path.join(REPO, "configs", config))
    lp = cfg.law_params()
    rng = np.random.default_rng(0)
    xis = np.array([-4.5, -2.0, -4.0]) + 0.01 * rng.normal(size=(n, 3))
    bearings = [bearings_from_points(MARKS, x, np.eye(3)) for x in xis]
    rho0, a0 = cfg.initial_estimates()
    s = init_state(LawInput(0.0, compute_features(bearings[0], ETA), np.eye(3), np.zeros(3)),
                   lp, cfg.hover_thrust_N, rho0, a0)
    return lp, bearings, s


def bench(config: str, n: int = 4000, age_s: float = 0.0) -> tuple[float, float, float]:
    """(step median, step p90, features median) in us: the product's."""
    lp, bearings, s = _setup(config, n)
    R = np.eye(3)
    feats = [compute_features(b, ETA) for b in bearings[:50]]
    t_law, t_feat = [], []
    zero = np.zeros(3)
    for k in range(1, n):
        inp = LawInput(k * 0.02, feats[k % 50], R, zero, age_s)
        t0 = time.perf_counter()
        f = compute_features(bearings[k], ETA)
        t1 = time.perf_counter()
        s = step(s, inp, lp).state
        t2 = time.perf_counter()
        t_feat.append(t1 - t0)
        t_law.append(t2 - t1)
        del f
    law = np.array(t_law[100:]) * 1e6
    return float(np.median(law)), float(np.percentile(law, 90)), float(np.median(t_feat) * 1e6)


def bench_naive(config: str, n: int = 400) -> tuple[float, float]:
    """(step median, features median) in us: benchmarks/naive_law.py's."""
    lp, bearings, s0 = _setup(config, n)
    R = np.eye(3)
    st = {"t": 0.0, "R": R, "x": s0.filt.x.copy(), "rho": s0.rho_hat, "a": s0.a_hat,
          "T": s0.T_N, "q": s0.q.copy(), "Q": s0.Q.copy(), "q_star": s0.q_star.copy(),
          "omega": np.zeros(3), "T_dot": 0.0, "rho_dot": 0.0, "a_dot": 0.0}
    t_law, t_feat = [], []
    for k in range(1, n):
        t0 = time.perf_counter()
        nf = naive_law.features(bearings[k], ETA)
        t1 = time.perf_counter()
        st, _ = naive_law.step(lp, st, k * 0.02, nf, R)
        t2 = time.perf_counter()
        t_feat.append(t1 - t0)
        t_law.append(t2 - t1)
    return float(np.median(t_law[20:]) * 1e6), float(np.median(t_feat) * 1e6)


def bench_tick(source: str, n: int = 3000, age_s: float = 0.0) -> tuple[float, float]:
    """The daemon's tick on the realistic controller, vehicle near (-4.5, -2, -4)."""
    from companion.daemon import lawrun
    from companion.daemon.config import DaemonConfig, LinkConfig
    from companion.frames import euler_to_R_WB

    cfg = load_controller(os.path.join(REPO, "configs", "realistic.yaml"),
                          {"heading.source": source})
    # the daemon's own session parameters at its defaults (tracking 10 / 25)
    sp = lawrun.SessionParams.from_daemon(cfg, DaemonConfig(), LinkConfig().attitude_stale_s)
    rng = np.random.default_rng(0)
    sess = None
    times = []
    for k in range(n):
        rpy = tuple(float(v) for v in 0.02 * rng.normal(size=3))
        xi = np.array([-4.5, -2.0, -4.0]) + 0.01 * rng.normal(size=3)
        p = lawrun.f32(bearings_from_points(MARKS, xi, euler_to_R_WB(*rpy)))
        inp = lawrun.TickInput(0.02 * k, rpy, (0.0, 0.0, 0.0), p, 0.5, k == 0,  # type: ignore[arg-type]
                               age_s)
        t0 = time.perf_counter()
        f = lawrun.features(inp, sp, sess)
        if sess is None:
            sess = lawrun.start(sp, inp, f)
        out, _, sess = lawrun.step(sp, sess, inp, f)
        assert out is not None
        sess, _cmd = lawrun.command(sp, sess, inp, out)
        times.append(time.perf_counter() - t0)
    us = np.array(times[100:]) * 1e6
    return float(np.median(us)), float(np.percentile(us, 90))


def bench_heading_fix(n: int = 3000) -> tuple[float, float]:
    """(kernel median, numpy reference median) in us: the compass-free heading's image
    fix of the realistic scene's 4 marks seen from near (-4.5, -2, -4), tilted and yawed
    (benchmarks/naive_heading.py: the numpy code the kernel replaced)."""
    from naive_heading import naive_heading_fix

    from companion.frames import euler_to_R_WB
    from companion.ibvs.heading import heading_fix

    cfg = load_controller(os.path.join(REPO, "configs", "realistic.yaml"))
    view = cfg.desired_view()
    rng = np.random.default_rng(0)
    out = []
    for fn, m in ((heading_fix, n), (naive_heading_fix, n // 10)):
        times = []
        for _ in range(m):
            rpy = 0.02 * rng.normal(size=3)
            xi = np.array([-4.5, -2.0, -4.0]) + 0.01 * rng.normal(size=3)
            p = bearings_from_points(MARKS, xi, euler_to_R_WB(*rpy))
            t0 = time.perf_counter()
            fn(p, float(rpy[0]), float(rpy[1]), view, 0.0, 0.1)
            times.append(time.perf_counter() - t0)
        out.append(float(np.median(np.array(times[10:]) * 1e6)))
    return out[0], out[1]


def main() -> None:
    plain = "--plain" in sys.argv[1:]
    if plain:
        os.environ["COMPANION_JIT"] = "0"
    compiled = compile_all()
    mode = ("compiled (numba)" if compiled else
            "plain Python (the slim install)" if plain else "plain Python (numba absent)")
    print(f"# kernels {mode}; bounds (issue 14, this machine): step <= 50 us, "
          f"features <= 30 us")
    for cfg in ("realistic.yaml", "paper.yaml"):
        med, p90, feat = bench(cfg)
        n_step, n_feat = bench_naive(cfg)
        print(f"{cfg:16s} observer + law step: median {med:6.1f} us, p90 {p90:6.1f} us "
              f"(naive {n_step:7.1f} us: {n_step / med:5.1f}x; {'PASS' if med <= 50 else 'FAIL'}"
              f"); features from 4 bearings: median {feat:5.1f} us (naive {n_feat:5.1f} us: "
              f"{n_feat / feat:4.1f}x; {'PASS' if feat <= 30 else 'FAIL'})")
    hk_us, hk_naive = bench_heading_fix()
    print(f"{'realistic.yaml':16s} heading fix (compass-free yaw) from 4 bearings: median "
          f"{hk_us:6.1f} us (numpy reference {hk_naive:6.1f} us: {hk_naive / hk_us:5.1f}x)")
    # a frame 100 ms old: the step predicts it over its age (docs/derivation.md section 9)
    med, p90, _ = bench("realistic.yaml", age_s=0.1)
    print(f"{'realistic.yaml':16s} the same, frame 100 ms old: median {med:6.1f} us, "
          f"p90 {p90:6.1f} us")
    for source in ("autopilot", "target"):
        med, p90 = bench_tick(source)
        print(f"daemon tick, heading from the {source:9s}: median {med:6.1f} us, "
              f"p90 {p90:6.1f} us")
    med, p90 = bench_tick("target", age_s=0.1)
    print(f"daemon tick, heading from the target, frame 100 ms old: median {med:6.1f} us, "
          f"p90 {p90:6.1f} us")
    if compiled and not plain:
        sys.stdout.flush()
        subprocess.run([sys.executable, os.path.abspath(__file__), "--plain"], check=True)


if __name__ == "__main__":
    main()
