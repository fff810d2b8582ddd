"""Physics step rate of `sim_bridge.plant.step` (target: >= 1000 steps/s real time at
1 kHz physics; aim > 20k steps/s for the ideal model). Prints one line per model."""

from __future__ import annotations

import time

import numpy as np

from sim_bridge.plant import PlantCommand, VehicleParams, hover_thrust_N, initial_state, step


def bench(params: VehicleParams, n: int = 20000, dt_s: float = 1e-3) -> float:
    s = initial_state(np.array([0.0, 0.0, -5.0]), params=params)
    cmd = PlantCommand(np.array([0.1, -0.05, 0.02]), hover_thrust_N(params))
    wind = (1.0, 0.5, 0.0)
    t0 = time.perf_counter()
    for _ in range(n):
        s = step(s, cmd, dt_s, params, wind)
    return n / (time.perf_counter() - t0)


def main() -> None:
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


if __name__ == "__main__":
    main()
