"""The servo-session marker: a restarted daemon never re-engages by itself (edge: files).

While the law flies the vehicle the daemon keeps a small file (``daemon.session_file``,
default ``companion.session`` in the working directory) that says so; it is removed when
the session ends under the daemon's control (DONE, FAILSAFE, PASSIVE). A daemon that
finds the file at start knows that its predecessor died while servoing (SIGKILL, power,
crash): it ignores ``--engage`` (which a supervisor such as systemd would pass again) and
stays passive until a *new* engage event (MAVLink command or RC switch) arrives. Delete
the file by hand to allow ``--engage`` again.

Writes are tiny and happen once per engage and once per disengage; a failure (read-only
or full disk) is reported and never stops control.
"""

from __future__ import annotations

import contextlib
import json
import os


def stale_session(path: str) -> str | None:
    """A description of the session a previous run left behind, or None."""
    if not path or not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            d = json.load(f)
        return f"pid {d.get('pid')}, engaged at t={d.get('t_engaged_s')} s, tlog " \
               f"{d.get('tlog')!r}"
    except (OSError, ValueError, AttributeError):
        return "unreadable marker"


def mark(path: str, t_engaged_s: float, tlog: str) -> str | None:
    """Write the marker atomically; returns an error text instead of raising."""
    if not path:
        return None
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "w") as f:
            json.dump({"pid": os.getpid(), "t_engaged_s": round(t_engaged_s, 3),
                       "tlog": tlog}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        return f"session marker {path} not written: {exc}"
    return None


def clear(path: str) -> str | None:
    if not path:
        return None
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
    except OSError as exc:
        return f"session marker {path} not removed: {exc}"
    return None
