"""The latest frame of a camera stream, read by OpenCV in a thread of its own."""

import threading
import time

import cv2
import numpy as np


class CameraError(RuntimeError):
    """The camera stream gives no fresh frame."""


class LatestFrameGrabber:
    """
    Reads a stream (e.g. MJPEG over HTTP) continuously and keeps only the newest frame: reading
    at the control rate instead lets frames queue and the latency grow to seconds. Opening and
    reading are bounded by timeouts; a broken stream is reopened.

    :param url: stream address (anything ``cv2.VideoCapture`` opens)
    :param open_timeout_ms: bound on opening the stream
    :param read_timeout_ms: bound on waiting for one frame
    :param retry_seconds: pause between reconnection attempts
    """

    def __init__(
        self, url: str, open_timeout_ms: int = 3000, read_timeout_ms: int = 1000, retry_seconds: float = 0.2
    ) -> None:
        self.url = url
        self.open_timeout_ms, self.read_timeout_ms, self.retry_seconds = open_timeout_ms, read_timeout_ms, retry_seconds
        self.reconnects = 0
        self._frame: np.ndarray | None = None
        self._stamp = 0.0
        self._new = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="frame-grabber", daemon=True)
        self._thread.start()

    def _open(self) -> cv2.VideoCapture:
        params = [
            cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
            self.open_timeout_ms,
            cv2.CAP_PROP_READ_TIMEOUT_MSEC,
            self.read_timeout_ms,
        ]
        return cv2.VideoCapture(self.url, cv2.CAP_FFMPEG, params)

    def _run(self) -> None:
        capture = None
        replay = False
        while not self._stop.is_set():
            if capture is None or not capture.isOpened():
                capture = self._open()
                if not capture.isOpened():
                    self.reconnects += 1
                    self._stop.wait(self.retry_seconds)
                    continue
                # The MJPEG server (sb3_selfreflect/envs/mjpeg_server.py) sends its latest frame to a new viewer at
                # once: after a reconnect that frame may be the one a frozen camera sent last.
                replay = self._frame is not None
            ok, frame = capture.read()
            if not ok:
                capture.release()
                capture = None
                self.reconnects += 1
                self._stop.wait(self.retry_seconds)
                continue
            if replay:
                replay = False
                continue
            with self._new:
                self._frame, self._stamp = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), time.monotonic()
                self._new.notify_all()
        if capture is not None:
            capture.release()

    def frame(self, newer_than: float = 0.0, timeout: float = 2.0) -> tuple[np.ndarray, float]:
        """
        Wait for a frame that arrived after ``newer_than`` (a ``time.monotonic()`` value).

        :return: (RGB frame, its arrival time)
        :raises CameraError: none came within ``timeout`` seconds
        """
        with self._new:
            fresh = self._new.wait_for(lambda: self._frame is not None and self._stamp > newer_than, timeout)
            if not fresh or self._frame is None:
                age = "never" if self._frame is None else f"{time.monotonic() - self._stamp:.1f} s ago"
                raise CameraError(f"no fresh frame from {self.url} within {timeout:.1f} s (last frame: {age})")
            return self._frame.copy(), self._stamp

    def close(self) -> None:
        """Stop reading."""
        self._stop.set()
        self._thread.join(timeout=5)
