"""`companion replay` on tlogs written the daemon's way (lawrun + logmsgs + TlogWriter),
without a flight: exact reproduction, changed settings, damaged logs, bad logs.
(The loopback flight's replay is in test_daemon_loopback.py.)"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.cli import main
from companion.daemon import lawrun, logmsgs
from companion.daemon.config import load_run_config
from companion.frames import euler_to_R_WB
from companion.logs.replay import ReplayError, replay
from companion.logs.tlog import TlogWriter

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "configs" / "daemon" / "emulator_px4.yaml"
DT_S = 0.02


def _params() -> lawrun.SessionParams:
    rc = load_run_config(CFG)
    return lawrun.SessionParams.from_daemon(rc.controller, rc.daemon, rc.link.attitude_stale_s)


def _bearings(p_W: np.ndarray, R_WB: np.ndarray, marks_W: np.ndarray) -> np.ndarray:
    d = marks_W - p_W
    return (d / np.linalg.norm(d, axis=1, keepdims=True)) @ R_WB


def write_flight(path: Path, n_ticks: int = 300, seed: int = 0, engage_at: int = 0,
                 jitter: bool = True) -> tuple[list[lawrun.Command], int]:
    """Run the daemon's tick code on a vehicle drifting from (-4.5, -1, -3.5) towards
    xi* (bearings from the configured marks, attitude and rates with noise) and log it as
    the daemon does. Returns the commands and the number of law steps."""
    sp = _params()
    rng = np.random.default_rng(seed)
    marks = np.asarray(sp.controller.desired.marks_W_m, dtype=float)
    xi_star = np.asarray(sp.controller.desired.xi_star_W_m, dtype=float)
    p0 = np.array([-4.5, -1.0, -3.5])
    packer = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    w = TlogWriter(str(path), append=False)
    ts_us = 1_765_000_000_000_000  # UNIX us (the reader refuses implausible stamps)
    for m in logmsgs.config_messages(lawrun.params_json(sp, 0.2)):
        w.write(bytes(m.pack(packer)), ts_us)
    sess: lawrun.Session | None = None
    cmds: list[lawrun.Command] = []
    ages = np.random.default_rng([seed, 5])  # the frames' ages: 30 ms + U(0, 200 ms)
    t = 5.0
    steps = 0
    for k in range(n_ticks):
        t = lawrun.tick_time_s(t + DT_S + (rng.uniform(-0.015, 0.015) if jitter else 0.0))
        p = p0 + (xi_star - p0) * (1.0 - np.exp(-k / 150.0))
        rpy = tuple(float(np.float32(v)) for v in rng.normal(0.0, 0.03, 3))
        om = tuple(float(np.float32(v)) for v in rng.normal(0.0, 0.05, 3))
        b = _bearings(p, euler_to_R_WB(*rpy), marks) + rng.normal(0.0, 1e-4, (4, 3))
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        inp = lawrun.TickInput(t, rpy, om, lawrun.f32(b), float(np.float32(0.36)),
                               k == engage_at, float(np.float32(0.03 + 0.2 * ages.random())))
        if k < engage_at:
            continue
        feats = lawrun.features(inp, sp, None if inp.init else sess)
        if inp.init:
            sess = lawrun.start(sp, inp, feats)
        assert sess is not None
        w.write(bytes(logmsgs.input_message(inp).pack(packer)), ts_us + k * 20_000)
        steps += 1
        out, fault, sess = lawrun.step(sp, sess, inp, feats)
        assert out is not None, fault
        sess, cmd = lawrun.command(sp, sess, inp, out)
        cmds.append(cmd)
        rec = logmsgs.TickRecord(t, 5, out, feats, cmd.omega_sent_B_rad_s, cmd.throttle,
                                 0.05, cmd.tracking_corr_B_rad_s)
        for m in logmsgs.tick_messages(rec):
            w.write(bytes(m.pack(packer)), ts_us + k * 20_000 + 1)
    w.close()
    return cmds, steps


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_replay_reproduces_every_step_to_float32_rounding(tmp_path: Path, seed: int) -> None:
    cmds, steps = write_flight(tmp_path / "f.tlog", seed=seed)
    r = replay(tmp_path / "f.tlog")
    assert r.n_inputs == steps == 300 and r.n_compared == 300 and r.n_sessions == 1
    assert r.reproduced and r.first_divergence_t_s is None
    # the replay computes in float64 the very numbers the daemon computed: against the
    # daemon's own float64 commands it is exact, not just within float32
    got = r.series.omega_sent_replayed
    want = np.stack([c.omega_sent_B_rad_s for c in cmds])
    assert np.array_equal(got, want)
    assert np.array_equal(r.series.throttle_replayed, [c.throttle for c in cmds])


def test_replay_with_changed_gains_and_config_file(tmp_path: Path) -> None:
    write_flight(tmp_path / "f.tlog")
    # the frames' ages are logged and used: without the prediction the commands differ
    r0 = replay(tmp_path / "f.tlog", {"frame_prediction_max_s": 0.0})
    assert not r0.reproduced and r0.first_divergence_t_s is not None
    r = replay(tmp_path / "f.tlog", {"tuning.depth_rate_1_s": 0.36,
                                     "observer.bandwidth_rad_s": 1.5})
    assert not r.reproduced and r.first_divergence_field is not None
    assert r.first_divergence_t_s == pytest.approx(r.series.t_s[0], abs=1e-9)
    assert ("tuning.depth_rate_1_s", "0.36") in r.overrides
    # the same flight replayed with the YAML the daemon ran is reproduced too
    r2 = replay(tmp_path / "f.tlog", config_yaml=str(CFG))
    assert r2.reproduced and r2.config_source == str(CFG)
    # a failsafe threshold changed on replay is reported where it would have tripped
    r3 = replay(tmp_path / "f.tlog", {"failsafe.delta1_max": 0.05})
    assert r3.replayed_trip is not None and "delta1" in r3.replayed_trip


def _nth(raw: bytes, needle: bytes, n: int) -> int:
    off = -1
    for _ in range(n):
        off = raw.index(needle, off + 1)
    return off


def test_replay_of_a_damaged_log_reproduces_what_is_intact(tmp_path: Path) -> None:
    write_flight(tmp_path / "f.tlog")
    raw = bytearray((tmp_path / "f.tlog").read_bytes())
    raw[_nth(raw, b"ibvs_in", 200)] ^= 0xFF  # an input record broken (CRC)
    raw[_nth(raw, b"ibvs\0\0", 100)] ^= 0xFF  # an output record broken
    raw = raw[: len(raw) - 700]  # the end cut off mid-record
    (tmp_path / "d.tlog").write_bytes(bytes(raw))
    r = replay(tmp_path / "d.tlog")
    assert r.n_inputs in (298, 299)  # the broken one and perhaps the cut last one
    # a lost output costs one comparison, nothing else: the state still advances
    assert 296 <= r.n_compared <= 297
    # the lost input is reported, never hidden: its output has no input; the replay
    # skipped that step, so it may differ from there on, and is exact up to it
    assert len(r.lost_input_t_s) == 1
    t_lost = r.lost_input_t_s[0]
    assert r.first_divergence_t_s is not None and r.first_divergence_t_s >= t_lost
    good = r.series.t_s < t_lost
    assert good.sum() == 198  # 199 steps before it, one of them without its output
    assert np.array_equal(r.series.omega_sent_replayed[good].astype(np.float32),
                          r.series.omega_sent_logged[good].astype(np.float32))


def test_replay_refuses_a_log_without_inputs_and_the_cli_reports_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "x.tlog"
    w = TlogWriter(str(p), append=False)
    hb = mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
    w.write(bytes(hb.pack(mav.MAVLink(None, 1, 1))), 1_765_000_000_000_000)
    w.close()
    with pytest.raises(ReplayError, match="DEBUG_FLOAT_ARRAY"):
        replay(p)
    assert main(["replay", str(p)]) == 2
    assert "not a companion tlog" in capsys.readouterr().err
    write_flight(tmp_path / "f.tlog", n_ticks=60)
    assert main(["replay", str(tmp_path / "f.tlog"), "--out", str(tmp_path / "o"),
                 "--json"]) == 0
    assert (tmp_path / "o" / "replay.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "REPRODUCED" in out
    assert main(["replay", str(tmp_path / "f.tlog"), "--set", "tuning.k2_1_s=0.9"]) == 0
    assert "DIFFERS" in capsys.readouterr().out
