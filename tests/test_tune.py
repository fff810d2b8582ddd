"""`companion tune`: the written config flies the design that was checked (the normalised
gains and the monitors' thresholds of its desired image, explicitly), and the checks
report a margin per stress case."""

from __future__ import annotations

import os

import pytest

from companion.cli import main
from companion.config import load_controller
from companion.daemon.failsafe import FailsafeParams
from sim_bridge.scenes import REALISTIC
from sim_bridge.tune import CHECKS
from tests.lawrun_loop import session_params

PX4 = os.path.join(os.path.dirname(REALISTIC), "daemon", "emulator_px4.yaml")


def test_tune_writes_the_checked_design_explicitly(tmp_path) -> None:
    """A daemon config with raw gains (no world sections: the realistic plant around its
    target): the written gains are the normalised design of its desired image
    (k1 = 0.2 / 0.40164, kappa0 = 0.057557 with the observer at 1.004 rad/s) and the
    monitors' thresholds, which the raw-gain file then runs as absolute values (the same
    per-session Q bound); every check is flown (2 s here)."""
    out = tmp_path / "tuned.yaml"
    rc = main(["tune", PX4, "--out", str(out), "--duration", "2"])
    assert rc in (0, 1)
    text = out.read_text()
    for ch in CHECKS:
        assert ch.name in text
    tuned = load_controller(str(out))
    designed = load_controller(REALISTIC)  # the same desired image, normalised
    assert not tuned.normalised
    assert tuned.control_gains == pytest.approx(designed.control_gains)
    # the observer's bandwidth the design chose (1.004 rad/s here), written explicitly
    assert tuned.law_params().observer == designed.law_params().observer
    assert tuned.observer_gains.bandwidth_rad_s == pytest.approx(0.4016371 / 0.4, rel=1e-6)
    assert tuned.control_gains.k1 == pytest.approx(0.2 / 0.4016371, rel=1e-6)
    assert tuned.control_gains.kappa0 == pytest.approx(0.0575568, rel=1e-5)
    import yaml

    fs = yaml.safe_load(text)["daemon"]["failsafe"]
    sp = session_params(tuned, FailsafeParams(**fs))
    ref = session_params(designed)
    for lam in (0.07, 0.117, 0.184, 0.4):  # the same per-session Q bound
        assert sp.failsafe.for_session(lam).sigma_min == pytest.approx(
            ref.failsafe.for_session(lam).sigma_min)
    assert sp.failsafe.delta1_max == pytest.approx(ref.failsafe.delta1_max)
