"""Optional compilation of numeric kernels with numba (issue 14: "one scalar kernel, or
a compiled form checked bit-for-bit").

A kernel module writes its arithmetic once, in the subset of Python that numba compiles
(floats, ints, tuples, float64 arrays; no dataclasses, no lists built inside), marks
each function with its :class:`KernelSet`'s ``kernel`` decorator and calls
``compile()`` once before the first time-critical call. With numba importable (the
``[fast]`` or ``[sim]`` extra) and not disabled, every marked function is replaced in
the module by ``numba.njit(cache=True)`` of itself: machine code cached beside the
source (or in numba's per-user cache when that folder is read-only). Without numba, or
with ``COMPANION_JIT=0`` (or ``SIM_BRIDGE_JIT=0``) in the environment, the very same
functions run as plain Python: the same numbers, slower. Callers look kernels up on
the module at call time (``kern.step_k``) so that they see the compiled ones.

No sockets, threads or clocks: this is part of the pure core.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

#: environment variables that turn compilation off ("0"); the first is the product's,
#: the second the emulator's older name (both are honoured everywhere)
DISABLE_VARS = ("COMPANION_JIT", "SIM_BRIDGE_JIT")


def _disabled() -> bool:
    return any(os.environ.get(v, "1").strip() == "0" for v in DISABLE_VARS)


def jit_enabled() -> bool:
    """True when kernels are (to be) compiled: numba importable and not disabled."""
    if _disabled():
        return False
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def describe(compiled: bool) -> str:
    """One line for a log: how the kernels run, and how to change it."""
    if compiled:
        import numba

        return f"compiled by numba {numba.__version__}"
    if _disabled():
        return "plain Python (compilation turned off by COMPANION_JIT=0)"
    return ("plain Python (numba is not installed; `pip install 'ibvs-companion[fast]'` "
            "compiles them, about 10x faster)")


def kernel_array(a: Any) -> Any:
    """``a`` as the compiled kernels' signatures take it: a writable float64 array (a
    read-only one, e.g. a view of a frozen config, is copied; numba types read-only
    arrays apart and an explicit signature refuses them)."""
    import numpy as np

    a = np.asarray(a, dtype=np.float64)
    return a if a.flags.writeable else a.copy()


class KernelSet:
    """The kernels of one module and whether they are compiled."""

    def __init__(self, module_globals: dict[str, Any]) -> None:
        self._g = module_globals
        self.names: list[str] = []  # in definition order: callees first
        self.tried = False
        self.compiled = False

    def kernel(self, f: F) -> F:
        """Mark ``f`` as a kernel of this set."""
        self.names.append(f.__name__)
        return f

    def compile(self, signatures: dict[str, Any] | None = None) -> bool:
        """Compile (or load from the cache) every kernel, once per process; returns
        whether they are compiled (False: the plain-Python functions are in use).
        ``signatures`` maps a kernel's name to an explicit numba signature (compiled
        here); the others compile lazily on their first call with each argument type."""
        if self.tried:
            return self.compiled
        self.tried = True
        if not jit_enabled():
            return False
        from numba import njit

        sigs = signatures or {}
        for name in self.names:
            sig = sigs.get(name)
            jit = njit(cache=True) if sig is None else njit(sig, cache=True)
            self._g[name] = jit(self._g[name])
        self.compiled = True
        return True
