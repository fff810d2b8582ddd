"""Where the log corpus, its reference cache and its damaged copies live.

A corpus is a directory of flight logs (``.bin`` DataFlash, ``.ulg`` ULog, ``.tlog``) in any
sub-directories. Inside it:

* ``reference/`` (or ``--cache DIR``): one reference JSON per log, named after the log's
  path relative to the corpus with ``/`` replaced by ``__`` (``erle/x.BIN`` ->
  ``erle__x.BIN.json``); never scanned for logs.
* ``damaged/``: the damaged copies of ``damage.py`` and its ``MANIFEST.json`` (each entry's
  ``source`` is the undamaged log, relative to the corpus or absolute).

The corpus directory is ``--corpus DIR``, by default ``$COMPANION_LOG_CORPUS``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

ENV_CORPUS = "COMPANION_LOG_CORPUS"
LOG_EXT = (".bin", ".ulg", ".tlog")
SKIP_DIRS = {"reference"}


def detect(path: str) -> str:
    """'ulog', 'dataflash' or 'tlog' from the first bytes (tlog: anything else)."""
    with open(path, "rb") as fh:
        head = fh.read(8)
    if head[:7] == b"ULog\x01\x125":
        return "ulog"
    if head[:2] == b"\xa3\x95":
        return "dataflash"
    return "tlog"


@dataclass(frozen=True)
class Corpus:
    root: str  # absolute
    cache: str  # absolute; the reference JSONs

    @classmethod
    def from_args(cls, corpus: str | None, cache: str | None = None) -> Corpus:
        root = corpus or os.environ.get(ENV_CORPUS)
        if not root:
            raise SystemExit(f"no corpus: give --corpus DIR or set {ENV_CORPUS}")
        root = os.path.abspath(root)
        if not os.path.isdir(root):
            raise SystemExit(f"corpus directory not found: {root}")
        return cls(root, os.path.abspath(cache or os.path.join(root, "reference")))

    @property
    def damaged_dir(self) -> str:
        return os.path.join(self.root, "damaged")

    @property
    def damaged_manifest(self) -> str:
        return os.path.join(self.damaged_dir, "MANIFEST.json")

    def logs(self) -> list[str]:
        """Every log file under the corpus (the cache directory excluded), sorted."""
        out = []
        for root, dirs, files in os.walk(self.root):
            dirs[:] = sorted(d for d in dirs if d not in SKIP_DIRS
                             and os.path.join(root, d) != self.cache)
            for f in sorted(files):
                if f.lower().endswith(LOG_EXT):
                    out.append(os.path.join(root, f))
        return out

    def rel(self, path: str) -> str:
        return os.path.relpath(os.path.abspath(path), self.root)

    def ref_name(self, path: str) -> str:
        rel = self.rel(path)
        if rel.startswith(".."):
            rel = os.path.abspath(path).strip("/")
        return rel.replace(os.sep, "__")

    def ref_path(self, path: str) -> str:
        return os.path.join(self.cache, self.ref_name(path) + ".json")

    def damaged_sources(self) -> dict[str, dict]:
        """{absolute damaged copy: its MANIFEST entry, ``source`` made absolute}."""
        try:
            with open(self.damaged_manifest) as fh:
                entries = json.load(fh)
        except OSError:
            return {}
        return {os.path.join(self.damaged_dir, e["file"]):
                dict(e, source=os.path.join(self.root, e["source"])) for e in entries}


def corpus_parser(doc: str | None) -> argparse.ArgumentParser:
    """The tools' argument parser: their module doc as the help, ``--corpus``, ``--cache``."""
    ap = argparse.ArgumentParser(description=doc,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--corpus", default=None,
                    help=f"the log corpus directory (default ${ENV_CORPUS})")
    ap.add_argument("--cache", default=None,
                    help="reference JSON cache directory (default CORPUS/reference)")
    return ap


def repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


def companion_command(explicit: str | None = None) -> list[str]:
    """The ``companion`` console script (pyproject [project.scripts]) next to the running
    interpreter (a venv's bin/), else ``companion.cli:main`` through this interpreter (the
    package has no ``__main__``, so ``python -m companion`` does not run it)."""
    if explicit:
        return [explicit]
    exe = Path(sys.executable).with_name("companion.exe" if os.name == "nt" else "companion")
    if exe.is_file():
        return [str(exe)]
    return [sys.executable, "-c",
            "import sys; from companion.cli import main; sys.exit(main())"]
