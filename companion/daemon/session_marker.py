"""The servo-session marker: a restarted daemon never re-engages by itself (edge: files).

From the first engage the daemon keeps a small file (``daemon.session_file``, default
``companion.session`` in the working directory); it is removed only when a servo session
ends on request (DONE: ``--duration``, SIGTERM). A daemon that finds the file at start
knows that its predecessor died while servoing (SIGKILL, power, crash) or after a
failsafe or a pilot take-over: it ignores ``--engage`` (which a supervisor such as
systemd passes again) and stays passive until a *new* engage event (MAVLink command or
RC switch) arrives. Delete the file by hand to allow ``--engage`` again.

Writes are tiny and happen once per engage and once per disengage; a failure (read-only
or full disk) is reported and never stops control. The marker reaches the kernel before
:func:`mark` returns (so it survives a SIGKILL of the daemon); the ``fsync`` that makes it
survive a power cut runs on a short-lived thread, so the control loop never waits for the
storage medium (an SD card can take hundreds of ms). A marker cut short by a power cut
reads as "unreadable marker", which still counts as a stale session.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading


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
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        return f"session marker {path} not written: {exc}"
    threading.Thread(target=_sync, args=(path,), name="session-fsync", daemon=True).start()
    return None


def _sync(path: str) -> None:
    """fsync the marker and its directory (best effort, off the control thread)."""
    for p, flags in ((path, os.O_RDONLY), (os.path.dirname(os.path.abspath(path)),
                                           os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))):
        with contextlib.suppress(OSError):
            fd = os.open(p, flags)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)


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
