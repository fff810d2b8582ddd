"""``sim-bridge campaign SPEC.yaml --out DIR``: many closed-loop runs on ``dask.distributed``.

The SPEC (``sim_bridge.campaign_spec``) fixes the cases and their split into tasks; each
task runs on a worker through the daemon's own tick (``sim_bridge.campaign_runners``) and
its rows land in DIR as one Parquet part (``sim_bridge.campaign_store``). The cluster is a
``LocalCluster`` of worker processes (one thread each) unless ``--scheduler`` names a
running one. What is already in DIR is skipped, a task whose worker dies is run again by
the scheduler, and the rows are the same whatever the number or placement of workers.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

from sim_bridge import campaign_store as store
from sim_bridge.campaign_runners import TaskResult, run_task
from sim_bridge.campaign_spec import CampaignSpec, Task, load_spec

if TYPE_CHECKING:
    import pyarrow as pa
    from distributed import Client


class CampaignError(RuntimeError):
    """The campaign could not run (no scheduler, tasks lost): one line for the user."""


@dataclass(frozen=True)
class CampaignResult:
    out_dir: str
    n_cases: int
    n_tasks: int
    cases_run: int  # by this call
    cases_skipped: int  # already in DIR
    cases_failed: int  # rows with an error (a case that could not be run)
    tasks_lost: int  # tasks whose workers kept dying: not written, run again to resume
    workers: int
    wall_time_s: float  # this call, the cluster's start included
    cluster_start_s: float
    compute_s: float  # the workers' own time on the tasks run by this call
    table: pa.Table = field(repr=False, compare=False)  # what cases.parquet holds
    notes: tuple[str, ...] = ()

    @property
    def outcome(self) -> str:
        """``converged 48/54; failsafes: sink 6`` (where those metrics are kept)."""
        return outcome_summary(self.table.to_pydict())

    @property
    def cases_per_s(self) -> float:
        return self.cases_run / self.wall_time_s if self.wall_time_s > 0 else 0.0

    @property
    def overhead_per_case_s(self) -> float:
        """Worker-seconds per case spent on anything but the cases (scheduling, transfer,
        the cluster's start, idle workers at the end)."""
        if not self.cases_run:
            return 0.0
        return (self.wall_time_s * self.workers - self.compute_s) / self.cases_run


def connect(scheduler: str | None, workers: int | None) -> tuple[Client, Any]:
    """A client of the scheduler at ``scheduler``, else of a new ``LocalCluster`` of
    ``workers`` processes (default: one per core). Returns (client, cluster or None)."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise CampaignError(f"cannot reach the dask scheduler at {scheduler}: "
                                f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                                ) from None
    import dask

    n = workers or os.cpu_count() or 1
    # the nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536 (for large dataframes),
    # which makes glibc return memory at every free: the batch's many small numpy arrays
    # then run 1.6x slower (benchmarks/bench_campaign.py). Read once by each nanny, so it
    # holds for the workers it restarts too.
    env = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()
           if k != "MALLOC_TRIM_THRESHOLD_"}
    # and the workers' statistical profiler (a stack walk every 10 ms) and the event loop's
    # 20 ms tick take the GIL from the task: 15 % of a batch's time on 2 cores
    quiet = {"distributed.nanny.pre-spawn-environ": env,
             "distributed.worker.profile.enabled": False,
             "distributed.admin.tick.interval": "1s"}
    with dask.config.set(quiet):
        # on 127.0.0.1 and free ports only (the scheduler's HTTP server too: never :8787)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host="127.0.0.1", scheduler_port=0,
                               dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_campaign(spec: CampaignSpec, out_dir: str, scheduler: str | None = None,
                 workers: int | None = None, progress: bool = True,
                 plots: bool = True) -> CampaignResult:
    """Run every case of ``spec`` not yet in ``out_dir``; write the table and the plots."""
    t0 = time.perf_counter()
    store.prepare_dir(out_dir, spec)
    tasks = spec.tasks()
    done, notes = store.done_tasks(out_dir, spec, tasks)
    todo = [t for t in tasks if t.index not in done]
    for n in notes:
        print(f"campaign: {n}", file=sys.stderr)
    skipped = sum(len(t.cases) for t in tasks if t.index in done)
    compute = start_s = 0.0
    lost: set[int] = set()
    n_workers = 0
    if todo:
        client, cluster = connect(scheduler, workers)
        start_s = time.perf_counter() - t0
        try:
            n_workers = len(client.scheduler_info()["workers"])
            compute, lost = _run_tasks(client, spec, todo, out_dir, skipped, t0, progress)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    whole = [t for t in tasks if t.index not in lost]
    table = store.consolidate(out_dir, spec, whole)
    res = CampaignResult(
        out_dir=out_dir, n_cases=spec.n_cases, n_tasks=len(tasks),
        cases_run=sum(len(t.cases) for t in todo if t.index not in lost),
        cases_skipped=skipped, cases_failed=table.num_rows - table.column("error").null_count,
        tasks_lost=len(lost), workers=n_workers, wall_time_s=time.perf_counter() - t0,
        cluster_start_s=start_s, compute_s=compute, table=table, notes=tuple(notes))
    figures = {f.name: getattr(res, f.name) for f in fields(res) if f.name != "table"}
    with open(os.path.join(out_dir, "campaign.json"), "w", encoding="utf-8") as fh:
        json.dump({**figures, "cases_per_s": res.cases_per_s,
                   "overhead_per_case_s": res.overhead_per_case_s}, fh, indent=1)
    if plots and table.num_rows:
        from sim_bridge.plots_campaign import plot_campaign

        plot_campaign(spec, table, out_dir)
    return res


def campaign_table(spec: CampaignSpec, out_dir: str | None, scheduler: str | None,
                   workers: int | None, progress: bool, what: str) -> pa.Table:
    """A front end's campaign (basin, sweep): run it in ``out_dir`` (default: a temporary
    directory), without plots; its table, or a :class:`CampaignError` if tasks were lost."""
    with tempfile.TemporaryDirectory(prefix="campaign-") as tmp:
        run = run_campaign(spec, out_dir or tmp, scheduler, workers, progress, plots=False)
    if run.tasks_lost:
        raise CampaignError(f"{run.tasks_lost} tasks of the {what} lost (their workers died)")
    return run.table


def _run_tasks(client: Client, spec: CampaignSpec, todo: list[Task], out_dir: str,
               skipped: int, t0: float, progress: bool) -> tuple[float, set[int]]:
    """Submit the tasks, write each part as it arrives. Returns (compute s, lost tasks)."""
    from distributed import as_completed

    digest = spec.digest()
    keys = [f"campaign-{digest}-task-{t.index}" for t in todo]
    futures = client.map(run_task, [spec] * len(todo), todo, key=keys, pure=False)
    compute, n_done, shown = 0.0, skipped, 0.0
    lost: set[int] = set()
    by_key = {k: t for k, t in zip(keys, todo, strict=True)}
    for fut, res in as_completed(futures, with_results=True, raise_errors=False):
        task = by_key[fut.key]
        if not isinstance(res, TaskResult):  # its workers kept dying (KilledWorker)
            lost.add(task.index)
            print(f"\ncampaign: task {task.index} lost: {type(res).__name__}: {res}",
                  file=sys.stderr)
            continue
        store.write_part(out_dir, spec, res)
        compute += res.compute_s
        n_done += len(task.cases)
        if progress:
            shown = _progress(spec.n_cases, n_done, skipped, t0, shown)
    if progress and sys.stderr.isatty():
        print(file=sys.stderr)
    return compute, lost


def _progress(n: int, done: int, skipped: int, t0: float, shown: float) -> float:
    """A progress line on stderr: redrawn in place on a terminal; in a log, a new line
    at most every 10 s and at the end. Returns when it last printed."""
    now = time.perf_counter()
    tty = sys.stderr.isatty()
    if not tty and done < n and now - shown < 10.0:
        return shown
    el = now - t0
    rate = (done - skipped) / el if el > 0 else 0.0
    eta = f", {(n - done) / rate:.0f} s left" if rate > 0 and done < n else ""
    bar = "#" * round(20 * done / n) if n else ""
    print(f"{chr(13) if tty else ''}campaign: [{bar:20s}] {done}/{n} cases, {el:.1f} s{eta}",
          end="   " if tty else "\n", file=sys.stderr, flush=True)
    return now


def campaign_main(spec_path: str, out_dir: str, scheduler: str | None = None,
                  workers: int | None = None) -> int:
    """`sim-bridge campaign`: exit 0 when every case is in DIR, 1 when tasks were lost."""
    spec = load_spec(spec_path)
    try:
        res = run_campaign(spec, out_dir, scheduler, workers)
    except KeyboardInterrupt:
        print("\ncampaign: interrupted; the finished tasks are in DIR, run the same command "
              "again to resume", file=sys.stderr)
        return 130
    print(f"campaign: {res.n_cases} cases ({res.cases_run} run now, {res.cases_skipped} "
          f"already in {out_dir}), {res.cases_failed} could not be run; {res.workers} "
          f"workers, {res.wall_time_s:.1f} s ({res.cases_per_s:.1f} cases/s, "
          f"{res.overhead_per_case_s * 1e3:.1f} ms overhead per case); "
          f"{os.path.join(out_dir, 'cases.parquet')}")
    if res.outcome:
        print(f"campaign: {res.outcome}")
    if res.tasks_lost:
        print(f"campaign: {res.tasks_lost} tasks lost (their workers died); run the same "
              "command again to run them", file=sys.stderr)
        return 1
    return 0


def outcome_summary(cols: dict[str, list[Any]]) -> str:
    """``converged 48/54; failsafes: sink 6`` from the table's columns (where kept)."""
    parts = []
    if "converged" in cols:
        parts.append(f"converged {sum(bool(c) for c in cols['converged'])}/"
                     f"{len(cols['converged'])}")
    if "failsafe_monitor" in cols:
        names = [m for m in cols["failsafe_monitor"] if m is not None]
        counts = {m: names.count(m) for m in sorted(set(names))}
        parts.append("failsafes: " + (", ".join(f"{m} {n}" for m, n in counts.items())
                                      if counts else "none"))
    return "; ".join(parts)
