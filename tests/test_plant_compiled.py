"""The compiled plant kernels (numba) against the same kernels run as plain Python.

The reference runs in a subprocess with ``SIM_BRIDGE_JIT=0``, where ``_plant_kernels``
keeps its undecorated functions; this process uses the compiled ones whenever numba is
installed. Each rate loop flies 2 s of alternating rate steps in wind; every state
field, the derivative at the end and a set of mixer calls must agree to 1e-12."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numba  # noqa: F401  # required (pyproject.toml): a broken install is an error here
import numpy as np
import pytest

from sim_bridge import _plant_kernels as kern
from sim_bridge import plant

REPO = Path(__file__).resolve().parents[1]
TOL = 1e-12
BASE = {"mass_kg": 1.5, "inertia_kg_m2": (0.02, 0.02, 0.035), "drag_1_s": 0.2,
        "arm_length_m": 0.25, "max_thrust_per_motor_N": 8.0}
# name: (params, rate-step amplitude [rad/s], thrust demand / hover, half period [steps])
CASES = {
    "ideal": (plant.VehicleParams(**BASE), (0.3, -0.2, 0.1), 1.0, 250),
    "first_order": (plant.VehicleParams(**BASE, rate_loop="first_order"),
                    (0.3, -0.2, 0.1), 1.0, 250),
    "pid": (plant.VehicleParams(**BASE, rate_loop="pid", motor_tau_s=0.03),
            (0.3, -0.2, 0.1), 1.0, 250),
    # full collective demand (every torque saturates the mixer), a low torque limit and a
    # fast integrator that runs into its clamp
    "pid_saturating": (plant.VehicleParams(**BASE, rate_loop="pid", motor_tau_s=0.03,
                                           rate_ki=(2.0, 2.0, 1.0), torque_lim=(0.3, 0.3, 0.3),
                                           thrust_scale=0.9),
                       (3.0, -2.5, 1.5), 1e3, 500),
}
MIX_ARGS = [(0.1, 0.2, 0.05, 0.5), (0.4, 0.0, 0.0, 0.95), (0.4, 0.0, 0.0, 0.05),
            (0.5, 0.0, 1.0, 0.5), (-0.9, 0.8, -0.7, 0.3), (1.0, 1.0, 1.0, 1.0)]
WIND = (1.0, -0.5, 0.2)


def _row(s: plant.PlantState) -> np.ndarray:
    return np.concatenate([[s.t_s], s.p_W_m, s.v_W_m_s, s.R_WB.ravel(), s.omega_B_rad_s,
                           s.motor_thrust_N, s.rate_int])


def _trajectories() -> dict[str, np.ndarray]:
    """2 s at 1 kHz per case (rows: t, p, v, R, omega, motors, rate_int), the derivative
    at the end, and the mixer outputs of ``MIX_ARGS``."""
    out: dict[str, np.ndarray] = {}
    for name, (p, amp, thrust_factor, half) in CASES.items():
        s = plant.initial_state(np.array([0.0, 0.0, -5.0]), params=p)
        rows = []
        for k in range(2000):
            sign = 1.0 if (k // half) % 2 == 0 else -1.0
            cmd = plant.PlantCommand(sign * np.array(amp),
                                     thrust_factor * plant.hover_thrust_N(p))
            s = plant.step(s, cmd, 1e-3, p, WIND)
            rows.append(_row(s))
        out[name] = np.array(rows)
        d = plant.derivatives(s.t_s, s, cmd, p, WIND)
        out[name + "/derivative"] = np.concatenate([
            d.p_dot_W_m_s, d.v_dot_W_m_s2, d.R_dot_WB_1_s.ravel(), d.omega_dot_B_rad_s2,
            d.motor_thrust_dot_N_s, d.rate_int_dot_1_s])
    out["mix"] = np.array([plant.mix_quad_x(*a) for a in MIX_ARGS])
    return out


@pytest.fixture(scope="module")
def pure_python(tmp_path_factory: pytest.TempPathFactory) -> dict[str, np.ndarray]:
    path = tmp_path_factory.mktemp("pure") / "traj.npz"
    code = ("import sys, numpy as np\n"
            "from sim_bridge import plant\n"
            "from tests.test_plant_compiled import _trajectories\n"
            "assert plant.compile_kernels() is False\n"
            "np.savez(sys.argv[1], **_trajectories())\n")
    env = {**os.environ, "SIM_BRIDGE_JIT": "0"}
    r = subprocess.run([sys.executable, "-c", code, str(path)], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def compiled() -> dict[str, np.ndarray]:
    return _trajectories()


def test_kernels_are_compiled_unless_disabled() -> None:
    # numba is a required dependency (imported above): a broken install is an error, not a
    # silent fallback to the plain-Python kernels
    disabled = os.environ.get("SIM_BRIDGE_JIT", "1").strip() == "0"
    assert plant.compile_kernels() is (not disabled)
    if not disabled:
        from numba.core.registry import CPUDispatcher

        assert isinstance(kern.step_kernel, CPUDispatcher)
        assert isinstance(kern.rhs, CPUDispatcher)


@pytest.mark.parametrize("name", list(CASES))
def test_compiled_trajectory_equals_pure_python(name: str, compiled, pure_python) -> None:
    a, b = compiled[name], pure_python[name]
    assert a.shape == b.shape == (2000, 26)
    assert np.all(np.isfinite(a))
    np.testing.assert_allclose(a, b, rtol=0.0, atol=TOL)
    np.testing.assert_allclose(compiled[name + "/derivative"],
                               pure_python[name + "/derivative"], rtol=0.0, atol=TOL)
    assert abs(a[-1, 0] - 2.0) < 1e-9
    # the trajectory really moves: attitude and rates change by O(0.1)
    assert np.ptp(a[:, 7:16], axis=0).max() > 0.05


def test_saturating_case_saturates(compiled) -> None:
    a = compiled["pid_saturating"]
    p = CASES["pid_saturating"][0]
    motors, rate_int = a[:, 19:23], a[:, 23:26]
    # the integrator reaches its clamp; the desaturated mixer keeps the collective
    # below full thrust although full thrust is demanded
    assert np.abs(rate_int).max() == pytest.approx(p.rate_int_lim[0], abs=1e-12)
    assert motors.sum(axis=1)[500:].max() < 0.97 * 4.0 * p.max_thrust_per_motor_N
    assert motors.min() >= 0.0 and motors.max() <= p.max_thrust_per_motor_N


def test_mixer_compiled_equals_pure_python(compiled, pure_python) -> None:
    np.testing.assert_allclose(compiled["mix"], pure_python["mix"], rtol=0.0, atol=TOL)
    assert isinstance(plant.mix_quad_x(0.1, 0.2, 0.05, 0.5), list)


def test_rebuilt_state_steps_identically() -> None:
    """A state from ``step`` (packed fast path) and the same state rebuilt through the
    validating constructor step to bit-identical results."""
    p = CASES["pid"][0]
    s = plant.initial_state(np.array([0.0, 0.0, -5.0]), params=p)
    cmd = plant.PlantCommand(np.array([0.3, -0.2, 0.1]), plant.hover_thrust_N(p))
    for _ in range(50):
        s = plant.step(s, cmd, 1e-3, p, WIND)
    rebuilt = dataclasses.replace(s)
    a = plant.step(s, cmd, 1e-3, p, WIND)
    b = plant.step(rebuilt, cmd, 1e-3, p, WIND)
    assert np.array_equal(_row(a), _row(b))
    for f in ("p_W_m", "v_W_m_s", "R_WB", "omega_B_rad_s", "motor_thrust_N", "rate_int"):
        arr = getattr(a, f)
        assert not arr.flags.writeable
        with pytest.raises(ValueError):
            arr[...] = 0.0


def test_unpickled_inputs_step_identically_without_recompiling() -> None:
    """Unpickled params, states and commands carry writable arrays; the step kernel
    takes them as they are (one compiled specialisation) with the same result."""
    import pickle

    p = CASES["pid"][0]
    s = plant.initial_state(np.array([0.0, 0.0, -5.0]), params=p)
    cmd = plant.PlantCommand(np.array([0.3, -0.2, 0.1]), plant.hover_thrust_N(p))
    for _ in range(20):
        s = plant.step(s, cmd, 1e-3, p, WIND)
    p2, s2, cmd2 = pickle.loads(pickle.dumps((p, s, cmd)))
    a = plant.step(s, cmd, 1e-3, p, WIND)
    b = plant.step(s2, cmd2, 1e-3, p2, WIND)
    assert np.array_equal(_row(a), _row(b))
    if plant.compile_kernels():
        assert len(kern.step_kernel.signatures) == 1
