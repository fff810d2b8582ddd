"""The autopilot's tilt-error wander estimated in flight (companion.ibvs.wander), and the
tilt filter's gain it raises (companion.ibvs.tilt): known answers on synthetic offsets."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from companion.daemon import lawrun
from companion.ibvs.tilt import AttitudeFix, TiltParams, TiltState, noise_rule, tilt_update
from companion.ibvs.wander import Wander, WanderParams
from sim_bridge.simulate import load_scenario
from tests.lawrun_loop import session_params

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
FPS = 30.0
DEG = math.radians(1.0)


def _offsets(q_rad2_s: tuple[float, float], sigma_rad: float, t_s: float, seed: int
             ) -> np.ndarray:
    """(n, 2) offsets at FPS: a random walk of intensity q per axis plus white fix
    noise sigma."""
    rng = np.random.default_rng(seed)
    n = round(t_s * FPS)
    walk = np.cumsum(rng.normal(0.0, 1.0, (n, 2)) * np.sqrt(np.array(q_rad2_s) / FPS), axis=0)
    return walk + rng.normal(0.0, sigma_rad, (n, 2))


def _run(w: Wander, p: WanderParams, o: np.ndarray, var: float) -> Wander:
    for x in o:
        w = w.update(1.0 / FPS, (float(x[0]), float(x[1])), True, (var, var), p)
    return w


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_wander_of_a_random_walk_is_measured(seed: int) -> None:
    # PX4 SIH's EKF (docs/sitl.md): q 9e-5 rad^2/s in roll, 2e-5 in pitch, seen through
    # 0.1 deg of fix noise at 30 Hz. Over 600 s with a 300 s window (about 300 block
    # pairs averaged, relative std ~ sqrt(2 / 300 x ...) < 0.12), the estimate is within
    # 30 % of the truth (2.5 sigma), and the gain sqrt(q / (r dt)) within 15 %
    q = (9e-5, 2e-5)
    sig = 0.1 * DEG
    p = WanderParams(1.0, 300.0, 1e-6, 40.0, 0.1 * DEG)
    w = _run(Wander.start(p), p, _offsets(q, sig, 600.0, seed), sig ** 2)
    assert w.dt_frame_s == pytest.approx(1.0 / FPS, rel=1e-6)
    assert w.q_rad2_s == pytest.approx(q, rel=0.3)
    k = w.gains_1_s(p, (sig ** 2, sig ** 2))
    want = [math.sqrt(qa * FPS) / sig for qa in q]  # 29.8, 14.1 1/s
    assert k == pytest.approx(want, rel=0.15)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_still_offset_with_noisy_fixes_asks_for_no_gain(seed: int) -> None:
    # a constant bias (the simulator's estimate, ArduCopter's EKF) seen through 1 deg of
    # fix noise (the simulator camera's pitch): with the noise term removed the average
    # is ~0 (its std, measured over 2000 s: 1.1-1.4 times the stated sd), and less three
    # times its own noise it asks for no gain (the noise rule's stays) at most frames
    # after the prior's first 20 s: 89-97 % in these seeds (the average of ~20 squared
    # differences is skewed, so its right tail is longer than 3 sd's 0.1 %), and 0.2 1/s
    # on average at most. Without the noise term each sample would be 2 r / (n block_s
    # 2/3) = 6.7e-6 rad^2/s on average: about 1.5 1/s from the noise alone, at every frame
    sig = 1.0 * DEG
    p = WanderParams(1.0, 20.0, 3e-6, 40.0, 0.1 * DEG)
    o = _offsets((0.0, 0.0), sig, 140.0, seed) + 0.15 * DEG
    w, k = Wander.start(p), []
    for i, x in enumerate(o):
        w = w.update(1.0 / FPS, (float(x[0]), float(x[1])), True, (sig ** 2, sig ** 2), p)
        if i >= 20 * FPS:
            k.append(w.gains_1_s(p, (sig ** 2, sig ** 2)))
    ka = np.array(k)
    assert np.mean(ka.max(axis=1) > 0.0) <= 0.15
    assert ka.mean() <= 0.2
    assert max(abs(q) for q in w.q_rad2_s) < 5.0 * max(w.q_sd_rad2_s)


def test_repeated_frames_and_gaps_only_pass_the_time() -> None:
    # ticks at 60 Hz over a 30 Hz camera: the repeated frame adds nothing but the time, so
    # the blocks, the frames' interval and the estimate are those of the frames alone
    # (blocks of 0.95 s: 29 frames, away from a frame's time, where the two clocks'
    # rounding could close a block a frame apart)
    p = WanderParams(0.95, 20.0, 1e-6, 40.0, 0.1 * DEG)
    o = _offsets((9e-5, 2e-5), 0.1 * DEG, 30.0, 5)
    a = _run(Wander.start(p), p, o, (0.1 * DEG) ** 2)
    b = Wander.start(p)
    for x in o:
        b = b.update(0.5 / FPS, (float(x[0]), float(x[1])), True, ((0.1 * DEG) ** 2,) * 2, p)
        b = b.update(0.5 / FPS, (float(x[0]), float(x[1])), False, ((0.1 * DEG) ** 2,) * 2, p)
    assert b.dt_frame_s == pytest.approx(a.dt_frame_s, rel=1e-9)
    assert b.q_rad2_s == pytest.approx(a.q_rad2_s, rel=1e-6)
    assert b.pairs == a.pairs == 29


def _tilt_params(adaptive: bool) -> TiltParams:
    w = WanderParams(1.0, 20.0, 3e-6, 40.0, 0.1 * DEG) if adaptive else None
    return TiltParams(10.0, 0.05 * DEG, 5.0, 10.0 * DEG, ((0.1 * DEG) ** 2,) * 2, w)


def test_the_tilt_gain_is_raised_by_the_wander_up_to_its_cap() -> None:
    """On SIH-like offsets (0.1 deg fixes) the noise rule alone gives 10 (0.05 / 0.1)^2
    = 2.5 1/s; the measured wander raises roll and pitch to about 30 and 14 1/s (below
    the cap 40 min(1, (0.1 / 0.1)^2) = 40): the frame follows the estimator's error
    within a frame or two. Off (a log from before), the rule's 2.5 stays."""
    o = _offsets((9e-5, 2e-5), 0.1 * DEG, 60.0, 7)
    ks = {}
    for adaptive in (False, True):
        p = _tilt_params(adaptive)
        s = TiltState.start(p)
        for x in o:
            s = tilt_update(s, 1.0 / FPS, AttitudeFix(float(x[0]), float(x[1]), 0.0), 0.0,
                            0.0, p, True)
        ks[adaptive] = s.gains_1_s(p)
        v = s.noise.var_rad2
        assert all(k >= noise_rule(10.0, 0.05 * DEG, x) * (1 - 1e-12)
                   for k, x in zip(ks[adaptive], v, strict=True))  # never below the rule
    assert ks[False] == pytest.approx((2.5, 2.5), rel=0.3)  # the fixes' noise estimated
    assert ks[True][0] > 15.0 and ks[True][1] > 7.0
    assert max(ks[True]) <= 40.0
    # the cap: fixes of 0.3 deg allow at most 40 (0.1 / 0.3)^2 = 4.4 1/s, however fast
    # the estimator wanders
    p = _tilt_params(True)
    s = TiltState.start(p)
    for x in _offsets((9e-4, 9e-4), 0.3 * DEG, 60.0, 8):
        s = tilt_update(s, 1.0 / FPS, AttitudeFix(float(x[0]), float(x[1]), 0.0), 0.0, 0.0,
                        p, True)
    cap = [noise_rule(40.0, 0.1 * DEG, v) for v in s.noise.var_rad2]
    assert s.gains_1_s(p) == pytest.approx(cap, rel=1e-12)
    assert max(cap) < 6.0


def test_a_log_from_before_the_wander_replays_with_the_noise_rule() -> None:
    """The config record keeps ``tilt_wander_adaptive``; a record without it (session
    26's) is read with the noise rule alone, as it flew, so its replay is exact."""
    sc = load_scenario(ROOT / "configs" / "realistic.yaml")
    sp = session_params(sc.controller)
    assert sp.heading_gains is not None and sp.heading_gains.tilt is not None
    assert sp.heading_gains.tilt.wander is not None
    text = lawrun.params_json(sp, 0.2)
    back = lawrun.params_from_json(text, "x")
    assert back.heading_gains is not None and back.heading_gains.tilt == sp.heading_gains.tilt
    d = json.loads(text)
    for k in [k for k in d["controller"]["heading"] if k.startswith("tilt_wander")]:
        del d["controller"]["heading"][k]
    old = lawrun.params_from_json(json.dumps(d), "x")
    assert old.heading_gains is not None and old.heading_gains.tilt is not None
    assert old.heading_gains.tilt.wander is None
