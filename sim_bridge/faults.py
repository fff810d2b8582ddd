"""Faults scriptable by simulated time (pure).

A scenario lists :class:`FaultEvent` s, each active on ``[start_s, end_s)`` of simulated
time. :meth:`FaultSchedule.at` folds the events active at ``t_s`` into one
:class:`ActiveFaults`, which the emulator applies:

=================  ==========================================  ============================
kind               parameters                                  effect
=================  ==========================================  ============================
``link_loss``      ``probability`` (0..1), ``direction``       drops packets at random
``link_latency``   ``latency_s``, ``direction``                delays packets (sim time)
``link_outage``    ``direction``                               drops every packet
``camera_freeze``  ``stamps`` (``new`` / ``repeat``)            re-sends the last image
                                                               (under new seq / time, or
                                                               its own: a stuck stream)
``camera_drop``    ``probability`` (1 = every frame)           frames not delivered
``camera_jitter``  ``jitter_s``                                each frame published with an
                                                               extra latency uniform in
                                                               [0, jitter_s] (FIFO: a frame
                                                               never overtakes an earlier one)
``camera_rate``    ``rate_scale`` (0..1]                       frame rate x rate_scale (0.5:
                                                               30 -> 15 Hz), from start_s
``occlusion``      ``marks`` (indices)                         those marks not drawn
``out_of_view``    —                                           no mark drawn
``gyro_bias``      ``bias_B_rad_s`` (3)                        reported gyro and the rate
                                                               loop's feedback are biased
``gyro_noise``     ``std_rad_s``                               white noise on reported gyro
``thrust_scale``   ``scale``                                   true thrust x scale
``wind_gust``      ``W_m_s`` (3), ``ramp_s``                   extra wind, ramped in/out
``hand_held``      ``amplitude_deg``                           the vehicle held by hand
                                                               where it is and turned about
                                                               all axes (sums of sines, no
                                                               physics): a bench run for
                                                               ``companion latency``
=================  ==========================================  ============================

``direction`` is ``both`` (default), ``up`` (client to vehicle) or ``down`` (vehicle to
client). Overlapping events combine: losses as independent drops, latencies and biases
add, scales multiply (``camera_rate`` too), jitters add, occluded marks union.

:class:`DelayLine` is the pure queue behind ``link_latency``.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

T = TypeVar("T")

FAULT_PARAMS: dict[str, tuple[str, ...]] = {
    "link_loss": ("probability", "direction"),
    "link_latency": ("latency_s", "direction"),
    "link_outage": ("direction",),
    # stamps: "new" (the frozen image under the new seq / capture time, as a pipeline
    # that re-stamps a stuck buffer) or "repeat" (the frozen frame's own seq and time)
    "camera_freeze": ("stamps",),
    "camera_drop": ("probability",),
    "camera_jitter": ("jitter_s",),  # extra frame latency ~ U(0, jitter_s)
    "camera_rate": ("rate_scale",),  # the camera's frame rate x rate_scale
    "occlusion": ("marks",),
    "out_of_view": (),
    "gyro_bias": ("bias_B_rad_s",),
    "gyro_noise": ("std_rad_s",),
    "thrust_scale": ("scale",),
    "wind_gust": ("W_m_s", "ramp_s"),
    # the pilot flips the flight-mode switch at start_s (one-shot): e.g. POSCTL / LOITER
    "pilot_mode": ("mode",),
    "hand_held": ("amplitude_deg",),
}
DIRECTIONS = ("both", "up", "down")
FREEZE_STAMPS = ("new", "repeat")


@dataclass(frozen=True)
class FaultEvent:
    """One fault active on ``[start_s, end_s)`` of simulated time."""

    kind: str
    start_s: float
    end_s: float = math.inf
    probability: float = 1.0
    direction: str = "both"
    latency_s: float = 0.0
    marks: tuple[int, ...] = ()
    bias_B_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std_rad_s: float = 0.0
    scale: float = 1.0
    W_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ramp_s: float = 0.0
    mode: str = ""  # pilot_mode: the mode name the pilot selects
    stamps: str = "new"  # camera_freeze: "new" or "repeat" (see FAULT_PARAMS)
    jitter_s: float = 0.0  # camera_jitter: the largest extra latency
    rate_scale: float = 1.0  # camera_rate: frame-rate factor in (0, 1]
    amplitude_deg: float = 10.0  # hand_held: the roll / pitch swing (yaw half of it)

    def __post_init__(self) -> None:
        if self.kind not in FAULT_PARAMS:
            raise ValueError(f"fault kind {self.kind!r} is not one of {sorted(FAULT_PARAMS)}")
        if not (math.isfinite(self.start_s) and self.start_s >= 0.0):
            raise ValueError(f"{self.kind}: start_s {self.start_s!r} must be finite and >= 0")
        if not self.end_s > self.start_s:
            raise ValueError(f"{self.kind}: end_s {self.end_s!r} must be > start_s")
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"{self.kind}: probability {self.probability!r} not in [0, 1]")
        if self.direction not in DIRECTIONS:
            raise ValueError(f"{self.kind}: direction {self.direction!r} not in {DIRECTIONS}")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0.0):
            raise ValueError(f"{self.kind}: latency_s {self.latency_s!r} must be >= 0")
        if any(m < 0 for m in self.marks):
            raise ValueError(f"{self.kind}: marks {self.marks!r} must be indices >= 0")
        if not (math.isfinite(self.std_rad_s) and self.std_rad_s >= 0.0):
            raise ValueError(f"{self.kind}: std_rad_s {self.std_rad_s!r} must be >= 0")
        if not (math.isfinite(self.scale) and self.scale > 0.0):
            raise ValueError(f"{self.kind}: scale {self.scale!r} must be > 0")
        if not (math.isfinite(self.ramp_s) and self.ramp_s >= 0.0):
            raise ValueError(f"{self.kind}: ramp_s {self.ramp_s!r} must be >= 0")
        if not (math.isfinite(self.jitter_s) and 0.0 <= self.jitter_s <= 1.0):
            raise ValueError(f"{self.kind}: jitter_s {self.jitter_s!r} must be in [0, 1] s")
        if not (math.isfinite(self.rate_scale) and 0.0 < self.rate_scale <= 1.0):
            raise ValueError(f"{self.kind}: rate_scale {self.rate_scale!r} not in (0, 1]")
        if not (math.isfinite(self.amplitude_deg) and 0.0 < self.amplitude_deg <= 30.0):
            raise ValueError(f"{self.kind}: amplitude_deg {self.amplitude_deg!r} not in "
                             "(0, 30]")
        if self.stamps not in FREEZE_STAMPS:
            raise ValueError(f"{self.kind}: stamps {self.stamps!r} not in {FREEZE_STAMPS}")
        if self.kind == "pilot_mode" and not self.mode:
            raise ValueError("pilot_mode: mode (e.g. POSCTL, LOITER) is required")
        for name in ("bias_B_rad_s", "W_m_s"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"{self.kind}: {name} {v!r} must be 3 finite numbers")

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    def gust_weight(self, t_s: float) -> float:
        """0..1 envelope of a wind gust (linear ramps of ``ramp_s`` at both ends)."""
        if not self.active(t_s):
            return 0.0
        if self.ramp_s <= 0.0:
            return 1.0
        return min(1.0, (t_s - self.start_s) / self.ramp_s, (self.end_s - t_s) / self.ramp_s)


@dataclass(frozen=True)
class LinkFaults:
    """Link faults in one direction."""

    loss_probability: float = 0.0
    latency_s: float = 0.0
    outage: bool = False


@dataclass(frozen=True)
class ActiveFaults:
    """Everything in effect at one instant (the neutral value means no fault)."""

    up: LinkFaults = LinkFaults()
    down: LinkFaults = LinkFaults()
    camera_freeze: bool = False
    camera_freeze_repeat: bool = False  # the frozen frame's seq / time repeat too
    camera_drop_probability: float = 0.0
    camera_jitter_s: float = 0.0  # extra frame latency ~ U(0, camera_jitter_s)
    camera_rate_scale: float = 1.0  # frame-rate factor
    occluded_marks: frozenset[int] = frozenset()
    out_of_view: bool = False
    gyro_bias_B_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_noise_std_rad_s: float = 0.0
    thrust_scale: float = 1.0
    gust_W_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    hand_held_deg: float = 0.0  # > 0: held by hand and turned (hand_held)

    @property
    def any_link_fault(self) -> bool:
        return self.up != LinkFaults() or self.down != LinkFaults()


NO_FAULTS = ActiveFaults()


def _combine_link(events: Sequence[FaultEvent], direction: str) -> LinkFaults:
    keep = 1.0
    latency = 0.0
    outage = False
    for e in events:
        if e.direction not in ("both", direction):
            continue
        if e.kind == "link_loss":
            keep *= 1.0 - e.probability
        elif e.kind == "link_latency":
            latency += e.latency_s
        elif e.kind == "link_outage":
            outage = True
    return LinkFaults(loss_probability=1.0 - keep, latency_s=latency, outage=outage)


@dataclass(frozen=True)
class FaultSchedule:
    """The scenario's fault events; :meth:`at` is pure."""

    events: tuple[FaultEvent, ...] = ()
    seed: int = 0

    def at(self, t_s: float) -> ActiveFaults:
        act = [e for e in self.events if e.active(t_s)]
        if not act:
            return NO_FAULTS
        drop_keep = 1.0
        occluded: set[int] = set()
        bias = np.zeros(3)
        gust = np.zeros(3)
        noise_var = 0.0
        scale = 1.0
        jitter = 0.0
        rate = 1.0
        for e in act:
            if e.kind == "camera_drop":
                drop_keep *= 1.0 - e.probability
            elif e.kind == "camera_jitter":
                jitter += e.jitter_s
            elif e.kind == "camera_rate":
                rate *= e.rate_scale
            elif e.kind == "occlusion":
                occluded.update(e.marks)
            elif e.kind == "gyro_bias":
                bias += np.asarray(e.bias_B_rad_s)
            elif e.kind == "gyro_noise":
                noise_var += e.std_rad_s**2
            elif e.kind == "thrust_scale":
                scale *= e.scale
            elif e.kind == "wind_gust":
                gust += e.gust_weight(t_s) * np.asarray(e.W_m_s)
        return ActiveFaults(
            up=_combine_link(act, "up"),
            down=_combine_link(act, "down"),
            camera_freeze=any(e.kind == "camera_freeze" for e in act),
            camera_freeze_repeat=any(e.kind == "camera_freeze" and e.stamps == "repeat"
                                     for e in act),
            camera_drop_probability=1.0 - drop_keep,
            camera_jitter_s=jitter,
            camera_rate_scale=rate,
            occluded_marks=frozenset(occluded),
            out_of_view=any(e.kind == "out_of_view" for e in act),
            gyro_bias_B_rad_s=(float(bias[0]), float(bias[1]), float(bias[2])),
            gyro_noise_std_rad_s=math.sqrt(noise_var),
            thrust_scale=scale,
            gust_W_m_s=(float(gust[0]), float(gust[1]), float(gust[2])),
            hand_held_deg=sum(e.amplitude_deg for e in act if e.kind == "hand_held"),
        )

    def change_times(self) -> tuple[float, ...]:
        """Sorted instants where the set of active events changes (ramps excluded)."""
        ts = {e.start_s for e in self.events} | {e.end_s for e in self.events}
        return tuple(sorted(t for t in ts if math.isfinite(t)))

    @property
    def has_ramps(self) -> bool:
        return any(e.kind == "wind_gust" and e.ramp_s > 0.0 for e in self.events)


def fault_event_from_mapping(d: Mapping[str, Any]) -> FaultEvent:
    """Build a :class:`FaultEvent` from a YAML mapping; unknown keys are refused."""
    if not isinstance(d, Mapping):
        raise ValueError(f"a fault must be a mapping, got {type(d).__name__}")
    kind = d.get("kind")
    if kind not in FAULT_PARAMS:
        raise ValueError(f"kind {kind!r} is not one of {sorted(FAULT_PARAMS)}")
    allowed = {"kind", "start_s", "end_s", *FAULT_PARAMS[kind]}
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ValueError(f"{kind}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    if "start_s" not in d:
        raise ValueError(f"{kind}: start_s is required")
    kw: dict[str, Any] = {"kind": kind, "start_s": float(d["start_s"])}
    if d.get("end_s") is not None:
        kw["end_s"] = float(d["end_s"])
    for k in FAULT_PARAMS[kind]:
        if k not in d:
            continue
        v = d[k]
        if k in ("bias_B_rad_s", "W_m_s"):
            kw[k] = tuple(float(x) for x in v)
        elif k == "marks":
            kw[k] = tuple(int(x) for x in v)
        elif k in ("direction", "mode", "stamps"):
            kw[k] = str(v)
        else:
            kw[k] = float(v)
    return FaultEvent(**kw)


@dataclass(order=True)
class _Item(Generic[T]):
    release_s: float
    n: int
    item: T = field(compare=False)


class DelayLine(Generic[T]):
    """FIFO of items released at a simulated time (pure; the caller passes ``t_s``)."""

    def __init__(self) -> None:
        self._heap: list[_Item[T]] = []
        self._n = itertools.count()

    def push(self, release_s: float, item: T) -> None:
        heapq.heappush(self._heap, _Item(release_s, next(self._n), item))

    def pop_due(self, t_s: float) -> list[T]:
        out: list[T] = []
        while self._heap and self._heap[0].release_s <= t_s:
            out.append(heapq.heappop(self._heap).item)
        return out

    def __len__(self) -> int:
        return len(self._heap)


def gyro_reading_B_rad_s(omega_true_B_rad_s: NDArray[np.float64], faults: ActiveFaults,
                         rng: np.random.Generator) -> NDArray[np.float64]:
    """What the gyro reports: truth + bias + white noise."""
    g = np.asarray(omega_true_B_rad_s, dtype=float) + np.asarray(faults.gyro_bias_B_rad_s)
    if faults.gyro_noise_std_rad_s > 0.0:
        g = g + rng.normal(0.0, faults.gyro_noise_std_rad_s, 3)
    return g
