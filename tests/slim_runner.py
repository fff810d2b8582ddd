"""``companion ...`` as on the daemon's slim install (issue 14): the modules of the
extras (``analysis``, ``sim``) and their native stacks are refused at import, as on a
machine without them, and every attempt to import one is appended to the file named by
``SLIM_ATTEMPTS`` (one module name a line), so a test can require that there were none
but numba's: the ``[fast]`` extra, which the daemon tries and goes without (its kernels
then run as plain Python).

    python tests/slim_runner.py run CONFIG --engage ...
"""

from __future__ import annotations

import importlib.abc
import os
import sys

REFUSED = ("matplotlib", "numba", "llvmlite", "pyulog", "dask", "distributed", "pyarrow",
           "sim_bridge")


class _Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name: str, path: object, target: object = None) -> None:
        if name.split(".")[0] in REFUSED:
            log = os.environ.get("SLIM_ATTEMPTS")
            if log:
                with open(log, "a", encoding="utf-8") as fh:
                    fh.write(name + "\n")
            raise ModuleNotFoundError(f"No module named {name!r} (slim install)", name=name)
        return None


def main() -> int:
    sys.meta_path.insert(0, _Refuse())
    for mod in list(sys.modules):  # nothing of them may come in already imported
        if mod.split(".")[0] in REFUSED:
            raise SystemExit(f"slim_runner: {mod} was imported before the guard")
    sys.argv = ["companion", *sys.argv[1:]]
    from companion.cli import main as companion

    return companion()


if __name__ == "__main__":
    sys.exit(main())
