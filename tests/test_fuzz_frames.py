"""Frame fuzzing, the CI subset (docs/reliability.md, "Fuzzing"): corrupt, truncated,
zero-size JPEG parts and bad part headers served over real local HTTP into MjpegClient
and FrameProcessor, the camera reader thread on such streams, bad image arrays into the
processor, random bytes into the multipart parser."""

from __future__ import annotations

import random
import time

from hypothesis import given, settings
from hypothesis import strategies as st

from companion.vision.camera import CameraFrame, open_camera
from companion.vision.mjpeg_client import MjpegPartParser, MjpegProtocolError
from tests import fuzz_frames as ff


def test_bad_parts_over_http_give_named_misses() -> None:
    s = ff.run_streams(25, seed=3)
    assert s["parts"] == 300
    kinds = {k.split(":")[0] for k in s}
    assert kinds >= {"good", "empty", "truncated", "garbage", "small", "bad_ts"}
    assert s["good:seen"] > 80


def test_bad_arrays_give_named_misses() -> None:
    s = ff.run_arrays(1200, seed=4)
    assert s["right:seen"] > 50 and sum(v for k, v in s.items() if k.endswith(":miss")) > 900


def test_the_reader_thread_survives_random_streams() -> None:
    """As the daemon reads: newest part only, processing in the reader thread; every
    processed frame is seen at the drawn marks or a named miss, the reader never stops."""
    proc, want = ff.processor(), None
    want = ff.expected_bearings(proc)
    for k in range(3):
        parts, _ = ff.stream_case(random.Random(f"reader:{k}"), n_parts=10)
        out: list[str] = []

        def process(f: CameraFrame, out: list[str] = out) -> object:
            m = proc(f)
            ok = m.bearings_B is not None and abs(m.bearings_B - want).max() < 2e-3
            out.append("seen" if ok else m.reason or "displaced")
            return m

        with ff.ScriptServer([*parts, ff.part(ff.GOOD_JPEG)], gap_s=0.03, seed=k) as srv:
            cam = open_camera(srv.url, process, 2.0, 0.5)
            try:
                assert srv.sent.wait(5.0)
                time.sleep(0.15)
                assert cam.error is None
            finally:
                cam.close()
        assert out and out[-1] == "seen"
        assert all(o for o in out)


@settings(max_examples=400, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=300),
                          st.sampled_from([b"--fz\r\n", b"\r\n\r\n", b"Content-Length: 5\r\n",
                                           b"Content-Length: -1\r\n", b"\r\n", b"--fz",
                                           b"Content-Type: image/jpeg\r\n", b"X:y\r\n"])),
                max_size=40))
def test_the_multipart_parser_only_raises_protocol_errors(chunks: list[bytes]) -> None:
    p = MjpegPartParser("fz", max_part_bytes=4096)
    try:
        for c in chunks:
            for part in p.feed(c):
                assert isinstance(part.body, bytes)
    except MjpegProtocolError:
        pass
