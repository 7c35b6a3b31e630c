"""
The car studio tried as an attacker would: another web page, a rebound DNS name, a request that
names files, a picture or a client built to exhaust the machine, two clients at once, a planted link.
Each request goes over loopback to a running studio; a marker file shows that no command ran.
"""

import http.client
import json
import os
import socket
import stat
import struct
import subprocess
import sys
import threading
import time
import zlib
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from stable_baselines3 import A2C

from sb3_selfreflect.common.checkpoints import save_atomically, write_atomically
from sb3_selfreflect.envs.car.car_maps import MAX_MAP_PARTS, builtin_map, encode_png
from sb3_selfreflect.envs.car.sonar_car import SonarCarEnv
from sb3_selfreflect.studio.car_studio import CarStudio, offered_models
from sb3_selfreflect.studio.server import CarStudioServer
from tests.local_servers import free_port

EVIL = "http://evil.example"


@pytest.fixture
def folders(tmp_path: Path) -> dict[str, Path]:
    """A maps folder, a models folder holding a model whose config.yml runs a command, and a marker path."""
    maps, models = tmp_path / "maps", tmp_path / "models"
    maps.mkdir()
    marker = tmp_path / "marker"
    run = models / "a2c" / "SonarCar-v0_1"
    (run / "SonarCar-v0").mkdir(parents=True)
    A2C("MlpPolicy", SonarCarEnv(), device="cpu").save(run / "SonarCar-v0.zip")
    (run / "SonarCar-v0" / "config.yml").write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")
    return dict(maps=maps, models=models, marker=marker, outside=tmp_path)


@pytest.fixture
def studio(folders: dict[str, Path]) -> Iterator[CarStudioServer]:
    models = offered_models(folders=[folders["models"]])
    server = CarStudioServer(
        CarStudio("open", maps=folders["maps"], models=models, step_seconds=0.01), port=0, timeout=1.0
    ).start()
    try:
        yield server
    finally:
        server.stop()


def send(
    server: CarStudioServer,
    method: str,
    path: str,
    body: bytes | None = None,
    *,
    token: bool = True,
    host: str | None = None,
    port: int | None = None,
    headers: dict[str, str] | None = None,
) -> tuple[int, dict[str, Any]]:
    """One request over loopback, as the page sends it unless told otherwise; :return: status and JSON answer."""
    port = server.port if port is None else port
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    sent = {"Host": host or f"127.0.0.1:{port}"}
    if token:
        sent["X-Studio-Token"] = server.access.token
    if body is not None and method == "POST":
        sent["Content-Type"] = "image/png" if path == "/api/map" else "application/json"
    sent.update(headers or {})
    try:
        connection.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
        for key, value in sent.items():
            connection.putheader(key, value)
        if body is not None and "Content-Length" not in sent:
            connection.putheader("Content-Length", str(len(body)))
        connection.endheaders(body)
        response = connection.getresponse()
        data = response.read()
        try:
            answer = json.loads(data) if data else {}
        except json.JSONDecodeError:
            answer = {"raw": data}
        return response.status, answer
    finally:
        connection.close()


def post(server: CarStudioServer, path: str, fields: dict[str, Any], **kwargs: Any) -> tuple[int, dict[str, Any]]:
    return send(server, "POST", path, json.dumps(fields).encode(), **kwargs)


# --- other sites, other names, no token -----------------------------------------------------------


def test_a_cross_site_request_loads_no_model_and_runs_no_command(
    studio: CarStudioServer, folders: dict[str, Path]
) -> None:
    name = "a2c/SonarCar-v0_1/SonarCar-v0.zip"
    assert studio.studio.models == {name: folders["models"] / name}
    # A "simple" request any page can send without a preflight: text/plain, its own Origin.
    for headers in ({"Origin": EVIL, "Content-Type": "text/plain"}, {"Origin": EVIL}, {"Sec-Fetch-Site": "cross-site"}):
        status, answer = post(studio, "/api/model", {"name": name}, headers=headers)
        assert status == 403 and "another site" in answer["message"]
    assert studio.studio.model is None and not folders["marker"].exists()
    # Even from the page itself, the folder's YAML is read by a safe loader: refused, nothing run.
    status, answer = post(studio, "/api/model", {"name": name})
    assert status == 400 and "only plain YAML is read" in answer["message"]
    assert studio.studio.model is None and not folders["marker"].exists()


def test_a_cross_site_save_writes_no_file(studio: CarStudioServer, folders: dict[str, Path]) -> None:
    target = folders["outside"] / "x.png"
    status, _ = post(studio, "/api/save", {"name": "x.png", "path": str(target)}, headers={"Origin": EVIL})
    assert status == 403
    assert not target.exists() and list(folders["maps"].iterdir()) == []
    status, answer = post(studio, "/api/save", {"name": "x.png"}, headers={"Origin": f"http://127.0.0.1:{studio.port}"})
    assert status == 200 and (folders["maps"] / "x.png").is_file(), answer


@pytest.mark.parametrize("host", ["evil.example", "127.0.0.1.nip.io", "rebound.example:{port}", "127.0.0.1:1"])
def test_a_foreign_host_is_refused_by_the_page_and_the_live_view(studio: CarStudioServer, host: str) -> None:
    # A rebound DNS name reaches 127.0.0.1 with its own name in Host.
    for path, port in (("/api/state", studio.port), ("/", studio.port), ("/stream.mjpg", studio.camera.port)):
        status, _ = send(studio, "GET", f"{path}?token={studio.access.token}", host=host.format(port=port), port=port)
        assert status == 403, (path, host)
    status, _ = post(studio, "/api/load", {"name": "u_trap"}, host=host.format(port=studio.port))
    assert status == 403 and studio.studio.car_map.name != "u_trap"


def test_every_api_request_needs_the_token(studio: CarStudioServer) -> None:
    before = studio.studio.map_png
    for method, path, body in (
        ("GET", "/api/state", None),
        ("GET", "/api/map.png", None),
        ("GET", "/api/files", None),
        ("POST", "/api/map", encode_png(builtin_map("u_trap"))),
        ("POST", "/api/load", b'{"name": "u_trap"}'),
    ):
        status, answer = send(studio, method, path, body, token=False)
        assert status == 403 and "token" in answer["message"], path
        status, _ = send(studio, method, path, body, token=False, headers={"X-Studio-Token": "guess"})
        assert status == 403, path
    assert studio.studio.map_png == before
    status, _ = send(studio, "GET", "/stream.mjpg", port=studio.camera.port, token=False)
    assert status == 403
    status, answer = send(studio, "GET", f"/api/state?token={studio.access.token}", token=False)
    assert status == 200 and answer["camera_port"] == studio.camera.port  # the page's <img> way: in the query
    assert send(studio, "GET", "/", token=False)[0] == 200  # the page itself holds no secret


# --- files the request names ------------------------------------------------------------------------


def test_maps_load_and_save_only_by_name_inside_the_maps_folder(
    studio: CarStudioServer, folders: dict[str, Path]
) -> None:
    outside = folders["outside"] / "secret.png"
    outside.write_bytes(encode_png(builtin_map("corridor")))
    (folders["maps"] / "link.png").symlink_to(outside)
    (folders["maps"] / "dir.png").mkdir()
    (folders["maps"] / "out.png").symlink_to(folders["outside"] / "written.png")
    for name in (str(outside), "../secret.png", "link.png", "dir.png", ".hidden.png", "x/../secret.png"):
        status, _ = post(studio, "/api/load", {"name": name})
        assert status == 400, name
    assert studio.studio.car_map.name == "the map" and not studio.studio.car_map.sand  # still the open map
    for name in ("../escape.png", str(folders["outside"] / "escape.png"), "out.png", "dir.png"):
        status, _ = post(studio, "/api/save", {"name": name})
        assert status == 400, name
    assert not (folders["outside"] / "escape.png").exists() and not (folders["outside"] / "written.png").exists()
    assert (folders["maps"] / "out.png").is_symlink()
    status, files = send(studio, "GET", "/api/files")
    assert status == 200 and "link.png" not in files["maps"] and "u_trap" in files["maps"]


def test_a_fifo_named_as_a_map_is_refused_at_once(studio: CarStudioServer, folders: dict[str, Path]) -> None:
    os.mkfifo(folders["maps"] / "pipe.png")
    started = time.monotonic()
    status, answer = post(studio, "/api/load", {"name": "pipe.png"})
    assert status == 400 and "not a regular file" in answer["message"] and time.monotonic() - started < 5


def test_errors_name_the_problem_not_what_the_file_holds(studio: CarStudioServer, folders: dict[str, Path]) -> None:
    secret = "hunter2-secret"
    cases = {
        "bad.yaml": f"size: [6, 4]\nstart: [1, 1, 0]\ntarget: [5, 1]\n{secret}: [1\n",
        "keys.yaml": f"size: [6, 4]\nstart: [1, 1, 0]\ntarget: [5, 1]\n{secret}: 1\n",
        "value.yaml": f"size: [6, 4]\nstart: [1, {secret}, 0]\ntarget: [5, 1]\n",
        "bad.json": f'{{"size": [6, 4], "{secret}": ',
        "nan.yaml": "size: [6, 4]\nstart: [1, .nan, 0]\ntarget: [5, 1]\n",
        "inf.json": '{"size": [6, 4], "start": [1, 1, 0], "target": [Infinity, 1]}',
    }
    for name, text in cases.items():
        (folders["maps"] / name).write_text(text)
        status, answer = post(studio, "/api/load", {"name": name})
        assert status == 400 and secret not in answer["message"] and name in answer["message"], answer
    assert "not finite" in post(studio, "/api/load", {"name": "nan.yaml"})[1]["message"]
    assert "line 5" in post(studio, "/api/load", {"name": "bad.yaml"})[1]["message"]


# --- work that could exhaust the machine ----------------------------------------------------------------


def png_bomb(width: int = 20000, height: int = 20000) -> bytes:
    """A valid grey PNG of ``width`` × ``height`` zero pixels, compressed to a few hundred KB."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    compressor, row, parts = zlib.compressobj(9), bytes(width + 1), []
    for _ in range(height):
        parts.append(compressor.compress(row))
    parts.append(compressor.flush())
    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", b"".join(parts)) + chunk(b"IEND", b"")


def test_a_png_bomb_is_refused_from_its_header(studio: CarStudioServer) -> None:
    bomb = png_bomb()
    assert len(bomb) < 1_500_000
    started = time.monotonic()
    status, answer = send(studio, "POST", "/api/map", bomb)
    assert status == 400 and "declares 20000 x 20000 pixels" in answer["message"]
    assert time.monotonic() - started < 1.0  # decoding would allocate 1.2 GB and take many seconds


def test_a_map_of_one_pixel_stripes_is_refused_before_any_world_is_built(studio: CarStudioServer) -> None:
    import cv2

    stripes = np.full((300, 400, 3), 255, np.uint8)
    stripes[:, ::2] = 0
    stripes[150, 21], stripes[150, 381] = (0, 255, 0), (0, 0, 255)
    png = cv2.imencode(".png", stripes)[1].tobytes()
    started = time.monotonic()
    status, answer = send(studio, "POST", "/api/map", png)
    assert status == 400 and f"at most {MAX_MAP_PARTS}" in answer["message"] and time.monotonic() - started < 5


@pytest.mark.parametrize(("length", "status"), [("-1", 400), ("abc", 400), (None, 411), (str(64 * 1024 * 1024), 413)])
def test_a_body_length_missing_negative_or_too_large_is_refused_before_reading(
    studio: CarStudioServer, length: str | None, status: int
) -> None:
    headers = {"Content-Length": length} if length is not None else {}
    connection = socket.create_connection(("127.0.0.1", studio.port), timeout=10)
    lines = ["POST /api/map HTTP/1.1", f"Host: 127.0.0.1:{studio.port}", f"X-Studio-Token: {studio.access.token}"]
    lines += ["Content-Type: image/png", *(f"{key}: {value}" for key, value in headers.items())]
    connection.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())  # and never the body it announces
    answer = connection.recv(4096).decode()
    connection.close()
    assert answer.startswith(f"HTTP/1.0 {status}") or answer.startswith(f"HTTP/1.1 {status}"), answer


def test_a_slow_client_is_dropped_and_its_thread_freed(studio: CarStudioServer) -> None:
    idle = threading.active_count()
    clients = [socket.create_connection(("127.0.0.1", studio.port), timeout=10) for _ in range(5)]
    for client in clients:
        client.sendall(b"P")  # one byte, then nothing
    deadline = time.monotonic() + 5
    while threading.active_count() < idle + 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert threading.active_count() >= idle + 5  # a thread a client
    for client in clients:
        assert client.recv(1024) == b""  # the server closed it after its 1 s timeout
        client.close()
    deadline = time.monotonic() + 5
    while threading.active_count() > idle and time.monotonic() < deadline:
        time.sleep(0.05)
    assert threading.active_count() <= idle
    assert send(studio, "GET", "/api/state")[0] == 200


@pytest.mark.parametrize("steps", ["1e309", "Infinity", "NaN", "12.5", "true", '"5 steps"'])
def test_numbers_from_the_page_are_whole_and_finite(studio: CarStudioServer, steps: str) -> None:
    body = b'{"steps": ' + steps.encode() + b"}"
    status, answer = send(studio, "POST", "/api/train", body)
    assert status == 400 and "whole number" in answer["message"], answer


# --- two clients at once ----------------------------------------------------------------------------------


def test_two_clients_at_once_never_get_each_others_answers(studio: CarStudioServer) -> None:
    good = encode_png(builtin_map("open"))
    closed = builtin_map("open")
    closed = type(closed)(closed.size, ((6.0, 0.0, 6.0, 6.0, 0.15),), (), closed.start, closed.target)
    bad = encode_png(closed)
    with ThreadPoolExecutor(2) as pool:
        for _ in range(200):
            first, second = (
                pool.submit(send, studio, "POST", "/api/map", good),
                pool.submit(send, studio, "POST", "/api/map", bad),
            )
            (good_status, good_answer), (bad_status, bad_answer) = first.result(), second.result()
            assert good_status == 200 and "map accepted" in good_answer["message"], good_answer
            assert bad_status == 400 and "cannot be reached" in bad_answer["message"], bad_answer


# --- the command line ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("arguments", "problem"),
    [
        (["--step-seconds", "-1"], "--step-seconds: .*>= 0"),
        (["--step-seconds", "nan"], "--step-seconds: .*>= 0"),
        (["--port", "70000"], "--port: 70000 is not a port"),
        (["--maps", "/nonexistent/folder"], "--maps .*not a folder"),
        (["--port", "{busy}"], "port {busy} .* is in use"),
    ],
)
def test_command_line_mistakes_are_named_not_tracebacks(arguments: list[str], problem: str) -> None:
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = str(busy.getsockname()[1])
    try:
        command = [sys.executable, "-m", "sb3_selfreflect", "car-studio", "--camera-port", str(free_port())]
        command += [a.format(busy=port) for a in arguments]
        done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    finally:
        busy.close()
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    import re

    assert re.search(problem.format(busy=port), done.stderr), done.stderr


def test_a_host_beyond_this_machine_is_warned_of_and_keeps_the_token() -> None:
    port = free_port()
    command = [sys.executable, "-m", "sb3_selfreflect", "car-studio", "--host", "0.0.0.0", "--port", str(port)]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        warning = process.stderr.readline()  # type: ignore[union-attr]
        assert "warning: --host 0.0.0.0" in warning and "token" in warning
        printed = process.stdout.readline()  # type: ignore[union-attr]
        assert f"http://0.0.0.0:{port}/?token=" in printed
        connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        connection.request("GET", "/api/state")
        assert connection.getresponse().status == 403
    finally:
        process.kill()
        process.wait()


# --- writing files atomically -------------------------------------------------------------------------------


def test_a_link_planted_beside_a_checkpoint_is_not_followed(tmp_path: Path) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    checkpoints = tmp_path / "checkpoints"
    checkpoints.mkdir()
    for name in ("model.zip", "map.png"):
        # The old temporary names, and a few guesses at any other.
        for planted in (f".{name}.tmp", f".{name}.tmp.zip", f"{name}.tmp"):
            (checkpoints / planted).symlink_to(victim)
    model = A2C("MlpPolicy", "CartPole-v1", device="cpu")
    target = checkpoints / "model.zip"
    target.write_bytes(b"old")
    os.chmod(target, 0o640)
    save_atomically(model, target)
    write_atomically(checkpoints / "map.png", b"new map")
    assert victim.read_text() == "keep me"
    assert not target.is_symlink() and stat.S_IMODE(target.stat().st_mode) == 0o640
    assert A2C.load(target).observation_space == model.observation_space
    assert (checkpoints / "map.png").read_bytes() == b"new map" and not (checkpoints / "map.png").is_symlink()
    leftovers = {p.name for p in checkpoints.iterdir()} - {"model.zip", "map.png"}
    assert all((checkpoints / name).is_symlink() for name in leftovers)  # only what was planted


@pytest.mark.parametrize(
    "normalize", ["true", "\"{'norm_obs': True, 'norm_reward': False}\"", '"dict(norm_obs=True, norm_reward=False)"']
)
def test_saved_configurations_read_as_rl_zoo_reads_them_without_evaluating(tmp_path: Path, normalize: str) -> None:
    from rl_zoo3.utils import get_saved_hyperparams

    from sb3_selfreflect.studio.car_models import saved_hyperparams

    (tmp_path / "config.yml").write_text(f"frame_stack: 4\nnormalize: {normalize}\n")
    expected = get_saved_hyperparams(str(tmp_path), norm_reward=True, test_mode=False)  # rl-zoo3 runs the strings
    assert saved_hyperparams(tmp_path) == expected


def test_a_normalize_string_that_is_code_is_refused_not_run(tmp_path: Path) -> None:
    from sb3_selfreflect.studio.car_models import saved_hyperparams

    marker = tmp_path / "marker"
    (tmp_path / "config.yml").write_text(f"normalize: \"__import__('os').system('touch {marker}')\"\n")
    with pytest.raises(ValueError, match="normalize is neither a literal dict"):
        saved_hyperparams(tmp_path)
    assert not marker.exists()
