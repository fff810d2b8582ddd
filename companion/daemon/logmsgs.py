"""The daemon's internal state as MAVLink messages for the tlog (pure: values in,
message objects out). The layout is documented in docs/daemon_log_format.md; keep the
two in step.

- NAMED_VALUE_FLOAT (time_boot_ms = autopilot clock): ``state`` every tick; while the
  law runs also ``img_err`` (|delta1|), ``lminQ``, ``a_hat``, ``rho_hat``, ``T_N``,
  ``thr`` (throttle sent), ``lat_ms`` (vision latency: tick time - capture time),
  ``hdg_off`` (compass-free heading - the autopilot's yaw, deg), ``roll_off`` and
  ``pitch_off`` (the frame's roll and pitch from the target - the autopilot's, deg);
  ``hover_thr`` once, when the hover throttle is known.
- DEBUG_FLOAT_ARRAY ``ibvs`` (array_id 1, time_usec = autopilot clock): every law tick,
  the full vector of :data:`IBVS_LAYOUT`.
- DEBUG_FLOAT_ARRAY ``ibvs_in`` (array_id 2, time_usec = the tick time): every law step,
  the step's complete input (:data:`INPUT_LAYOUT`), for ``companion replay``.
- ENCAPSULATED_DATA (at start): the run's law configuration, zlib-compressed JSON
  behind the magic :data:`CONFIG_MAGIC` and its length, in 253-byte chunks (``seqnr``).
- STATUSTEXT: every state transition and every warning.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.daemon.lawrun import TickFeatures, TickInput
from companion.ibvs.features import Features
from companion.ibvs.law import LawOutput

Array = NDArray[np.float64]

#: (name, first index, length) of the DEBUG_FLOAT_ARRAY "ibvs" vector (58 floats)
IBVS_LAYOUT: tuple[tuple[str, int, int], ...] = (
    ("q", 0, 3), ("q_star", 3, 3), ("delta1", 6, 3), ("delta2", 9, 3), ("delta3", 12, 3),
    ("W_hat", 15, 3), ("F_hat", 18, 3), ("q1", 21, 3), ("q2", 24, 3), ("W1", 27, 3),
    ("W2", 30, 3), ("F1", 33, 3), ("F2", 36, 3), ("a_hat", 39, 1), ("rho_hat", 40, 1),
    ("T_N", 41, 1), ("L", 42, 1), ("lambda_min_Q", 43, 1), ("omega_law", 44, 3),
    ("omega_sent", 47, 3), ("throttle", 50, 1), ("latency_s", 51, 1), ("phase", 52, 1),
    ("saturated", 53, 1), ("tracking_corr", 54, 3), ("heading_offset", 57, 1),
)
IBVS_ARRAY_ID = 1


@dataclass(frozen=True)
class TickRecord:
    t_s: float
    phase: int
    out: LawOutput
    features: Features
    omega_sent_B_rad_s: Array
    throttle: float
    latency_s: float
    tracking_corr_B_rad_s: Array


def _name(s: str) -> bytes:
    return s.encode()[:10]


def nvf(t_s: float, name: str, value: float) -> mav.MAVLink_named_value_float_message:
    return mav.MAVLink_named_value_float_message(int(t_s * 1000) & 0xFFFFFFFF, _name(name),
                                                 float(value))


def statustexts(text: str, severity: int, msg_id: int) -> list[mav.MAVLink_statustext_message]:
    """STATUSTEXT, in MAVLink 2 chunks of 50 bytes (``id`` = ``msg_id`` when chunked)."""
    b = text.encode()[:50 * 20]
    if len(b) <= 50:
        return [mav.MAVLink_statustext_message(severity, b)]
    chunks = [b[i:i + 50] for i in range(0, len(b), 50)]
    return [mav.MAVLink_statustext_message(severity, c, msg_id & 0xFFFF, k)
            for k, c in enumerate(chunks)]


def _heading_offset(r: TickRecord) -> float:
    """The compass-free heading minus the autopilot's yaw (rad; 0 with the autopilot's)."""
    f = r.features
    return f.heading_offset_rad if isinstance(f, TickFeatures) else 0.0


def _tilt_offset(r: TickRecord) -> tuple[float, float]:
    """The frame's roll and pitch minus the autopilot's (rad; 0 with the autopilot's)."""
    f = r.features
    h = f.heading if isinstance(f, TickFeatures) else None
    return (0.0, 0.0) if h is None else h.tilt_offset_rad


def ibvs_vector(r: TickRecord) -> list[float]:
    o, f = r.out, r.features
    st = o.state
    x = np.asarray(st.filt.x, dtype=float).reshape(18)
    parts = [f.q, st.q_star, o.terms.delta1, o.terms.delta2, o.terms.delta3, o.W_hat, o.F_hat,
             x, [st.a_hat, st.rho_hat, st.T_N, f.L, f.lambda_min_Q], o.setpoint.omega_B_rad_s,
             r.omega_sent_B_rad_s, [r.throttle, r.latency_s, r.phase, float(o.saturated)],
             r.tracking_corr_B_rad_s, [_heading_offset(r)]]
    v = np.concatenate([np.ravel(np.asarray(p, dtype=float)) for p in parts])
    assert v.shape == (58,)
    return v.tolist()


def tick_messages(r: TickRecord) -> list[object]:
    t = r.t_s
    o = r.out
    return [
        mav.MAVLink_debug_float_array_message(round(t * 1e6), _name("ibvs"), IBVS_ARRAY_ID,
                                              ibvs_vector(r)),
        nvf(t, "img_err", float(np.linalg.norm(o.terms.delta1))),
        nvf(t, "lminQ", float(r.features.lambda_min_Q)),
        nvf(t, "a_hat", float(o.state.a_hat)),
        nvf(t, "rho_hat", float(o.state.rho_hat)),
        nvf(t, "T_N", float(o.state.T_N)),
        nvf(t, "thr", r.throttle),
        nvf(t, "lat_ms", 1000.0 * r.latency_s),
        nvf(t, "hdg_off", math.degrees(_heading_offset(r))),
        nvf(t, "roll_off", math.degrees(_tilt_offset(r)[0])),
        nvf(t, "pitch_off", math.degrees(_tilt_offset(r)[1])),
    ]


#: DEBUG_FLOAT_ARRAY "ibvs_in" (array_id 2): (name, first index, length); the bearings
#: take 3 n floats from index 9 (n <= MAX_INPUT_MARKS), the rest is 0; ``age`` is the
#: frame's age at the tick (0 in logs from before it was recorded: a current frame)
INPUT_LAYOUT: tuple[tuple[str, int, int], ...] = (
    ("init", 0, 1), ("n", 1, 1), ("rpy", 2, 3), ("omega", 5, 3), ("hover_throttle", 8, 1),
    ("p_B", 9, 48), ("age", 57, 1),
)
INPUT_ARRAY_ID = 2
MAX_INPUT_MARKS = 16
CONFIG_MAGIC = b"IBVSCFG1"


def input_message(inp: TickInput) -> mav.MAVLink_debug_float_array_message:
    n = int(inp.p_B.shape[0])
    if n > MAX_INPUT_MARKS:
        raise ValueError(f"{n} marks: the input record holds at most {MAX_INPUT_MARKS}")
    v = np.zeros(58)
    v[0], v[1] = float(inp.init), n
    v[2:5], v[5:8], v[8] = inp.rpy_rad, inp.omega_B_rad_s, inp.hover_throttle
    v[9:9 + 3 * n] = inp.p_B.reshape(-1)
    v[57] = inp.age_s
    return mav.MAVLink_debug_float_array_message(round(inp.t_s * 1e6), _name("ibvs_in"),
                                                 INPUT_ARRAY_ID, v.tolist())


def parse_input(time_usec: int, data: NDArray[np.floating]) -> TickInput:
    """The :class:`TickInput` of one ``ibvs_in`` record (float32 data, as logged)."""
    d = np.asarray(data, dtype=np.float32).astype(np.float64)
    n = int(d[1])
    if not 3 <= n <= MAX_INPUT_MARKS:
        raise ValueError(f"input record at {time_usec} us has n = {d[1]}")
    return TickInput(int(time_usec) * 1e-6, (float(d[2]), float(d[3]), float(d[4])),
                     (float(d[5]), float(d[6]), float(d[7])), d[9:9 + 3 * n].reshape(n, 3),
                     float(d[8]), bool(d[0] != 0.0), float(d[57]) if d.size > 57 else 0.0)


def config_messages(text: str) -> list[mav.MAVLink_encapsulated_data_message]:
    """The configuration record: CONFIG_MAGIC, u32 length, zlib(text) in 253-byte chunks."""
    z = zlib.compress(text.encode())
    blob = CONFIG_MAGIC + struct.pack("<I", len(z)) + z
    chunks = [blob[i:i + 253] for i in range(0, len(blob), 253)]
    return [mav.MAVLink_encapsulated_data_message(k, list(c.ljust(253, b"\0")))
            for k, c in enumerate(chunks)]


def parse_config(chunks: list[tuple[int, bytes]]) -> str | None:
    """The configuration text from ENCAPSULATED_DATA ``(seqnr, data)`` in log order (the
    first complete record), or None."""
    blob = b""
    for seqnr, data in chunks:
        if seqnr == 0:
            blob = bytes(data)
        elif blob and seqnr * 253 == len(blob):
            blob += bytes(data)
        else:
            continue
        if blob.startswith(CONFIG_MAGIC) and len(blob) >= 12:
            n = struct.unpack("<I", blob[8:12])[0]
            if len(blob) >= 12 + n:
                try:
                    return zlib.decompress(blob[12:12 + n]).decode()
                except (zlib.error, UnicodeDecodeError):
                    blob = b""
    return None
