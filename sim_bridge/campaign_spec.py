"""Campaign specification: a base scenario, axes over its keys, seeds and the metrics to
keep (``sim-bridge campaign SPEC.yaml``; ``docs/campaign.md``).

A SPEC (YAML)::

    base: ../configs/realistic.yaml     # a scenario file (relative to the SPEC), or a mapping
    runner: simulate                    # simulate (default) | ideal_batch
    seeds: 3                            # simulation.seed 0, 1, 2 at every point (or a list;
                                        # default: the base's own simulation.seed)
    seed: 0                             # the draws of random axes
    set: {simulation.duration_s: 60.0}  # fixed changes to the base
    axes:                               # the campaign is their product, times the seeds
      simulation.hover_thrust_error: [-0.1, 0.0, 0.1]
      sensing.camera_latency_s: {range: [0.0, 0.1, 0.02]}     # start, stop, step (inclusive)
      vehicle.drag_1_s: {linspace: [0.0, 0.5, 6]}             # start, stop, count
      controller.desired.xi_star_W_m[0]: {uniform: [-4.0, -2.0], n: 8}
      sensing.feature_noise_rad: {normal: [0.001, 0.0002], n: 4}
    metrics: [converged, final_position_error_m, error_at_60s_m]   # default: all
    batch: 4                            # cases per task (default: the runner's)
    ideal: {rate_hz: 20.0, converged_error_m: 0.3}                 # ideal_batch only

Keys are the scenario's own (``simulate``'s sections, dotted, ``[i]`` for one element of
a list), validated as ``sim-bridge simulate`` validates them. Random axes are drawn once
from ``seed`` and the axis name, so the cases, their order and their split into tasks
depend on the SPEC alone, never on the workers.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.configtools import ConfigError, apply_overrides, build, load_yaml
from sim_bridge.campaign_runners import (
    BATCH_DEFAULT,
    IDEAL_IGNORES,
    METRICS,
    POSITION_KEYS,
    IdealParams,
)
from sim_bridge.simulate import SCENARIO_SECTIONS, load_scenario

_TOP = ("base", "runner", "seeds", "seed", "set", "axes", "metrics", "batch", "ideal")
MAX_CASES = 10_000_000
_TRIAL_VALUES = 64  # axes with more values are trial-loaded at both ends and the extremes


@dataclass(frozen=True)
class Axis:
    key: str  # a dotted scenario key
    values: tuple[Any, ...]


@dataclass(frozen=True)
class Case:
    index: int  # position in the campaign's product (the row's ``case``)
    seed: int  # simulation.seed
    values: tuple[Any, ...]  # one per axis, in the SPEC's order


@dataclass(frozen=True)
class Task:
    index: int  # also the name of its part file
    cases: tuple[Case, ...]


@dataclass(frozen=True)
class CampaignSpec:
    base: dict[str, Any]  # the scenario mapping (the SPEC's ``set`` not applied)
    source: str  # the SPEC's path, for messages
    runner: str
    axes: tuple[Axis, ...]
    seeds: tuple[int, ...]
    fixed: tuple[tuple[str, Any], ...] = ()  # ``set``
    metrics: tuple[str, ...] = ()
    batch: int = 1
    ideal: IdealParams = field(default_factory=IdealParams)
    seed: int = 0

    @property
    def n_cases(self) -> int:
        return math.prod(len(a.values) for a in self.axes) * len(self.seeds)

    def cases(self) -> list[Case]:
        """The product of the axes (the first varies slowest), the seeds innermost."""
        grids = itertools.product(*(a.values for a in self.axes), self.seeds)
        return [Case(i, g[-1], tuple(g[:-1])) for i, g in enumerate(grids)]

    def overrides(self, case: Case) -> dict[str, Any]:
        out = dict(self.fixed)
        out.update(zip((a.key for a in self.axes), case.values, strict=True))
        out["simulation.seed"] = case.seed
        return out

    def scenario_raw(self, case: Case) -> dict[str, Any]:
        """The case's scenario mapping (base, ``set``, its axis values, its seed)."""
        return apply_overrides(self.base, self.overrides(case), self.source)

    def tasks(self) -> list[Task]:
        """Consecutive cases in tasks of ``batch``. For ``ideal_batch`` a task holds cases
        that differ only in the start (the batch flies them at once): cases are grouped by
        their other axes' values first, in order of appearance."""
        cases = self.cases()
        if self.runner == "ideal_batch":
            other = [i for i, a in enumerate(self.axes) if a.key not in POSITION_KEYS]
            groups: dict[str, list[Case]] = {}
            for c in cases:
                groups.setdefault(_canon([c.values[i] for i in other]), []).append(c)
            runs = list(groups.values())
        else:
            runs = [cases]
        chunks = [run[i:i + self.batch] for run in runs for i in range(0, len(run), self.batch)]
        return [Task(i, tuple(ch)) for i, ch in enumerate(chunks)]

    def digest(self) -> str:
        """What makes two campaigns the same (a resumed DIR must hold this one)."""
        doc = {"base": self.base, "runner": self.runner, "seeds": self.seeds,
               "fixed": self.fixed, "axes": [(a.key, a.values) for a in self.axes],
               "metrics": self.metrics, "batch": self.batch,
               "ideal": [self.ideal.rate_hz, self.ideal.converged_error_m]}
        return hashlib.sha256(_canon(doc).encode()).hexdigest()[:16]

    def to_json(self) -> dict[str, Any]:
        return {"source": self.source, "digest": self.digest(), "runner": self.runner,
                "n_cases": self.n_cases, "seeds": list(self.seeds), "seed": self.seed,
                "set": dict(self.fixed), "axes": {a.key: list(a.values) for a in self.axes},
                "metrics": list(self.metrics), "batch": self.batch,
                "ideal": {"rate_hz": self.ideal.rate_hz,
                          "converged_error_m": self.ideal.converged_error_m},
                "base": self.base}


def _canon(x: Any) -> str:
    return json.dumps(x, sort_keys=True, separators=(",", ":"), allow_nan=True)


def load_spec(path: str | os.PathLike[str]) -> CampaignSpec:
    """Read and validate a SPEC file (see the module doc); a :class:`ConfigError` names the
    file, the key and the reason."""
    src = os.fspath(path)
    raw = load_yaml(src)
    base = raw.get("base")
    if isinstance(base, str):
        base_path = os.path.join(os.path.dirname(os.path.abspath(src)), base)
        base = load_yaml(base_path)
    elif base is None:
        raise ConfigError(src, "base", "required: a scenario file or mapping")
    return spec_from_mapping(raw, base, src)


def scenario_base(config: str | dict[str, Any]) -> tuple[dict[str, Any], str]:
    """A campaign's base from a scenario file or mapping, and its name for messages."""
    if isinstance(config, dict):
        return config, "<dict>"
    return load_yaml(config), config


def spec_from_mapping(raw: Mapping[str, Any], base: Any, src: str) -> CampaignSpec:
    """Validate a SPEC given as a mapping (``base`` already a scenario mapping)."""
    unknown = sorted(set(raw) - set(_TOP))
    if unknown:
        raise ConfigError(src, unknown[0], f"unknown key (known: {', '.join(_TOP)})")
    if not isinstance(base, dict):
        raise ConfigError(src, "base", f"must be a mapping, got {type(base).__name__}")
    runner = raw.get("runner", "simulate")
    if runner not in METRICS:
        raise ConfigError(src, "runner", f"{runner!r}: want one of {', '.join(METRICS)}")
    seed = raw.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(src, "seed", f"must be an integer >= 0, got {seed!r}")
    axes = tuple(_axis(src, k, v, seed, runner) for k, v in _mapping(src, "axes", raw).items())
    fixed = tuple(_mapping(src, "set", raw).items())
    for k, _ in fixed:
        _check_key(src, "set", k, runner)
        if k in (a.key for a in axes):
            raise ConfigError(src, f"set.{k}", "also an axis")
    spec = CampaignSpec(
        base=base, source=src, runner=runner, axes=axes,
        seeds=_seeds(src, raw.get("seeds", [_base_seed(base)]), runner), fixed=fixed,
        metrics=_metrics(src, raw.get("metrics"), runner),
        batch=_positive_int(src, "batch", raw.get("batch", BATCH_DEFAULT[runner])),
        ideal=build(IdealParams, raw.get("ideal"), src, "ideal"), seed=seed)
    if raw.get("ideal") is not None and runner != "ideal_batch":
        raise ConfigError(src, "ideal", "only for runner: ideal_batch")
    if spec.n_cases > MAX_CASES:
        raise ConfigError(src, "axes", f"{spec.n_cases} cases, more than {MAX_CASES}")
    _trial_load(spec)
    return spec


def _mapping(src: str, key: str, raw: Mapping[str, Any]) -> dict[str, Any]:
    v = raw.get(key) or {}
    if not isinstance(v, dict):
        raise ConfigError(src, key, f"must be a mapping of dotted keys, got {type(v).__name__}")
    return v


def _check_key(src: str, where: str, key: Any, runner: str) -> None:
    if not isinstance(key, str) or not key:
        raise ConfigError(src, f"{where}.{key}", "a key must be a dotted string")
    section = key.split(".")[0]
    if section not in SCENARIO_SECTIONS:
        raise ConfigError(src, f"{where}.{key}", f"unknown key: no section {section!r} "
                          f"(sections: {', '.join(SCENARIO_SECTIONS)})")
    if key == "simulation.seed":
        raise ConfigError(src, f"{where}.{key}", "set by `seeds:`")
    if runner == "ideal_batch" and key.startswith(IDEAL_IGNORES):
        raise ConfigError(src, f"{where}.{key}", "runner ideal_batch flies ideal sensing on "
                          "an ideal, drag-free plant in calm air: this key has no effect")


def _axis(src: str, key: Any, spec: Any, seed: int, runner: str) -> Axis:
    where = f"axes.{key}"
    _check_key(src, "axes", key, runner)
    if isinstance(spec, list):
        values = spec
    elif isinstance(spec, dict) and len(spec.keys() - {"n"}) == 1:
        values = _generated(src, where, spec, seed, key)
    else:
        raise ConfigError(src, where, "want a list of values, {range: [start, stop, step]}, "
                          "{linspace: [start, stop, n]}, {uniform: [lo, hi], n: N} or "
                          "{normal: [mean, std], n: N}")
    if not values:
        raise ConfigError(src, where, "empty axis: no values")
    values = [_plain(v) for v in values]
    kinds = {_kind(v) for v in values}
    if len(kinds) != 1 or None in kinds:
        raise ConfigError(src, where, f"values must be all numbers, all strings, all "
                          f"booleans or all lists of numbers, got {sorted(map(str, kinds))}")
    if len({_canon(v) for v in values}) != len(values):
        raise ConfigError(src, where, "repeated values")
    return Axis(key, tuple(values))


def _generated(src: str, where: str, spec: dict[str, Any], seed: int, key: str) -> list[Any]:
    (kind,) = spec.keys() - {"n"}
    args = spec[kind]
    if not (isinstance(args, list) and all(_kind(a) == "float" for a in args)):
        raise ConfigError(src, f"{where}.{kind}", f"want a list of numbers, got {args!r}")
    if kind in ("range", "linspace"):
        if len(args) != 3 or "n" in spec:
            raise ConfigError(src, f"{where}.{kind}", "want [start, stop, step|count]")
        a, b, s = (float(x) for x in args)
        if kind == "range":
            if not (s > 0 and b >= a) or (b - a) / s > MAX_CASES:
                raise ConfigError(src, f"{where}.range", "need start <= stop and step > 0")
            return [round(x, 9) for x in np.arange(a, b + 0.5 * s, s)]
        if s != int(s) or s < 1:
            raise ConfigError(src, f"{where}.linspace", "the count must be an integer >= 1")
        return [float(x) for x in np.linspace(a, b, int(s))]
    if kind not in ("uniform", "normal"):
        raise ConfigError(src, where, f"unknown generator {kind!r} (range, linspace, "
                          "uniform, normal)")
    n = _positive_int(src, f"{where}.n", spec.get("n"))
    if len(args) != 2 or (kind == "uniform" and not args[0] < args[1]) or \
            (kind == "normal" and not args[1] > 0):
        raise ConfigError(src, f"{where}.{kind}", "want [lo, hi] with lo < hi"
                          if kind == "uniform" else "want [mean, std] with std > 0")
    rng = np.random.default_rng([seed, zlib.crc32(key.encode())])
    draw = rng.uniform(*args, n) if kind == "uniform" else rng.normal(*args, n)
    return [float(x) for x in draw]


def _plain(v: Any) -> Any:
    """YAML and numpy values as plain JSON-able Python (ints of a float axis stay ints)."""
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def _kind(v: Any) -> str | None:
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int | float):
        return "float" if math.isfinite(v) else None
    if isinstance(v, str):
        return "str"
    if isinstance(v, list) and v and all(_kind(x) == "float" for x in v):
        return f"list{len(v)}"
    return None


def _base_seed(base: dict[str, Any]) -> Any:
    """Without ``seeds:``, the base scenario's own ``simulation.seed`` (default 0)."""
    sim = base.get("simulation")
    return sim.get("seed", 0) if isinstance(sim, dict) else 0


def _seeds(src: str, v: Any, runner: str) -> tuple[int, ...]:
    if isinstance(v, int) and not isinstance(v, bool):
        seeds = tuple(range(_positive_int(src, "seeds", v)))
    elif isinstance(v, list) and v and all(isinstance(s, int) and not isinstance(s, bool)
                                           and s >= 0 for s in v):
        seeds = tuple(v)
        if len(set(seeds)) != len(seeds):
            raise ConfigError(src, "seeds", "repeated seeds")
    else:
        raise ConfigError(src, "seeds", f"want a count >= 1 or a list of seeds >= 0, got {v!r}")
    if runner == "ideal_batch" and len(seeds) != 1:
        raise ConfigError(src, "seeds", "runner ideal_batch has no noise: one seed")
    return seeds


def _metrics(src: str, v: Any, runner: str) -> tuple[str, ...]:
    known = METRICS[runner]
    if v is None:
        return tuple(known)
    if not isinstance(v, list) or not v:
        raise ConfigError(src, "metrics", "want a non-empty list of metric names")
    for m in v:
        if m not in known:
            raise ConfigError(src, "metrics", f"unknown metric {m!r} for runner {runner} "
                              f"(known: {', '.join(known)})")
    if len(set(v)) != len(v):
        raise ConfigError(src, "metrics", "repeated metrics")
    return tuple(v)


def _positive_int(src: str, key: str, v: Any) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise ConfigError(src, key, f"must be an integer >= 1, got {v!r}")
    return v


def _trial_load(spec: CampaignSpec) -> None:
    """Load the scenario with ``set`` alone, then with each value of each axis on top
    (one axis at a time), so a bad key or value is one line now, not a column of failed
    cases later. Long axes are tried at their ends and extremes; a combination of values
    that cannot be run is a row with its ``error``."""
    fixed = dict(spec.fixed)
    trials: list[tuple[str, dict[str, Any]]] = [("set", fixed)]
    for a in spec.axes:
        vals = list(a.values)
        if len(vals) > _TRIAL_VALUES and isinstance(vals[0], int | float):
            vals = [vals[0], vals[-1], min(vals), max(vals)]
        trials += [(f"axes.{a.key} = {_canon(v)}", {**fixed, a.key: v}) for v in vals]
    for where, ov in trials:
        try:
            load_scenario(apply_overrides(spec.base, ov, spec.source))
        except ConfigError as exc:
            raise ConfigError(spec.source, where, f"{exc.key}: {exc.reason}"
                              if exc.key else exc.reason) from None
        except ValueError as exc:
            raise ConfigError(spec.source, where, str(exc)) from None
