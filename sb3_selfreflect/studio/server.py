"""
``sb3-selfreflect car-studio``: draw the car's world in a browser and watch a trained car drive it.

    sb3-selfreflect car-studio                                   # draw and save maps
    sb3-selfreflect car-studio --map my_map.png --model logs/a2c/SonarCar-v0_1/SonarCar-v0.zip
    sb3-selfreflect car-studio --maps maps/ --models logs/      # choose among these on the page

One page on http://127.0.0.1:8050/?token=…: a canvas of the arena (walls, sand, start and target
drawn with the mouse, saved as the PNG ``SonarCar-v0(map=FILE)`` reads), the car's top-down view
live as an MJPEG stream, its sonars, and a button that trains it more on the drawn map. The page
is served to this machine only, to requests that carry the run's token (in the address printed),
name the studio's address in ``Host`` and, when they change anything, come from the page itself.
"""

import argparse
import errno
import json
import sys
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from sb3_selfreflect.envs.mjpeg_server import MJPEGServer
from sb3_selfreflect.studio.access import Access, is_loopback
from sb3_selfreflect.studio.car_studio import CarStudio, StudioError, offered_models

STATIC = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/studio.js": ("studio.js", "text/javascript"),
    "/studio.css": ("studio.css", "text/css"),
}
MAX_BODY = 8 * 1024 * 1024
# What each request that changes something sends: a JSON object, or the drawn map as a PNG.
BODY_TYPES = {"/api/map": "image/png"}
JSON_TYPE = "application/json"


class CarStudioServer:
    """
    The page, its JSON requests, and the MJPEG stream of the live view.

    :param studio: the state behind the page (its ``publish`` is set to the stream's)
    :param host: address to bind (127.0.0.1: this machine only)
    :param port: the page's TCP port (0: any free one, see :attr:`port`)
    :param camera_port: the live view's port (0: any free one)
    :param save_name: the map name the page offers to save to first
    :param access: who may talk to it (None: a new token, requests naming ``host``)
    :param timeout: seconds a connection may leave a read or a write waiting before it is dropped
    :raises OSError: when a port cannot be bound (``errno.EADDRINUSE``: in use)
    """

    def __init__(
        self,
        studio: CarStudio,
        host: str = "127.0.0.1",
        port: int = 8050,
        camera_port: int = 0,
        save_name: str = "car_map.png",
        access: Access | None = None,
        timeout: float = 10.0,
    ) -> None:
        self.studio, self.host, self.save_name = studio, host, save_name
        self.access = Access(host) if access is None else access
        self.camera = MJPEGServer(
            host,
            camera_port,
            authorize=lambda request: self.access.refusal(request, self.camera.port, False, True),
            timeout=timeout,
        )
        studio.publish = self.camera.publish
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, format: str, *args: object) -> None:
                return  # quiet

            def do_GET(self) -> None:
                path = urlsplit(self.path).path
                refusal = server.access.refusal(self, server.port, False, path not in STATIC)
                if refusal is not None:
                    self._json(HTTPStatus.FORBIDDEN, {"ok": False, "message": refusal})
                elif path in STATIC:
                    name, content_type = STATIC[path]
                    self._send(
                        HTTPStatus.OK, (resources.files(__package__) / "static" / name).read_bytes(), content_type
                    )
                elif path == "/api/state":
                    self._json(HTTPStatus.OK, {**server.studio.state(), "camera_port": server.camera.port})
                elif path == "/api/files":
                    self._json(HTTPStatus.OK, server.files())
                elif path == "/api/map.png":
                    self._send(HTTPStatus.OK, server.studio.map_png, "image/png")
                else:
                    self._json(HTTPStatus.NOT_FOUND, {"ok": False, "message": f"no page {path[:60]}"})

            def do_POST(self) -> None:
                path = urlsplit(self.path).path
                refusal = server.access.refusal(self, server.port, True, True)
                if refusal is not None:
                    self.close_connection = True  # its body, if any, is never read
                    return self._json(HTTPStatus.FORBIDDEN, {"ok": False, "message": refusal})
                status, problem = self._body_problem(path)
                if problem is not None:
                    self.close_connection = True
                    return self._json(status, {"ok": False, "message": problem})
                body = self.rfile.read(int(self.headers["Content-Length"]))  # a stalled client times out here
                try:
                    message = server.answer(path, body)
                except StudioError as error:
                    self._json(HTTPStatus.BAD_REQUEST, {"ok": False, "message": str(error)})
                except Exception as error:  # never let one request take the server down
                    self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"ok": False, "message": type(error).__name__})
                else:
                    self._json(HTTPStatus.OK, {"ok": True, "message": message})

            def _body_problem(self, path: str) -> tuple[HTTPStatus, str | None]:
                """What is wrong with the declared body, checked before any of it is read."""
                length = self.headers.get("Content-Length")
                if length is None:
                    return HTTPStatus.LENGTH_REQUIRED, "the request has no Content-Length"
                if not (length.strip().isascii() and length.strip().isdigit()):
                    return HTTPStatus.BAD_REQUEST, "the request's Content-Length is not a whole number >= 0"
                if int(length) > MAX_BODY:
                    return HTTPStatus.REQUEST_ENTITY_TOO_LARGE, f"request of {int(length)} bytes; at most {MAX_BODY}"
                expected = BODY_TYPES.get(path, JSON_TYPE)
                if (self.headers.get("Content-Type") or "").split(";")[0].strip().lower() != expected:
                    return HTTPStatus.UNSUPPORTED_MEDIA_TYPE, f"{path[:60]} takes a body of type {expected}"
                return HTTPStatus.OK, None

            def _json(self, status: HTTPStatus, data: dict[str, Any]) -> None:
                self._send(status, json.dumps(data).encode(), JSON_TYPE)

            def _send(self, status: HTTPStatus, body: bytes, content_type: str) -> None:
                self.send_response(status)
                self.send_header("Content-Type", content_type)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.send_header("X-Content-Type-Options", "nosniff")
                self.send_header("X-Frame-Options", "DENY")
                self.send_header("Referrer-Policy", "no-referrer")  # the token is in the page's address
                self.send_header("Content-Security-Policy", server.content_policy())
                self.end_headers()
                self.wfile.write(body)

        Handler.timeout = timeout
        self._httpd = ThreadingHTTPServer((host, port), Handler)
        self._httpd.daemon_threads = True
        self.port = self._httpd.server_address[1]
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """The page's address, with the token."""
        return f"http://{self.host}:{self.port}/?token={self.access.token}"

    def content_policy(self) -> str:
        """The page may load its own files, pictures of its own, and the live view; nothing else, framed by no one."""
        camera = f"http://{self.host}:{self.camera.port} http://localhost:{self.camera.port}"
        return (
            f"default-src 'self'; img-src 'self' data: blob: {camera}; connect-src 'self'; "
            "frame-ancestors 'none'; form-action 'none'; base-uri 'none'"
        )

    def files(self) -> dict[str, Any]:
        """What the page may choose from: the maps by name, the models offered, and the first save name."""
        return {"maps": self.studio.map_names(), "models": sorted(self.studio.models), "save_name": self.save_name}

    def answer(self, path: str, body: bytes) -> str:
        """
        One POST request of the page.

        :return: the message to show
        :raises StudioError: naming what is wrong with the request
        """
        if path == "/api/map":
            return self.studio.submit_map(body)
        try:
            fields = json.loads(body or b"{}")
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise StudioError("the request is not JSON") from error
        if not isinstance(fields, dict):
            raise StudioError("the request is not a JSON object")
        if path == "/api/load":
            return self.studio.load_map(_text(fields, "name"))
        if path == "/api/save":
            return self.studio.save_map(_text(fields, "name"))
        if path == "/api/model":
            return self.studio.load_model(_text(fields, "name"), _text(fields, "algo") or None)
        if path == "/api/train":
            return self.studio.train(_whole_number(fields, "steps"))
        raise StudioError(f"no request {path[:60]}")

    def start(self) -> "CarStudioServer":
        """Serve the page, the stream and the studio's worker in background threads."""
        self.camera.start()
        if self.studio.frame is not None:
            self.camera.publish(self.studio.frame)  # what the studio showed before the stream existed
        self.studio.start()
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="car-studio-http", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving, then the studio."""
        self._httpd.shutdown()
        self._httpd.server_close()
        self.camera.stop()
        self.studio.stop()


def _text(fields: dict[str, Any], key: str) -> str:
    value = fields.get(key, "")
    if not isinstance(value, str):
        raise StudioError(f"{key} must be a string")
    return value.strip()


def _whole_number(fields: dict[str, Any], key: str) -> int:
    """A whole number from the page: a JSON integer or a string of digits (an input's value), nothing else."""
    value = fields.get(key)
    if isinstance(value, str) and value.strip().isascii() and value.strip().isdigit():
        return int(value.strip())
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    raise StudioError(f"{key} must be a whole number")


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from error
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{port} is not a port: 0 (any free one) to 65535")
    return port


def _seconds(text: str) -> float:
    try:
        seconds = float(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from error
    if not 0 <= seconds < float("inf"):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number of seconds >= 0")
    return seconds


def main(argv: list[str] | None = None) -> None:
    """Serve the car studio until Ctrl-C."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--map",
        default=None,
        help="map to start from: a .png (new or existing; the page saves to its name), a .yaml/.json, or a "
        "built-in name (default: open)",
    )
    parser.add_argument(
        "--maps",
        type=Path,
        default=None,
        help="the folder the page loads and saves maps in, by name (default: --map's folder, else the current one)",
    )
    parser.add_argument(
        "--model", type=Path, default=None, help="a trained car (an SB3 model zip of the SonarCar-v0 family)"
    )
    parser.add_argument(
        "--models",
        type=Path,
        default=None,
        help="a folder of trained cars (rl-zoo3's log folder) the page may choose from",
    )
    parser.add_argument("--algo", default=None, help="its rl-zoo3 algorithm name, when not in rl-zoo3's log layout")
    parser.add_argument(
        "--save-model", type=Path, default=None, help="folder to write the model to after each training"
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default: this machine only)")
    parser.add_argument("--port", type=_port, default=8050)
    parser.add_argument(
        "--camera-port", type=_port, default=0, help="the live view's MJPEG port (default: any free one)"
    )
    parser.add_argument("--step-seconds", type=_seconds, default=0.05, help="pause between the car's steps")
    args = parser.parse_args(argv)
    png_map = args.map is not None and args.map.lower().endswith(".png")
    new_file = png_map and not Path(args.map).exists()
    source = "open" if args.map is None or new_file else args.map
    maps = args.maps if args.maps is not None else Path(args.map).parent if png_map or new_file else Path(".")
    if not maps.is_dir():
        parser.error(f"--maps {maps}: not a folder")
    try:
        models = offered_models([args.model] if args.model else [], [args.models] if args.models else [])
    except ValueError as error:
        parser.error(str(error))
    if not is_loopback(args.host):
        print(
            f"warning: --host {args.host} serves the studio beyond this machine; anyone who can reach it and has "
            "the token in the printed address can load the offered models and write maps in the maps folder",
            file=sys.stderr,
            flush=True,
        )
    try:
        studio = CarStudio(source, step_seconds=args.step_seconds, save_model=args.save_model, maps=maps, models=models)
    except StudioError as error:
        parser.error(f"--map {args.map}: {error}")
    save_name = Path(args.map).name if png_map else "car_map.png"
    try:
        server = CarStudioServer(studio, args.host, args.port, args.camera_port, save_name).start()
    except OSError as error:
        studio.stop()
        if error.errno == errno.EADDRINUSE:
            parser.error(f"port {args.port} or --camera-port {args.camera_port} is in use; choose another")
        parser.error(f"cannot serve on {args.host}:{args.port}: {error.strerror}")
    try:  # everything inside: a Ctrl-C at any moment stops the servers cleanly
        if args.model is not None:
            try:
                print(studio.load_model(str(args.model), args.algo), flush=True)
            except StudioError as error:
                print(f"--model: {error}; the studio runs without it", flush=True)
                studio.report(f"--model: {error}", "error")
        print(f"car studio on {server.url} (live view on port {server.camera.port}); Ctrl-C stops", flush=True)
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()


if __name__ == "__main__":
    main()
