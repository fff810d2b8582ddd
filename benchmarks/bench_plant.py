"""Physics step rate of `sim_bridge.plant.step` (target: >= 1000 steps/s real time at
1 kHz physics; aim > 100k steps/s with the numba-compiled kernels, > 10k steps/s for the
plain-Python fallback). Prints one line per model, then the one-off cost of loading the
compiled kernels in a fresh process (numba import + cache load).

    .venv/bin/python benchmarks/bench_plant.py          # compiled kernels (numba)
    SIM_BRIDGE_JIT=0 .venv/bin/python benchmarks/bench_plant.py   # plain Python
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from sim_bridge.plant import (
    PlantCommand,
    VehicleParams,
    compile_kernels,
    hover_thrust_N,
    initial_state,
    step,
)

REPO = Path(__file__).resolve().parents[1]


def bench(params: VehicleParams, n: int = 20000, dt_s: float = 1e-3) -> float:
    s = initial_state(np.array([0.0, 0.0, -5.0]), params=params)
    cmd = PlantCommand(np.array([0.1, -0.05, 0.02]), hover_thrust_N(params))
    wind = (1.0, 0.5, 0.0)
    t0 = time.perf_counter()
    for _ in range(n):
        s = step(s, cmd, dt_s, params, wind)
    return n / (time.perf_counter() - t0)


def load_cost_s() -> float:
    """Wall time of `compile_kernels()` in a fresh interpreter (plant already imported)."""
    code = ("import time; from sim_bridge import plant; t0 = time.perf_counter(); "
            "plant.compile_kernels(); print(time.perf_counter() - t0)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, timeout=300, check=True).stdout
    return float(out.strip())


def main() -> None:
    t0 = time.perf_counter()
    compiled = compile_kernels()
    t_load = time.perf_counter() - t0
    print(f"kernels: {'numba-compiled' if compiled else 'plain Python'} "
          f"(compile_kernels() {t_load:.2f} s in this process)")
    base = {"mass_kg": 5.0, "inertia_kg_m2": (0.1, 0.1, 0.18), "drag_1_s": 0.2}
    cases = {
        "ideal": VehicleParams(**base),
        "ideal+motor lag": VehicleParams(**base, motor_tau_s=0.03),
        "first_order": VehicleParams(**base, rate_loop="first_order"),
        "pid": VehicleParams(**base, rate_loop="pid", motor_tau_s=0.03),
    }
    for name, p in cases.items():
        bench(p, n=500)  # warm-up
        rate = bench(p)
        print(f"{name:16s} {rate:10.0f} steps/s  ({rate / 1000.0:6.1f}x real time at 1 kHz)")
    if compiled:
        print(f"fresh process, cache warm: compile_kernels() {load_cost_s():.2f} s "
              "(numba import + cache load; a cold compile after a source change: a few s)")


if __name__ == "__main__":
    main()
