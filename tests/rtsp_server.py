"""A real RTSP server for the tests (GStreamer's gst-rtsp-server through PyGObject): run
with a Python that has ``gi`` and GstRtspServer (Debian: python3-gi,
gir1.2-gst-rtsp-server-1.0, gstreamer1.0-plugins-good), e.g. the system ``python3``.

    python3 tests/rtsp_server.py PORT [MJPEG_URL]

Serves ``rtsp://127.0.0.1:PORT/cam`` as RTP/JPEG (RFC 2435): the frames of an MJPEG over
HTTP stream (``sim-bridge serve``'s camera) when MJPEG_URL is given, else a 640x480
30 fps test pattern. Prints ``ready`` once listening; runs until killed. Not the
product's: a stand-in for an IP camera's RTSP server.
"""

from __future__ import annotations

import sys

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402


def main() -> None:
    port = sys.argv[1]
    if len(sys.argv) > 2:
        src = (f"souphttpsrc location={sys.argv[2]} is-live=true do-timestamp=true ! "
               "multipartdemux ! jpegdec ! videoconvert")
    else:
        src = "videotestsrc is-live=true ! video/x-raw,width=640,height=480,framerate=30/1"
    Gst.init(None)
    server = GstRtspServer.RTSPServer()
    server.set_address("127.0.0.1")
    server.set_service(port)
    factory = GstRtspServer.RTSPMediaFactory()
    # RTP/JPEG carries YUV 4:2:0 or 4:2:2 only (RFC 2435): re-encoded as I420
    factory.set_launch(f"( {src} ! videoconvert ! video/x-raw,format=I420 ! jpegenc ! "
                       "rtpjpegpay name=pay0 pt=26 )")
    factory.set_shared(True)
    server.get_mount_points().add_factory("/cam", factory)
    if server.attach(None) == 0:
        raise SystemExit(f"cannot listen on 127.0.0.1:{port}")
    print("ready", flush=True)
    GLib.MainLoop().run()


if __name__ == "__main__":
    main()
