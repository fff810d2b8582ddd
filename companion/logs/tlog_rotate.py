"""Keep the tlogs of earlier sessions (edge: files). Before a new session writes
``companion.tlog``, the previous one becomes ``companion.1.tlog``, that one
``companion.2.tlog``, and so on: a restarted daemon (a service after a crash) never
overwrites the log of the flight that ended it. The oldest beyond ``keep`` files, or
beyond ``max_total_bytes`` together (the newest kept first), are removed, each said in a
note. The names keep the ``.tlog`` extension, so MAVExplorer and ``companion analyze``
open them as they are.
"""

from __future__ import annotations

import os


def numbered(path: str, k: int) -> str:
    """``companion.tlog`` -> ``companion.<k>.tlog`` (k = 0: the path itself)."""
    if k == 0:
        return path
    stem, ext = os.path.splitext(path)
    return f"{stem}.{k}{ext}"


def rotate(path: str, keep: int, max_total_bytes: int) -> list[str]:
    """Shift ``path`` and its numbered predecessors up by one; remove what exceeds
    ``keep`` files or ``max_total_bytes``. Returns notes on what was removed. Raises
    ``OSError`` when a rename fails (the caller must then not overwrite ``path``)."""
    if not os.path.exists(path):
        return []
    notes: list[str] = []
    k = 0
    while os.path.exists(numbered(path, k + 1)):
        k += 1
    for i in range(k, -1, -1):  # oldest first, so no rename lands on a file
        if i + 1 > keep:
            os.remove(numbered(path, i))
            notes.append(f"removed {numbered(path, i)} (daemon.tlog_keep {keep})")
        else:
            os.replace(numbered(path, i), numbered(path, i + 1))
    kept = []
    i = 1
    while os.path.exists(numbered(path, i)):
        kept.append(numbered(path, i))
        i += 1
    total = 0
    for n, name in enumerate(kept):  # newest first: the cap removes the oldest
        total += os.path.getsize(name)
        if total > max_total_bytes:
            for old in kept[n:]:
                os.remove(old)
                notes.append(f"removed {old} (daemon.tlog_keep_total_mb "
                             f"{max_total_bytes / 1e6:g})")
            break
    return notes
