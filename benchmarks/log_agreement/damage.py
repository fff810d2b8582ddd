"""Damaged copies of flight logs, for the readers' robustness checks of ``compare.py``.

For each source log three copies are written to the output directory (default
CORPUS/damaged/, where ``reference.py`` and ``compare.py`` look for them):

  <sub>_<stem>__noise1pct<ext>  1 % of the bytes overwritten with random bytes at random
                                positions (random.Random seeded from --seed xor the CRC-32
                                of the file name: the same copies on every machine)
  <sub>_<stem>__trunc<ext>      cut in the middle of a record near the middle of the file
                                (the record chain walked with a minimal parser of the
                                format: DataFlash FMT lengths, ULog message headers, tlog
                                timestamp + MAVLink v1/v2 framing)
  <sub>_<stem>__zero4k<ext>     a 4096-byte block (4 kB aligned, at ~40 % of the file) zeroed

(<sub>: the source's first directory below the corpus) and a MANIFEST.json describing what
was done to each (source relative to the corpus, seed, offsets); entries of re-made copies
are replaced, the others kept.

    .venv/bin/python -m benchmarks.log_agreement.damage --corpus DIR [--out DIR] [--seed N]
        [LOG ...]        (no LOG: DEFAULT_SOURCES, the selection compare.py's table uses)
"""

from __future__ import annotations

import json
import os
import random
import struct
import sys
import zlib
from collections.abc import Callable, Iterator

from .corpus import Corpus, corpus_parser

DEFAULT_SOURCES = [
    "erle/pxf_copter_23-9-2014_51.BIN",  # ArduCopter 3.2-era, PX4 FMU
    "yladzislay/dataflash-sample-1.bin",  # ArduCopter 3.6.8 ChibiOS
    "brunoolivieri/00061-2021-11-21_18-03-38.bin",  # ArduCopter 4.1.0
    "flightcoach/pilot_0004.BIN",  # ArduPlane 4.2.3
    "sitl/ap_copter_master_2025.BIN",  # ArduCopter master 2025 SITL
    "pyulog/sample.ulg",  # PX4 (pyulog sample)
    "sitl/px4_1.15_sitl.ulg",  # PX4 1.15 SITL
    "stifael/14_19_29.ulg",  # PX4 ~1.8
    "ardusub/ardusub_small.tlog",  # QGC tlog, ArduSub
]
DEFAULT_SEED = 20240601

Records = Iterator[tuple[int, int]]


def detect_bytes(data: bytes) -> str:
    if data[:7] == b"ULog\x01\x125":
        return "ulog"
    if data[:2] == b"\xa3\x95":
        return "dataflash"
    return "tlog"


def df_record_starts(data: bytes, limit: int) -> Records:
    """(offset, length) of consecutive DataFlash records from the start while the chain is
    intact, up to offset ``limit``."""
    lengths = {0x80: 89}
    pos = 0
    n = len(data)
    while pos + 3 <= n and pos < limit:
        if data[pos] != 0xA3 or data[pos + 1] != 0x95:
            return
        t = data[pos + 2]
        ln = lengths.get(t)
        if ln is None or pos + ln > n:
            return
        if t == 0x80:
            lengths[data[pos + 3]] = data[pos + 4]
        yield pos, ln
        pos += ln


def ulog_record_starts(data: bytes, limit: int) -> Records:
    pos = 16  # file header
    n = len(data)
    while pos + 3 <= n and pos < limit:
        size, _typ = struct.unpack_from("<HB", data, pos)
        ln = 3 + size
        if pos + ln > n:
            return
        yield pos, ln
        pos += ln


def tlog_record_starts(data: bytes, limit: int) -> Records:
    """tlog: 8-byte big-endian usec timestamp followed by one MAVLink packet."""
    pos = 0
    n = len(data)
    while pos + 10 <= n and pos < limit:
        stx = data[pos + 8]
        plen = data[pos + 9]
        if stx == 0xFE:
            ln = 8 + 6 + plen + 2
        elif stx == 0xFD:
            incompat = data[pos + 10] if pos + 10 < n else 0
            ln = 8 + 10 + plen + 2 + (13 if incompat & 1 else 0)
        else:
            return
        if pos + ln > n:
            return
        yield pos, ln
        pos += ln


WALKERS: dict[str, Callable[[bytes, int], Records]] = {
    "dataflash": df_record_starts, "ulog": ulog_record_starts, "tlog": tlog_record_starts}


def truncate_mid_record(data: bytes, kind: str) -> tuple[bytes, dict]:
    target = len(data) // 2
    last = None
    for off, ln in WALKERS[kind](data, target + 1):
        last = (off, ln)
        if off + ln > target:
            break
    if last is None or last[1] < 2:
        cut = target
        info = {"cut_at": cut, "record_start": None, "record_len": None,
                "note": "record chain not walkable; cut at the middle byte"}
    else:
        off, ln = last
        cut = off + max(1, ln // 2)
        info = {"cut_at": cut, "record_start": off, "record_len": ln}
    return data[:cut], info


def noise(data: bytes, rng: random.Random, frac: float = 0.01) -> tuple[bytes, dict]:
    buf = bytearray(data)
    k = max(1, int(len(buf) * frac))
    positions = rng.sample(range(len(buf)), k)
    for p in positions:
        buf[p] = rng.randrange(256)
    changed = sum(1 for p in positions if buf[p] != data[p])
    return bytes(buf), {"bytes_overwritten": k, "bytes_changed": changed}


def zero_block(data: bytes, size: int = 4096) -> tuple[bytes, dict]:
    off = (int(len(data) * 0.4) // size) * size
    buf = bytearray(data)
    end = min(len(buf), off + size)
    buf[off:end] = bytes(end - off)
    return bytes(buf), {"offset": off, "length": end - off}


def make(corpus: Corpus, src: str, out: str, seed: int) -> list[dict]:
    """Write the three damaged copies of ``src`` to ``out``; their MANIFEST entries."""
    with open(src, "rb") as fh:
        data = fh.read()
    kind = detect_bytes(data)
    base = os.path.basename(src)
    stem, ext = os.path.splitext(base)
    rel = corpus.rel(src)
    inside = not rel.startswith("..")
    prefix = rel.split(os.sep)[0] + "_" if inside else ""  # keeps names unique
    fseed = seed ^ zlib.crc32(base.encode())
    rng = random.Random(fseed)
    entries = []
    steps: tuple[tuple[str, Callable[[bytes], tuple[bytes, dict]]], ...] = (
        ("noise1pct", lambda d: noise(d, rng)),
        ("trunc", lambda d: truncate_mid_record(d, kind)),
        ("zero4k", zero_block))
    for tag, fn in steps:
        dmg, info = fn(data)
        name = f"{prefix}{stem}__{tag}{ext}"
        with open(os.path.join(out, name), "wb") as fh:
            fh.write(dmg)
        entries.append({"file": name, "source": rel if inside else os.path.abspath(src),
                        "format": kind, "damage": tag,
                        "seed": fseed if tag == "noise1pct" else None,
                        "source_bytes": len(data), "bytes": len(dmg), **info})
        print(f"{name}: {tag} {info}")
    return entries


def main(argv: list[str] | None = None) -> int:
    ap = corpus_parser(__doc__)
    ap.add_argument("logs", nargs="*", help="source logs (default: DEFAULT_SOURCES)")
    ap.add_argument("--out", default=None, help="output directory (default CORPUS/damaged)")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--default", action="store_true",
                    help="damage DEFAULT_SOURCES (also without LOG arguments)")
    a = ap.parse_args(argv)
    corpus = Corpus.from_args(a.corpus, a.cache)
    out = a.out or corpus.damaged_dir
    logs = list(a.logs)
    if a.default or not logs:
        logs = [os.path.join(corpus.root, p) for p in DEFAULT_SOURCES]
    os.makedirs(out, exist_ok=True)
    manifest_path = os.path.join(out, "MANIFEST.json")
    manifest = []
    if os.path.exists(manifest_path):
        with open(manifest_path) as fh:
            manifest = json.load(fh)
    for src in logs:
        if not os.path.exists(src):
            print(f"missing: {src}", file=sys.stderr)
            continue
        new = make(corpus, src, out, a.seed)
        names = {e["file"] for e in new}
        manifest = [e for e in manifest if e["file"] not in names] + new
    with open(manifest_path, "w") as fh:
        json.dump(manifest, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
