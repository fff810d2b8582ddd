"""A campaign's directory: its SPEC, one Parquet part per finished task, the table.

    DIR/spec.json                the SPEC as run (its digest says which campaign DIR holds)
    DIR/parts/task-NNNNN.parquet the rows of one task, written whole or not at all
    DIR/cases.parquet            every row, in case order (rebuilt from the parts)

Every file is written to a temporary name and renamed, so a campaign killed at any point
leaves only whole parts: a part is a task done, and a resumed campaign skips it.
"""

from __future__ import annotations

import json
import os
from typing import TYPE_CHECKING, Any

import pyarrow as pa
import pyarrow.parquet as pq

from companion.configtools import ConfigError
from sim_bridge.campaign_runners import METRICS, TaskResult

if TYPE_CHECKING:
    from sim_bridge.campaign_spec import CampaignSpec, Task

_TYPES = {"float": pa.float64(), "bool": pa.bool_(), "str": pa.string()}


def schema(spec: CampaignSpec) -> pa.Schema:
    """One row per case: ``case``, ``seed``, the axes (named by their keys), the metrics,
    ``error`` (null for a case that ran)."""
    cols = [pa.field("case", pa.int64()), pa.field("seed", pa.int64())]
    for a in spec.axes:
        v = a.values[0]
        if isinstance(v, bool):
            t = pa.bool_()
        elif isinstance(v, str):
            t = pa.string()
        elif isinstance(v, list):
            t = pa.list_(pa.float64())
        elif all(isinstance(x, int) for x in a.values):
            t = pa.int64()
        else:
            t = pa.float64()
        cols.append(pa.field(a.key, t))
    kinds = METRICS[spec.runner]
    cols += [pa.field(m, _TYPES[kinds[m]]) for m in spec.metrics]
    cols.append(pa.field("error", pa.string()))
    return pa.schema(cols)


def _atomic_write(table: pa.Table, path: str) -> None:
    tmp = f"{path}.tmp-{os.getpid()}"
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def part_path(out_dir: str, task_index: int) -> str:
    return os.path.join(out_dir, "parts", f"task-{task_index:05d}.parquet")


def write_part(out_dir: str, spec: CampaignSpec, res: TaskResult) -> None:
    sch = schema(spec)
    cols: dict[str, list[Any]] = {f.name: [] for f in sch}
    for r in res.rows:
        cols["case"].append(r.case)
        cols["seed"].append(r.seed)
        for a, v in zip(spec.axes, r.values, strict=True):
            cols[a.key].append(v)
        for m, v in zip(spec.metrics, r.metrics, strict=True):
            cols[m].append(v)
        cols["error"].append(r.error)
    _atomic_write(pa.table(cols, schema=sch), part_path(out_dir, res.task))


def prepare_dir(out_dir: str, spec: CampaignSpec) -> None:
    """Create DIR for this campaign, or check that it already holds this one."""
    parts = os.path.join(out_dir, "parts")
    os.makedirs(parts, exist_ok=True)
    for name in os.listdir(parts):  # a killed writer's leftovers: never a row
        if ".tmp-" in name:
            os.remove(os.path.join(parts, name))
    path = os.path.join(out_dir, "spec.json")
    if os.path.exists(path):
        try:
            with open(path, encoding="utf-8") as fh:
                held = json.load(fh).get("digest")
        except (OSError, ValueError, AttributeError):
            held = None
        digest = spec.digest()
        if held != digest:
            raise ConfigError(out_dir, "", f"holds another campaign (digest {held}, this "
                              f"SPEC's {digest}): use another --out, or remove it")
        return
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(spec.to_json(), fh, indent=1)
    os.replace(tmp, path)


def done_tasks(out_dir: str, spec: CampaignSpec, tasks: list[Task]) -> tuple[set[int],
                                                                            list[str]]:
    """The tasks whose part is whole (its rows are the task's cases, in this schema), and
    a note for each part that was not (removed: its task runs again)."""
    done: set[int] = set()
    notes: list[str] = []
    sch = schema(spec)
    for t in tasks:
        path = part_path(out_dir, t.index)
        if not os.path.exists(path):
            continue
        try:  # the schema and the case column only, not the whole part
            ok = pq.read_schema(path).equals(sch) and pq.read_table(
                path, columns=["case"]).column("case").to_pylist() == [c.index for c in t.cases]
        except (OSError, pa.ArrowException) as exc:
            ok, why = False, str(exc).splitlines()[0]
        else:
            why = "rows of other cases or columns"
        if ok:
            done.add(t.index)
        else:
            notes.append(f"{os.path.basename(path)}: {why}; running its task again")
            os.remove(path)
    return done, notes


def consolidate(out_dir: str, spec: CampaignSpec, tasks: list[Task]) -> pa.Table:
    """``cases.parquet`` from the parts of the given tasks, in case order."""
    parts = [pq.read_table(part_path(out_dir, t.index)) for t in tasks]
    tab = pa.concat_tables(parts) if parts else schema(spec).empty_table()
    tab = tab.sort_by("case")
    _atomic_write(tab, os.path.join(out_dir, "cases.parquet"))
    return tab


def read_cases(out_dir: str) -> pa.Table:
    return pq.read_table(os.path.join(out_dir, "cases.parquet"))
