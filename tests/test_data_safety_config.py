"""A config error is refused at start: the real `companion run` / `sim-bridge serve` CLI,
as a subprocess, exits 2 within a short time-out with one stderr line
``PROG: error: FILE: KEY: reason`` (companion.configtools.ConfigError) - before any link,
camera or socket is opened. Bad YAML syntax names the place (``line L column C``) as the
key."""

from __future__ import annotations

import re
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from sim_bridge.serve_process import child_env
from tests.daemon_harness import BIN, ROOT

DAEMON_CFG = ROOT / "configs" / "daemon" / "emulator_px4.yaml"
SERVE_CFG = ROOT / "configs" / "emulator" / "px4_sitl.yaml"
CALIB = str(ROOT / "configs" / "cameras" / "sim_640x480.yaml")
TIMEOUT_S = 20.0  # interpreter start-up on a loaded machine; a refusal itself is instant
LINE = re.compile(r"^(?P<prog>companion|sim-bridge): error: (?P<file>[^:]+): (?P<key>[^:]+): "
                  r"(?P<reason>.+)$")


def cli(prog: str, *args: str, cwd: Path) -> tuple[int, str, float]:
    t0 = time.monotonic()
    p = subprocess.run([str(BIN / prog), *args], capture_output=True, text=True,
                       env=child_env(), timeout=TIMEOUT_S, cwd=cwd)
    return p.returncode, p.stderr, time.monotonic() - t0


def refused(prog: str, args: list[str], cwd: Path, file: str, key: str, reason: str) -> None:
    rc, err, dt = cli(prog, *args, cwd=cwd)
    assert rc == 2, (rc, err)
    lines = [m for m in map(LINE.match, err.splitlines()) if m]
    assert len(lines) == 1, err
    m = lines[0]
    assert (m["file"], m["key"]) == (file, key), err
    assert reason in m["reason"], err
    assert dt < TIMEOUT_S


def daemon_doc() -> dict[str, Any]:
    d = yaml.safe_load(DAEMON_CFG.read_text())
    d["camera"]["calibration"] = CALIB
    return d


def write(tmp: Path, doc: dict[str, Any] | str, name: str = "c.yaml") -> str:
    p = tmp / name
    p.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    return name


def _key_file(tmp: Path, body: str, mode: int) -> str:
    k = tmp / "k.key"
    k.write_text(body)
    k.chmod(mode)
    return str(k)


def _paper_gains_broken(d: dict[str, Any]) -> None:
    paper = yaml.safe_load((ROOT / "configs" / "paper.yaml").read_text())["controller"]
    paper["observer"]["lam"] = 0.15  # lambda < sigma/4 fails
    d["controller"] = paper


Mut = Callable[[dict[str, Any]], None]
# (mutation of the daemon config, extra args, key, reason); the file is the config
DAEMON_CASES: dict[str, tuple[Mut | None, list[str], str, str]] = {
    "wrong type": (lambda d: d["controller"]["tuning"].update(k2_1_s="fast"), [],
                   "controller.tuning.k2_1_s", "expected a number, got 'fast'"),
    "wrong type (daemon section)": (lambda d: d["link"].update(connect_timeout_s="soon"), [],
                                    "link.connect_timeout_s", "expected a number"),
    "unknown key": (lambda d: d["daemon"].update(tlogg="x.tlog"), [], "daemon.tlogg",
                    "unknown key"),
    "unknown key (--set)": (None, ["--set", "camera.fps=30"], "camera.fps", "unknown key"),
    "out of range": (None, ["--set", "link.attitude_rate_hz=50"], "link",
                     "attitude_rate_hz must be >= 100"),
    "gains break (12)": (_paper_gains_broken, [], "controller",
                         "lambda = 0.15 is not < sigma/4"),
    "pole placement without the waiver": (
        lambda d: d["controller"].update(allow_unproven_gains=False), [], "controller",
        "conditions (12)"),
    "missing calibration": (lambda d: d["camera"].update(calibration="nope/cam.yaml"), [],
                            "camera.calibration", "not found"),
    "bad URL": (lambda d: d["link"].update(url="udpin:localhost"), [], "link.url",
                "needs HOST:PORT"),
    "bad port": (lambda d: d["link"].update(url="udpout:127.0.0.1:99999"), [], "link.url",
                 "not a number in 1..65535"),
    "bad URL (--mavlink)": (None, ["--mavlink", "foo://bar"], "--mavlink",
                            "unknown link type 'foo'"),
    "bad camera URL": (lambda d: d["camera"].update(source="http://:8554/stream.mjpg"), [],
                       "camera.source", "no host"),
    "bad camera URL (--camera)": (None, ["--camera", "htp://127.0.0.1:8554/x"], "--camera",
                                  "unknown URL scheme 'htp'"),
}


@pytest.mark.parametrize("case", list(DAEMON_CASES))
def test_companion_run_refuses_a_bad_config(tmp_path: Path, case: str) -> None:
    mutate, extra, key, reason = DAEMON_CASES[case]
    d = daemon_doc()
    if mutate is not None:
        mutate(d)
    name = write(tmp_path, d)
    refused("companion", ["run", name, *extra], tmp_path, name, key, reason)


def test_companion_run_refuses_bad_yaml_a_bad_calibration_and_bad_key_files(
        tmp_path: Path) -> None:
    text = DAEMON_CFG.read_text().replace("  rate_hz: 50.0", "  rate_hz: [50.0")
    name = write(tmp_path, text, "syntax.yaml")
    refused("companion", ["run", name], tmp_path, name, "line 12 column 3",
            "invalid YAML: expected ',' or ']'")
    (tmp_path / "cam.yaml").write_text("image_width: 640\n")
    d = daemon_doc()
    d["camera"]["calibration"] = "cam.yaml"
    name = write(tmp_path, d)
    refused("companion", ["run", name], tmp_path, name, "camera.calibration", "unusable")
    for body, mode, reason in (("00" * 32 + "\n", 0o644, "mode 0644"),
                               ("not hex\n", 0o600, "expected 64 hex digits"),
                               ("", 0o600, "holds 0 bytes")):
        key = _key_file(tmp_path, body, mode)
        refused("companion", ["run", write(tmp_path, daemon_doc()), "--set",
                              f"link.signing_key_file={key}"], tmp_path, key,
                "link.signing_key_file", reason)
    refused("companion", ["run", name, "--set", "link.signing_key_file=none.key"], tmp_path,
            str(tmp_path / "none.key"), "link.signing_key_file", "not found")


def serve_doc() -> dict[str, Any]:
    d = yaml.safe_load(SERVE_CFG.read_text())
    d["camera"]["calibration"] = CALIB
    return d


SERVE_CASES: dict[str, tuple[Mut | None, list[str], str, str]] = {
    "wrong type": (lambda d: d["camera"].update(jpeg_quality="high"), [],
                   "camera.jpeg_quality", "expected an integer"),
    "unknown key": (lambda d: d.setdefault("link", {}).update(urll="x"), [], "link.urll",
                    "unknown key"),
    "unknown section": (lambda d: d.update(camrea={}), [], "camrea", "unknown section"),
    "missing section": (lambda d: d.pop("vehicle"), [], "vehicle",
                        "required section missing"),
    "out of range": (lambda d: d["camera"].update(jpeg_quality=0), [], "camera.jpeg_quality",
                     "must be in 1..100"),
    "missing calibration": (lambda d: d["camera"].update(calibration="nope.yaml"), [],
                            "camera.calibration", "not found"),
    "bad URL": (lambda d: d.setdefault("link", {}).update(url="udpout:localhost"), [],
                "link.url", "needs HOST:PORT"),
    "bad URL (--url)": (None, ["--url", "tcpin:127.0.0.1:70000"], "--url",
                        "not a number in 1..65535"),
    "bad fault": (lambda d: d.update(faults=[{"kind": "nope"}]), [], "faults[0]",
                  "kind 'nope' is not one of"),
}


@pytest.mark.parametrize("case", list(SERVE_CASES))
def test_sim_bridge_serve_refuses_a_bad_config(tmp_path: Path, case: str) -> None:
    mutate, extra, key, reason = SERVE_CASES[case]
    d = serve_doc()
    if mutate is not None:
        mutate(d)
    name = write(tmp_path, d)
    refused("sim-bridge", ["serve", name, "--mjpeg-port", "0", *extra], tmp_path, name, key,
            reason)


def test_sim_bridge_serve_refuses_bad_yaml_and_a_bad_key_file(tmp_path: Path) -> None:
    name = write(tmp_path, "autopilot: {flavour: px4\nlink: {}\n", "syntax.yaml")
    refused("sim-bridge", ["serve", name], tmp_path, name, "line 2 column 5",
            "invalid YAML")
    d = serve_doc()
    d["link"] = {"signing_key": _key_file(tmp_path, "00" * 32 + "\n", 0o640)}
    refused("sim-bridge", ["serve", write(tmp_path, d)], tmp_path, str(tmp_path / "k.key"),
            "link.signing_key", "mode 0640")
