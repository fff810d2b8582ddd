"""Every required dependency of pyproject.toml (``[project.dependencies]``, the daemon's
slim install, and the extras ``analysis`` and ``sim`` that ``[dev]`` installs) is
installed, imports, and does the one thing the product needs of it; a broken install is a
failure naming the distribution and the module, never a skipped test.

No test in ``tests/`` may skip for a required dependency (``importorskip``): they import
them plainly, so a missing module is a collection ERROR naming it. Skips are only for
what the product does not require (SITL builds named by environment variables, the
shared flight log, root, a private mount namespace), and each skip reason names it.
"""

from __future__ import annotations

import asyncio
import importlib
import importlib.metadata as md
import re
import threading
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: distribution name (normalised) -> the import names the product uses from it
IMPORTS: dict[str, tuple[str, ...]] = {
    "numpy": ("numpy",),
    "pymavlink": ("pymavlink.mavutil", "pymavlink.dialects.v20.ardupilotmega"),
    "mavsdk": ("mavsdk.asyncio",),
    "opencv-python-headless": ("cv2", "cv2.aruco"),
    "pyyaml": ("yaml",),
    "matplotlib": ("matplotlib", "matplotlib.pyplot"),
    "pyulog": ("pyulog",),
    "numba": ("numba",),
    "distributed": ("distributed", "dask"),
    "pyarrow": ("pyarrow", "pyarrow.parquet"),
}


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _names(specs: list[str]) -> list[str]:
    out = []
    for spec in specs:
        m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", spec)
        assert m, f"pyproject.toml: cannot read the dependency {spec!r}"
        out.append(_norm(m.group(1)))
    return out


def _project() -> dict:
    with open(ROOT / "pyproject.toml", "rb") as fh:
        return tomllib.load(fh)["project"]


def core() -> list[str]:
    """The distribution names of ``[project.dependencies]``: the daemon's slim install."""
    return _names(_project()["dependencies"])


def required() -> list[str]:
    """What the product needs with its extras ``analysis`` and ``sim`` (what ``[dev]``
    installs besides the test tools), normalised (PEP 503), each once."""
    extras = _project()["optional-dependencies"]
    return list(dict.fromkeys(core() + _names(extras["analysis"] + extras["sim"])))


#: the extras' distributions, which the daemon never imports (tests/test_slim_install.py)
NOT_IN_CORE = ("matplotlib", "pyulog", "numba", "distributed", "pyarrow")


def test_every_required_dependency_has_its_import_names() -> None:
    deps = required()
    # numpy pymavlink mavsdk opencv pyyaml matplotlib pyulog numba distributed pyarrow
    assert len(deps) >= 10, deps
    missing = [d for d in deps if d not in IMPORTS]
    assert not missing, (f"{missing}: in pyproject.toml's dependencies but not in "
                         "tests/test_dependencies.py IMPORTS (add their import names)")


def test_the_slim_install_has_only_what_the_daemon_needs() -> None:
    assert sorted(core()) == sorted(["numpy", "pymavlink", "mavsdk", "opencv-python-headless",
                                     "pyyaml"])
    assert not set(NOT_IN_CORE) & set(core())
    assert set(NOT_IN_CORE) <= set(required())
    assert "ibvs-companion[analysis,sim]" in _project()["optional-dependencies"]["dev"]


@pytest.mark.parametrize("dist", required())
def test_required_dependency_imports(dist: str) -> None:
    try:
        version = md.version(dist)
    except md.PackageNotFoundError:
        pytest.fail(f"required dependency {dist!r} (pyproject.toml) is not installed: "
                    f"pip install -e '.[dev]'", pytrace=False)
    for mod in IMPORTS.get(dist, ()):
        try:
            importlib.import_module(mod)
        except Exception as exc:  # ImportError, or a broken native library
            pytest.fail(f"required dependency {dist} {version}: import {mod} failed: "
                        f"{type(exc).__name__}: {exc}", pytrace=False)


def test_opencv_has_the_aruco_detector_and_jpeg() -> None:
    import cv2
    import numpy as np

    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    img = np.full((200, 240), 255, np.uint8)
    img[50:150, 70:170] = cv2.aruco.generateImageMarker(d, 7, 100)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    assert img.shape == (200, 240)
    corners, ids, _ = cv2.aruco.ArucoDetector(d).detectMarkers(img)
    assert ids is not None and ids.ravel().tolist() == [7], ids
    # the corners of the 100 px marker at (70, 50), to a pixel (JPEG edges)
    np.testing.assert_allclose(np.sort(corners[0].reshape(4, 2)[:, 0]), [70, 70, 170, 170],
                               atol=1.5)


def test_numba_compiles() -> None:
    from numba import njit

    f = njit(lambda x: 2.0 * x + 1.0)
    assert f(3.0) == 7.0
    assert f.signatures, "numba did not compile"


def test_mavsdk_core_runs_and_sees_a_heartbeat() -> None:
    """mavsdk 4.x has no separate ``mavsdk_server`` binary: its core is the native
    ``mavsdk/lib/libcmavsdk.so`` of the wheel, loaded by ``mavsdk.asyncio``. Start it,
    give it a UDP link and a PX4 HEARTBEAT from pymavlink, and it must report the
    autopilot (so the library loads, runs its threads and parses MAVLink)."""
    from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
    from pymavlink import mavutil

    from sim_bridge.serve_process import free_port

    lib = Path(importlib.import_module("mavsdk").__file__).parent / "lib"
    assert any(lib.glob("*cmavsdk*")), f"the mavsdk wheel has no native core in {lib}"
    port = free_port()
    stop = threading.Event()

    def heartbeats() -> None:
        c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                       source_component=1)
        while not stop.wait(0.1):
            c.mav.heartbeat_send(2, 12, 0, 0, 3)  # quadrotor, PX4, standby
        c.close()

    async def session() -> object:
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await m.first_autopilot(timeout_s=10.0)
            assert system is not None, "the MAVSDK core saw no autopilot in 10 s"
            return await system.autopilot_type()

    th = threading.Thread(target=heartbeats, daemon=True)
    th.start()
    try:
        assert asyncio.run(session()) == Autopilot.PX4
    finally:
        stop.set()
        th.join(2.0)
