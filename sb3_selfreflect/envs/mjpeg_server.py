"""A camera served as an MJPEG stream over HTTP (``multipart/x-mixed-replace``), as a Raspberry Pi serves one."""

import threading
from collections.abc import Callable
from functools import partial
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np

BOUNDARY = "frame"


class MJPEGServer:
    """
    Serves the latest published frame at ``http://<host>:<port>/stream.mjpg`` (and one JPEG at
    ``/snapshot.jpg``). :attr:`frozen` stops new frames going out (a stalled camera).

    :param host: address to bind (127.0.0.1: this machine only)
    :param port: TCP port (0: any free one, see :attr:`port`)
    :param quality: JPEG quality
    :param authorize: called with each request; a string it returns refuses the request with 403 and
        that message (None: every request is served)
    :param timeout: seconds a viewer may leave a read or a write of its connection waiting before it
        is dropped (None: no limit)
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8000,
        quality: int = 85,
        authorize: Callable[[BaseHTTPRequestHandler], str | None] | None = None,
        timeout: float | None = 10.0,
    ) -> None:
        self.host, self.quality = host, quality
        self.frozen = False
        self._jpeg: bytes | None = None
        self._sequence = 0
        self._changed = threading.Condition()
        self._running = threading.Event()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, format: str, *args: object) -> None:
                return  # quiet

            def do_GET(self) -> None:
                refusal = authorize(self) if authorize is not None else None
                if refusal is not None:
                    self.send_error(403, refusal)
                elif self.path.startswith("/snapshot.jpg") and server._jpeg is not None:
                    self._send_headers("image/jpeg", len(server._jpeg))
                    self.wfile.write(server._jpeg)
                elif self.path.startswith("/stream.mjpg"):
                    self._stream()
                else:
                    self.send_error(404, "try /stream.mjpg")

            def _send_headers(self, content_type: str, length: int | None = None) -> None:
                self.send_response(200)
                self.send_header("Content-Type", content_type)
                self.send_header("Cache-Control", "no-cache, private")
                if length is not None:
                    self.send_header("Content-Length", str(length))
                self.end_headers()

            def _stream(self) -> None:
                self._send_headers(f"multipart/x-mixed-replace; boundary={BOUNDARY}")
                sent = -1
                try:
                    while server._running.is_set():
                        with server._changed:
                            server._changed.wait_for(partial(server._fresh, sent), 0.5)
                            if server._sequence == sent or server._jpeg is None:
                                continue
                            sent, jpeg = server._sequence, server._jpeg
                        part = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
                        self.wfile.write(part.encode("ascii") + jpeg + b"\r\n")
                except (BrokenPipeError, ConnectionResetError, TimeoutError):
                    return  # the viewer left, or stopped reading

        Handler.timeout = timeout
        self._httpd = ThreadingHTTPServer((host, port), Handler)
        self._httpd.daemon_threads = True
        self.port = self._httpd.server_address[1]
        self._thread: threading.Thread | None = None

    def _fresh(self, last: int) -> bool:
        return self._sequence != last or not self._running.is_set()

    @property
    def url(self) -> str:
        """The stream's address."""
        return f"http://{self.host}:{self.port}/stream.mjpg"

    def start(self) -> "MJPEGServer":
        """Serve in a background thread."""
        self._running.set()
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="mjpeg", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and drop the viewers."""
        self._running.clear()
        with self._changed:
            self._changed.notify_all()
        self._httpd.shutdown()
        self._httpd.server_close()

    def publish(self, rgb: np.ndarray) -> None:
        """
        :param rgb: (H, W, 3) uint8 frame to send next (ignored while frozen)
        """
        if self.frozen:
            return
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        with self._changed:
            self._jpeg = jpeg.tobytes()
            self._sequence += 1
            self._changed.notify_all()
