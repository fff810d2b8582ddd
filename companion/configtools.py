"""YAML -> frozen dataclasses, validated once: the project's one way to load config.

:func:`build` fills a frozen dataclass from a mapping using the field type hints
(``float``, ``int``, ``bool``, ``str``, ``tuple[float, ...]``, fixed-length tuples,
``X | None``, nested dataclasses, numeric arrays). Unknown keys, missing required keys, wrong types
and non-finite numbers are refused with a :class:`ConfigError` that names the file, the
key path and the reason. Range checks belong to the dataclass's ``__post_init__``
(raise ``ValueError``: it is re-raised as a ``ConfigError`` with the key path).
Defaults live only in the dataclass fields.
"""

from __future__ import annotations

import dataclasses
import math
import os
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

import numpy as np
import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file is malformed: ``file: key: reason``."""

    def __init__(self, src: str, key: str, reason: str) -> None:
        self.src, self.key, self.reason = src, key, reason
        super().__init__(f"{src}: {key}: {reason}" if key else f"{src}: {reason}")


def load_yaml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a YAML mapping; refuse a missing file, bad YAML, or a non-mapping document."""
    src = os.fspath(path)
    try:
        with open(src, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise ConfigError(src, "", f"cannot read: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise _yaml_error(src, exc) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(src, "<top>",
                          f"top level must be a mapping, got {type(data).__name__}")
    return data


def _yaml_error(src: str, exc: yaml.YAMLError) -> ConfigError:
    """A YAML syntax error on one line: the place (line, column) stands for the key."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    context = getattr(exc, "context", None)
    where = f"line {mark.line + 1} column {mark.column + 1}" if mark is not None else "<yaml>"
    return ConfigError(src, where, f"invalid YAML: {problem}"
                       + (f" ({context})" if context else ""))


_MAVLINK_HOSTPORT = ("tcp", "tcpin", "udp", "udpin", "udpout", "udpbcast")
_LOG_SUFFIXES = (".tlog", ".bin", ".log", ".px4log", ".ulg", ".mavlink", ".raw")
_CAMERA_SCHEMES = ("http", "https", "rtsp", "rtsps", "rtmp", "udp", "tcp", "file")


def _port_problem(url: str, port: str) -> str | None:
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        return f"{url!r}: port {port!r} is not a number in 1..65535"
    return None


def mavlink_url_problem(url: str) -> str | None:
    """Why ``url`` is not a MAVLink link pymavlink can open, or None. Accepted:
    ``udpin: udpout: udp: udpbcast: tcp: tcpin:`` + ``HOST:PORT``, ``uds:`` / ``unix:`` +
    socket path, ``mcast:``, a serial device (``/dev/ttyACM0``, ``COM3``; whether it is
    plugged in is checked when the link opens) and a bare ``HOST:PORT`` (UDP)."""
    if not url.strip():
        return "empty (want e.g. udpin:0.0.0.0:14540, tcp:127.0.0.1:5760 or /dev/ttyACM0)"
    if url.lower().endswith(_LOG_SUFFIXES) or url.lower().startswith("csv:"):
        return f"{url!r} is a log file, not a link"
    scheme, sep, rest = url.partition(":")
    if scheme == "mcast":
        return None
    if scheme in ("uds", "unix"):
        return None if rest else f"{url!r}: {scheme}: needs a socket path"
    if url.startswith("/") or (url[:3].upper() == "COM" and url[3:].isdigit()):
        return None  # a serial device
    if scheme in _MAVLINK_HOSTPORT:
        host, sep2, port = rest.rpartition(":")
        if not sep2 or not host:
            return f"{url!r}: {scheme}: needs HOST:PORT, e.g. {scheme}:127.0.0.1:14540"
        return _port_problem(url, port)
    if sep and rest.isdigit() and "/" not in scheme:  # HOST:PORT, pymavlink's UDP default
        return _port_problem(url, rest)
    known = ", ".join(f"{s}:" for s in (*_MAVLINK_HOSTPORT, "uds", "mcast"))
    return f"{url!r}: unknown link type {scheme!r} (known: {known}, a serial device path)"


def camera_source_problem(source: str) -> str | None:
    """Why ``source`` is not a camera source, or None: a device index, a device or file
    path, or a URL (``http(s) rtsp(s) rtmp udp tcp file``) with a host and a valid port.
    Whether it opens is checked at start (``camera.open_timeout_s``)."""
    if not source.strip():
        return "empty (want a device index, /dev/videoN, a file or a URL)"
    if "://" not in source:
        return None
    from urllib.parse import urlsplit

    u = urlsplit(source)
    if u.scheme.lower() not in _CAMERA_SCHEMES:
        return f"{source!r}: unknown URL scheme {u.scheme!r} (known: " \
            f"{', '.join(_CAMERA_SCHEMES)})"
    if u.scheme.lower() != "file" and not u.hostname:
        return f"{source!r}: no host"
    try:
        u.port  # noqa: B018 - raises for a non-numeric or out-of-range port
    except ValueError as exc:
        return f"{source!r}: {exc}"
    return None


def _numeric_array(src: str, key: str, v: Any) -> np.ndarray:
    """A (nested) list of numbers as a float array; ragged lists, bools and other
    types are refused (shape checks belong to the dataclass)."""
    def flat(x: Any) -> list[Any]:
        return [y for e in x for y in flat(e)] if isinstance(x, (list, tuple)) else [x]

    for x in flat(v):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise ConfigError(src, key, f"expected numbers, got {x!r}")
    try:
        a = np.array(v, dtype=float)
    except ValueError:
        raise ConfigError(src, key, "ragged or nested lists are not an array") from None
    if not np.all(np.isfinite(a)):
        raise ConfigError(src, key, "must be finite")
    return a


def _coerce(src: str, key: str, tp: Any, v: Any) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(src, key, inner[0], v)
    if dataclasses.is_dataclass(tp):
        return build(tp, v, src, key)  # type: ignore[arg-type]
    if origin is np.ndarray or "ndarray" in str(tp):
        return _numeric_array(src, key, v)
    if origin in (dict, Mapping):
        if not isinstance(v, Mapping):
            raise ConfigError(src, key, f"expected a mapping, got {v!r}")
        kt, vt = typing.get_args(tp)
        return {_coerce(src, f"{key}.{k}", kt, k): _coerce(src, f"{key}.{k}", vt, x)
                for k, x in v.items()}
    if tp is bool:
        if not isinstance(v, bool):
            raise ConfigError(src, key, f"expected true/false, got {v!r}")
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(src, key, f"expected an integer, got {v!r}")
        return v
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(src, key, f"expected a number, got {v!r}")
        if not math.isfinite(float(v)):
            raise ConfigError(src, key, f"must be finite, got {v!r}")
        return float(v)
    if tp is str:
        if not isinstance(v, str):
            raise ConfigError(src, key, f"expected a string, got {v!r}")
        return v
    if origin is tuple:
        if not isinstance(v, (list, tuple)):
            raise ConfigError(src, key, f"expected a list, got {v!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(src, f"{key}[{i}]", args[0], x) for i, x in enumerate(v))
        if len(v) != len(args):
            raise ConfigError(src, key, f"expected {len(args)} elements, got {len(v)}")
        return tuple(_coerce(src, f"{key}[{i}]", a, x)
                     for i, (a, x) in enumerate(zip(args, v, strict=True)))
    if origin is typing.Literal:
        if v not in args:
            raise ConfigError(src, key, f"must be one of {list(args)}, got {v!r}")
        return v
    raise ConfigError(src, key, f"unsupported field type {tp!r}")  # pragma: no cover


def build(cls: type[T], raw: Any, src: str, where: str = "") -> T:
    """Build the frozen dataclass ``cls`` from the mapping ``raw`` (see module doc)."""
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise ConfigError(src, where or "<top>", f"expected a mapping, got {raw!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        raise ConfigError(src, f"{where}.{unknown[0]}" if where else unknown[0],
                          f"unknown key (known: {', '.join(sorted(fields))})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key = f"{where}.{name}" if where else name
        if name not in raw:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(src, key, "required key missing")
            continue
        kwargs[name] = _coerce(src, key, hints[name], raw[name])
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(src, where or "<top>", str(exc)) from None


def apply_overrides(raw: Mapping[str, Any], overrides: Mapping[str, Any], src: str,
                    where: str = "") -> dict[str, Any]:
    """A deep copy of ``raw`` with dotted keys set (``gains.k1``, ``initial.p_W_m[0]``):
    missing or null sections are created, ``[i]`` sets one element of an existing list.
    Whether the result is a valid configuration is :func:`build`'s to say; a key that
    runs through a value that is no section, or an index out of range, is refused here.
    ``where`` prefixes the key in messages (``controller``)."""
    import copy

    out = copy.deepcopy(dict(raw))
    for dotted, value in overrides.items():
        name = f"{where}.{dotted}" if where else dotted
        node: dict[str, Any] = out
        parts = dotted.split(".")
        for p in parts[:-1]:
            if node.get(p) is None:  # absent, or null (raw gains of a normalised log)
                node[p] = {}
            nxt = node[p]
            if not isinstance(nxt, dict):
                raise ConfigError(src, name, f"{p!r} is not a section")
            node = nxt
        leaf, index = _split_index(parts[-1], src, name)
        if index is None:
            node[leaf] = copy.deepcopy(value)
            continue
        seq = node.get(leaf)
        if not isinstance(seq, list) or not -len(seq) <= index < len(seq):
            size = f"a list of {len(seq)}" if isinstance(seq, list) else "not a list"
            raise ConfigError(src, name, f"index {index} out of range ({leaf} is {size})")
        seq[index] = copy.deepcopy(value)
    return out


def _split_index(leaf: str, src: str, name: str) -> tuple[str, int | None]:
    """``"p_W_m[0]"`` -> ``("p_W_m", 0)``; ``"k1"`` -> ``("k1", None)``."""
    if not leaf.endswith("]"):
        return leaf, None
    key, sep, idx = leaf[:-1].partition("[")
    try:
        if not sep or not key:
            raise ValueError
        return key, int(idx)
    except ValueError:
        raise ConfigError(src, name, "want KEY or KEY[INDEX]") from None


# ------------------------------------------------------------ command-line values
def parse_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` pairs as dotted keys to YAML values (for
    :func:`apply_overrides`); ValueError naming the first pair that is not ``KEY=VALUE``
    (the caller words the message)."""
    out: dict[str, Any] = {}
    for p in pairs:
        k, sep, v = p.partition("=")
        if not sep or not k:
            raise ValueError(p)
        out[k] = yaml.safe_load(v)
    return out


def parse_triple(text: str, name: str) -> tuple[float, float, float]:
    """``"x,y,z"``: three finite numbers, or ValueError naming ``name`` and the text."""
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"{name} {text!r}: three comma-separated numbers") from None
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise ValueError(f"{name} {text!r}: three comma-separated finite numbers")
    return v  # type: ignore[return-value]
