"""
``sb3-selfreflect car-studio``: draw the car's world in a browser and watch a trained car drive it.

    sb3-selfreflect car-studio                                   # draw and save maps
    sb3-selfreflect car-studio --map my_map.png --model logs/a2c/SonarCar-v0_1/SonarCar-v0.zip

One page on http://127.0.0.1:8050/: a canvas of the arena (walls, sand, start and target drawn
with the mouse, saved as the PNG ``SonarCar-v0(map=FILE)`` reads), the car's top-down view live
as an MJPEG stream, its sonars, and a button that trains it more on the drawn map.
"""

import argparse
import json
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any

from envs.mjpeg_server import MJPEGServer
from sb3_selfreflect.studio.car_studio import CarStudio, StudioError

STATIC = {
    "/": ("index.html", "text/html"),
    "/studio.js": ("studio.js", "text/javascript"),
    "/studio.css": ("studio.css", "text/css"),
}
MAX_BODY = 8 * 1024 * 1024


class CarStudioServer:
    """
    The page, its JSON requests, and the MJPEG stream of the live view.

    :param studio: the state behind the page (its ``publish`` is set to the stream's)
    :param host: address to bind (127.0.0.1: this machine only)
    :param port: the page's TCP port (0: any free one, see :attr:`port`)
    :param camera_port: the live view's port (0: any free one)
    :param save_path: the file the page offers to save to first
    """

    def __init__(
        self,
        studio: CarStudio,
        host: str = "127.0.0.1",
        port: int = 8050,
        camera_port: int = 0,
        save_path: str = "car_map.png",
    ) -> None:
        self.studio, self.host, self.save_path = studio, host, save_path
        self.camera = MJPEGServer(host, camera_port)
        studio.publish = self.camera.publish
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, format: str, *args: object) -> None:
                return  # quiet

            def do_GET(self) -> None:
                path = self.path.split("?", 1)[0]
                if path in STATIC:
                    name, content_type = STATIC[path]
                    self._send(
                        HTTPStatus.OK, (resources.files(__package__) / "static" / name).read_bytes(), content_type
                    )
                elif path == "/api/state":
                    self._json(
                        HTTPStatus.OK,
                        {**server.studio.state(), "camera_port": server.camera.port, "save_path": server.save_path},
                    )
                elif path == "/api/map.png":
                    self._send(HTTPStatus.OK, server.studio.map_png, "image/png")
                else:
                    self._json(HTTPStatus.NOT_FOUND, {"ok": False, "message": f"no page {path}"})

            def do_POST(self) -> None:
                try:
                    length = int(self.headers.get("Content-Length") or 0)
                    if length > MAX_BODY:
                        raise StudioError(f"request of {length} bytes; at most {MAX_BODY}")
                    body = self.rfile.read(length)
                    message = server.answer(self.path, body)
                except StudioError as error:
                    self._json(HTTPStatus.BAD_REQUEST, {"ok": False, "message": str(error)})
                except Exception as error:  # never let one request take the server down
                    self._json(
                        HTTPStatus.INTERNAL_SERVER_ERROR, {"ok": False, "message": f"{type(error).__name__}: {error}"}
                    )
                else:
                    self._json(HTTPStatus.OK, {"ok": True, "message": message})

            def _json(self, status: HTTPStatus, data: dict[str, Any]) -> None:
                self._send(status, json.dumps(data).encode(), "application/json")

            def _send(self, status: HTTPStatus, body: bytes, content_type: str) -> None:
                self.send_response(status)
                self.send_header("Content-Type", content_type)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

        self._httpd = ThreadingHTTPServer((host, port), Handler)
        self._httpd.daemon_threads = True
        self.port = self._httpd.server_address[1]
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """The page's address."""
        return f"http://{self.host}:{self.port}/"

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
        except json.JSONDecodeError as error:
            raise StudioError(f"the request is not JSON: {error}") from error
        if not isinstance(fields, dict):
            raise StudioError("the request is not a JSON object")
        if path == "/api/load":
            return self.studio.load_map(str(fields.get("source", "")).strip())
        if path == "/api/save":
            return self.studio.save_map(str(fields.get("path", "")).strip())
        if path == "/api/model":
            algo = str(fields.get("algo") or "").strip() or None
            return self.studio.load_model(str(fields.get("path", "")).strip(), algo)
        if path == "/api/train":
            try:
                steps = int(fields.get("steps", 0))
            except (TypeError, ValueError) as error:
                raise StudioError(f"steps={fields.get('steps')!r} is not a whole number") from error
            return self.studio.train(steps)
        raise StudioError(f"no request {path}")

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


def main(argv: list[str] | None = None) -> None:
    """Serve the car studio until Ctrl-C."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--map",
        default=None,
        help="map to start from and save to: a .png (new or existing), a .yaml/.json, or a built-in name "
        "(default: open)",
    )
    parser.add_argument("--model", default=None, help="a trained car (any SB3 model zip of the SonarCar-v0 family)")
    parser.add_argument("--algo", default=None, help="its rl-zoo3 algorithm name, when not in rl-zoo3's log layout")
    parser.add_argument(
        "--save-model", type=Path, default=None, help="folder to write the model to after each training"
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default: this machine only)")
    parser.add_argument("--port", type=int, default=8050)
    parser.add_argument("--camera-port", type=int, default=0, help="the live view's MJPEG port (default: any free one)")
    parser.add_argument("--step-seconds", type=float, default=0.05, help="pause between the car's steps")
    args = parser.parse_args(argv)
    new_file = args.map is not None and args.map.lower().endswith(".png") and not Path(args.map).exists()
    source = "open" if args.map is None or new_file else args.map
    save_path = args.map if args.map is not None and args.map.lower().endswith(".png") else "car_map.png"
    try:
        studio = CarStudio(source, step_seconds=args.step_seconds, save_model=args.save_model)
    except StudioError as error:
        raise ValueError(f"--map {args.map}: {error}") from error
    server = CarStudioServer(studio, args.host, args.port, args.camera_port, save_path).start()
    try:  # everything inside: a Ctrl-C at any moment stops the servers cleanly
        if args.model is not None:
            try:
                print(studio.load_model(args.model, args.algo), flush=True)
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
