"""Campaigns on real dask clusters: a LocalCluster of 2 worker processes, and a separately
started ``dask scheduler`` with 2 ``dask worker`` processes on 127.0.0.1. The same SPEC
gives the same rows on both; a worker killed mid-campaign loses only its in-flight task,
which runs again, so every case is in the table exactly once; a resumed campaign runs
only what DIR lacks."""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from sim_bridge.campaign import run_campaign
from sim_bridge.campaign_spec import load_spec
from sim_bridge.campaign_store import read_cases

REPO = Path(__file__).resolve().parents[1]
DASK = os.path.join(os.path.dirname(sys.executable), "dask")
N = 64

# 8 x 8 starts of the paper's scene, 30 s each through the daemon's tick on a batch of 8
# (8 tasks of about 1 s): long enough for a worker to be killed while it holds one
SPEC = f"""
base: {REPO / 'configs' / 'paper.yaml'}
runner: ideal_batch
batch: 8
set:
  simulation.duration_s: 30.0
  initial.p_W_m[2]: -3.0
axes:
  initial.p_W_m[0]: {{linspace: [-6.0, -1.5, 8]}}
  initial.p_W_m[1]: {{linspace: [-4.5, 4.5, 8]}}
"""


def rows(out: Path) -> list[dict]:
    return read_cases(str(out)).to_pylist()


def same(a: list[dict], b: list[dict]) -> bool:
    """Row for row, column for column; NaN equals NaN (a float that is not a number in
    both), everything else exactly (the same floats, not close ones)."""
    def eq(x, y):
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x):
            return math.isnan(y)
        return x == y
    return len(a) == len(b) and all(ra.keys() == rb.keys() and all(eq(ra[k], rb[k])
                                                                   for k in ra)
                                    for ra, rb in zip(a, b, strict=True))


def wait_first_part(cli: subprocess.Popen, out: Path) -> Path:
    """Until the campaign process has written its first part (or ended): DIR/parts."""
    parts = out / "parts"
    t0 = time.monotonic()
    while cli.poll() is None and time.monotonic() - t0 < 300:
        if parts.is_dir() and any(p.suffix == ".parquet" for p in parts.iterdir()):
            break
        time.sleep(0.02)
    return parts


class ExternalCluster:
    """``dask scheduler`` and ``dask worker`` as separate processes (no nanny: a killed
    worker stays dead)."""

    def __init__(self, tmp: Path, n_workers: int = 2) -> None:
        tmp.mkdir(parents=True, exist_ok=True)
        self.file = tmp / "scheduler.json"
        self.procs: list[subprocess.Popen] = []
        self.procs.append(self._spawn([DASK, "scheduler", "--host", "127.0.0.1", "--port",
                                       "0", "--no-dashboard", "--scheduler-file",
                                       str(self.file)]))
        t0 = time.monotonic()
        while not self.file.exists() and time.monotonic() - t0 < 60:
            time.sleep(0.1)
        assert self.file.exists(), "the dask scheduler did not start"
        import json

        self.address = json.loads(self.file.read_text())["address"]
        self.workers = [self._spawn([DASK, "worker", "--scheduler-file", str(self.file),
                                     "--nthreads", "1", "--nworkers", "1", "--no-nanny",
                                     "--no-dashboard", "--host", "127.0.0.1",
                                     "--name", f"w{i}"]) for i in range(n_workers)]
        self.procs += self.workers
        from distributed import Client

        with Client(self.address, timeout="30s") as c:
            c.wait_for_workers(n_workers, timeout=60)

    def _spawn(self, cmd: list[str]) -> subprocess.Popen:
        return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                cwd=REPO, start_new_session=True)

    def close(self) -> None:
        for p in reversed(self.procs):  # the workers first: they leave the scheduler
            if p.poll() is None:
                p.terminate()
        for p in reversed(self.procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


@pytest.fixture(scope="module")
def spec_path(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("campaign") / "spec.yaml"
    p.write_text(SPEC, encoding="utf-8")
    return p


@pytest.fixture(scope="module")
def local(spec_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    res = run_campaign(load_spec(spec_path), str(out), workers=2, progress=False)
    return res, out


@pytest.fixture(scope="module")
def external(tmp_path_factory):
    c = ExternalCluster(tmp_path_factory.mktemp("dask"))
    yield c
    c.close()


def test_a_local_cluster_runs_every_case_once(local):
    res, out = local
    assert (res.n_cases, res.cases_run, res.cases_skipped, res.tasks_lost) == (N, N, 0, 0)
    assert res.workers == 2 and res.cases_failed == 0
    r = rows(out)
    assert [x["case"] for x in r] == list(range(N))
    # the scene's behaviour, not only the bookkeeping: the set point's neighbourhood
    # converges, and the far corners trip Q > sigma I (the paper's Fig. 2 region)
    near = [x for x in r if abs(x["initial.p_W_m[0]"] + 3.0) < 1.0
            and abs(x["initial.p_W_m[1]"]) < 1.5]
    assert near and all(x["converged"] for x in near)
    assert 10 <= sum(x["converged"] for x in r) <= 54
    assert {x["failsafe_monitor"] for x in r} - {None} <= {"delta1", "q_low", "saturation"}
    for name in ("converged.png", "errors.png", "map_0_1.png"):
        assert (out / name).stat().st_size > 10_000


def test_a_separate_scheduler_and_workers_give_identical_rows(local, external, spec_path,
                                                              tmp_path):
    res = run_campaign(load_spec(spec_path), str(tmp_path), scheduler=external.address,
                       progress=False, plots=False)
    assert res.workers == 2 and res.cases_run == N
    assert same(rows(tmp_path), rows(local[1]))


def test_a_killed_worker_loses_only_its_task_and_every_case_lands_once(local, spec_path,
                                                                       tmp_path):
    """The CLI against a separate scheduler; one of its two workers is SIGKILLed once the
    first part is written (both hold a task then). The scheduler runs that task again on
    the other worker."""
    c = ExternalCluster(tmp_path / "dask")
    try:
        out = tmp_path / "out"
        cli = subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", "campaign",
                                str(spec_path), "--out", str(out), "--scheduler", c.address],
                               cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
        parts = wait_first_part(cli, out)
        from distributed import Client

        with Client(c.address, timeout="30s") as probe:
            info = probe.scheduler_info()["workers"]
            w0 = next(a for a, w in info.items() if w["name"] == "w0")
            in_flight = probe.processing()[w0]
            os.kill(c.workers[0].pid, signal.SIGKILL)
        n_before = len(list(parts.glob("*.parquet")))
        assert cli.poll() is None and n_before < 8, "the campaign ended before the kill"
        assert in_flight, "w0 held no task when it was killed"
        stdout, stderr = cli.communicate(timeout=300)
        assert cli.returncode == 0, stderr
        assert c.workers[0].wait(timeout=10) == -signal.SIGKILL
        assert f"{N} cases ({N} run now" in stdout
        assert "campaign: converged " in stdout and "failsafes: " in stdout
        r = rows(out)
        assert [x["case"] for x in r] == list(range(N))  # each case exactly once
        assert same(r, rows(local[1]))
        assert len(list(parts.glob("*.parquet"))) == 8
    finally:
        c.close()


def test_a_resumed_campaign_runs_only_what_dir_lacks(local, spec_path, tmp_path):
    """Three parts removed, one cut in half (a part is written whole by rename, so this is
    damage from outside), and a killed writer's temporary file: the resumed run computes
    the four tasks again, skips the other four, and the table is the first one."""
    out = tmp_path / "resume"
    shutil.copytree(local[1], out)
    parts = sorted((out / "parts").glob("*.parquet"))
    for p in parts[:3]:
        p.unlink()
    data = parts[5].read_bytes()
    parts[5].write_bytes(data[: len(data) // 2])
    (out / "parts" / "task-00007.parquet.tmp-1234").write_bytes(b"PAR1 half a part")
    (out / "cases.parquet").unlink()
    res = run_campaign(load_spec(spec_path), str(out), workers=2, progress=False,
                       plots=False)
    assert (res.cases_run, res.cases_skipped) == (4 * 8, 4 * 8)
    assert len(res.notes) == 1 and "task-00005.parquet" in res.notes[0]
    assert same(rows(out), rows(local[1]))
    assert not list((out / "parts").glob("*.tmp-*"))
    again = run_campaign(load_spec(spec_path), str(out), workers=2, progress=False,
                         plots=False)
    assert (again.cases_run, again.cases_skipped, again.workers) == (0, N, 0)


def test_a_dir_of_another_campaign_is_refused(local, tmp_path):
    other = tmp_path / "spec.yaml"
    other.write_text(SPEC.replace("30.0", "31.0"), encoding="utf-8")
    from companion.configtools import ConfigError

    with pytest.raises(ConfigError, match="holds another campaign"):
        run_campaign(load_spec(other), str(local[1]), workers=2, progress=False)


def test_seeds_and_workers_do_not_change_a_simulate_row(tmp_path):
    """The ``simulate`` runner (sensing noise drawn from simulation.seed): two seeds of
    two hover errors on 1 and on 2 workers give identical rows, and the two seeds differ."""
    spec = tmp_path / "sim.yaml"
    spec.write_text(f"base: {REPO / 'configs' / 'realistic.yaml'}\nseeds: 2\nbatch: 1\n"
                    "set: {simulation.duration_s: 1.0}\n"
                    "axes: {simulation.hover_thrust_error: [0.0, 0.1]}\n", encoding="utf-8")
    s = load_spec(spec)
    run_campaign(s, str(tmp_path / "one"), workers=1, progress=False, plots=False)
    run_campaign(s, str(tmp_path / "two"), workers=2, progress=False, plots=False)
    a, b = rows(tmp_path / "one"), rows(tmp_path / "two")
    assert same(a, b) and len(a) == 4
    assert a[0]["seed"] == 0 and a[1]["seed"] == 1
    assert a[0]["final_position_error_m"] != a[1]["final_position_error_m"]
    tab = pq.read_table(tmp_path / "one" / "cases.parquet")
    assert tab.schema.field("simulation.hover_thrust_error").type == "double"


def test_a_killed_campaign_keeps_its_finished_tasks_and_resumes(local, external, spec_path,
                                                                tmp_path):
    """The CLI itself SIGKILLed once a part is written (no chance to clean up): every part
    left in DIR is whole, the same command then runs only the rest, and the table is the
    one of an uninterrupted run."""
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "sim_bridge.cli", "campaign", str(spec_path), "--out",
            str(out), "--scheduler", external.address]
    cli = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    parts = wait_first_part(cli, out)
    cli.kill()
    cli.wait(timeout=30)
    kept = sorted(parts.glob("*.parquet"))
    assert 1 <= len(kept) < 8 and not (out / "cases.parquet").exists()
    for p in kept:
        assert pq.read_table(p).num_rows == 8  # whole parts only
    res = run_campaign(load_spec(spec_path), str(out), scheduler=external.address,
                       progress=False, plots=False)
    assert res.cases_skipped == 8 * len(kept) and res.cases_run == N - 8 * len(kept)
    assert same(rows(out), rows(local[1]))
