"""Reference metrics of every corpus log, computed with the reference libraries only
(pymavlink DFReader / mavutil, pyulog; see ``readers.py`` for what each measures), cached
as one JSON per log in CORPUS/reference/<name>.json (or ``--cache DIR``): recomputed only
when missing, or with ``--force``.

Damaged copies (listed in CORPUS/damaged/MANIFEST.json, see ``damage.py``) also get
``covered_s``: the seconds of the undamaged source's time range the reference reader
recovered (sum of gaps <= 1 s between sorted message times, clipped to the source's
first/last), and ``source_duration_s``. Their sources' references are computed first.

    .venv/bin/python -m benchmarks.log_agreement.reference --corpus DIR [--cache DIR]
        [--force] [--jobs N] [LOG ...]        (no LOG: the whole corpus)
"""

from __future__ import annotations

import json
import os
import sys
import traceback
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutTimeout

from .corpus import Corpus, corpus_parser, detect
from .readers import READERS, covered_seconds


def compute(path: str, src_ref: dict | None) -> dict:
    """One log's reference; with ``src_ref`` (the undamaged source's reference) also
    ``covered_s`` and ``source_duration_s``."""
    kind = detect(path)
    res = READERS[kind](path, src_ref is not None)
    times = res.pop("_times", None)
    res["path"] = os.path.abspath(path)
    res["bytes"] = os.path.getsize(path)
    if src_ref is not None and src_ref.get("t_first") is not None:
        res["source_duration_s"] = src_ref.get("duration_s")
        res["covered_s"] = covered_seconds(times or [], src_ref["t_first"], src_ref["t_last"])
    return res


def _job(path: str, src_ref: dict | None, out: str) -> tuple[str, str | None]:
    try:
        res = compute(path, src_ref)
    except Exception as exc:
        res = {"path": os.path.abspath(path), "error": f"harness: {exc}",
               "traceback": traceback.format_exc()}
    os.makedirs(os.path.dirname(out), exist_ok=True)
    tmp = out + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(res, fh, indent=1, default=str)
    os.replace(tmp, out)
    return path, res.get("error")


def ensure(corpus: Corpus, paths: list[str], force: bool = False, jobs: int = 2,
           timeout: float = 900, quiet: bool = False) -> dict[str, dict]:
    """Compute missing references (undamaged first, then damaged copies, which need
    their source's reference); return {abs path: reference dict}."""
    dmg = corpus.damaged_sources()
    paths = [os.path.abspath(p) for p in paths]
    missing = [p for p in paths if force or not os.path.exists(corpus.ref_path(p))]
    todo_plain = [p for p in missing if p not in dmg]
    srcs = {dmg[p]["source"] for p in paths if p in dmg}
    todo_plain += [s for s in sorted(srcs)
                   if s not in todo_plain and not os.path.exists(corpus.ref_path(s))]
    todo_dmg = [p for p in missing if p in dmg]

    def run(batch: list[str], srcmap: dict[str, dict | None]) -> None:
        if not batch:
            return
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            futs = {ex.submit(_job, p, srcmap.get(p), corpus.ref_path(p)): p for p in batch}
            for k, (f, p) in enumerate(futs.items(), 1):
                try:
                    _, e = f.result(timeout=timeout)
                except FutTimeout:
                    e = "timeout"
                if not quiet:
                    print(f"reference [{k}/{len(batch)}] {corpus.rel(p)}"
                          f"{'  ERROR ' + e if e else ''}", file=sys.stderr, flush=True)

    run(todo_plain, {})
    srcmap: dict[str, dict | None] = {}
    for p in todo_dmg:
        try:
            with open(corpus.ref_path(dmg[p]["source"])) as fh:
                srcmap[p] = json.load(fh)
        except OSError:
            srcmap[p] = None
    run(todo_dmg, srcmap)
    out = {}
    for p in paths:
        try:
            with open(corpus.ref_path(p)) as fh:
                out[p] = json.load(fh)
        except OSError:
            out[p] = {"path": p, "error": "no reference"}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = corpus_parser(__doc__)
    ap.add_argument("logs", nargs="*", help="logs to reference (default: the whole corpus)")
    ap.add_argument("--force", action="store_true", help="recompute cached references")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 2)
    a = ap.parse_args(argv)
    corpus = Corpus.from_args(a.corpus, a.cache)
    refs = ensure(corpus, a.logs or corpus.logs(), force=a.force, jobs=a.jobs)
    bad = [p for p, r in refs.items() if r.get("error")]
    print(f"{len(refs)} references in {corpus.cache}; reference reader reported an error on "
          f"{len(bad)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
