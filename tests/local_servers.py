"""
Throw-away servers for the tests: a PostgreSQL server and a Ray head node, on 127.0.0.1 in a
temporary directory; and a headless Chromium.
"""

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import pytest

# The Ray command pip installed beside this interpreter (the venv need not be on PATH).
RAY = str(Path(sys.executable).with_name("ray"))


def free_port() -> int:
    return free_ports(1)[0]


def free_ports(count: int) -> list[int]:
    """``count`` distinct ports free on 127.0.0.1 (all held open together, so none repeats)."""
    probes = [socket.socket() for _ in range(count)]
    try:
        for probe in probes:
            probe.bind(("127.0.0.1", 0))
        return [probe.getsockname()[1] for probe in probes]
    finally:
        for probe in probes:
            probe.close()


def postgres_binaries() -> tuple[str, str]:
    """``initdb`` and ``pg_ctl``, or skip the test naming what is missing."""
    found = [shutil.which(name) for name in ("initdb", "pg_ctl")]
    if None in found:
        pytest.skip("no PostgreSQL server binaries (initdb, pg_ctl) on PATH")
    return found[0], found[1]  # type: ignore[return-value]


@contextmanager
def headless_chromium(width: int = 1500, height: int = 1000) -> Iterator[Any]:
    """
    Debian's Chromium, headless, driven by its ChromeDriver through Selenium (no browser or driver
    download: both paths are given). Skips the test when they are not installed, unless
    ``SB3_SELFREFLECT_REQUIRE_BROWSER=1`` (CI sets it), which makes that a failure.
    """
    browser, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if browser is None or driver is None:
        if os.environ.get("SB3_SELFREFLECT_REQUIRE_BROWSER") == "1":
            pytest.fail("Chromium and ChromeDriver are required: apt-get install chromium chromium-driver")
        pytest.skip("no chromium and chromedriver on PATH (apt-get install chromium chromium-driver)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = browser
    for argument in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", f"--window-size={width},{height}"):
        options.add_argument(argument)
    session = webdriver.Chrome(service=Service(executable_path=driver), options=options)
    try:
        yield session
    finally:
        session.quit()


@contextmanager
def postgres_server() -> Iterator[str]:
    """
    A PostgreSQL server on 127.0.0.1 with trust authentication and a database ``optuna``, its
    data and socket in a temporary directory directly under /tmp (pytest's are private to root,
    and PostgreSQL refuses to run as root, so as root it runs as the ``postgres`` user).

    :return: the SQLAlchemy URL of the database, for Optuna's ``storage``
    """
    initdb, pg_ctl = postgres_binaries()
    with tempfile.TemporaryDirectory(prefix="pg", dir="/tmp") as name:
        directory = Path(name)
        as_user: list[str] = []
        if os.geteuid() == 0:
            as_user = ["runuser", "-u", "postgres", "--"]
            shutil.chown(directory, "postgres")
        with _postgres(initdb, pg_ctl, directory, as_user) as url:
            yield url


@contextmanager
def _postgres(initdb: str, pg_ctl: str, directory: Path, as_user: list[str]) -> Iterator[str]:
    data, port = directory / "data", free_port()

    def run(*command: str) -> None:
        done = subprocess.run([*as_user, *command], capture_output=True, text=True, timeout=60)
        if done.returncode:
            raise RuntimeError(f"{' '.join(command)} failed: {done.stderr.strip() or done.stdout.strip()}")

    run(initdb, "-A", "trust", "-U", "postgres", "-D", str(data))
    run(
        pg_ctl,
        "-D",
        str(data),
        "-o",
        f"-h 127.0.0.1 -p {port} -k {directory}",
        "-l",
        str(directory / "log"),
        "-w",
        "start",
    )
    try:
        run(
            str(Path(initdb).resolve().with_name("createdb")),
            "-h",
            "127.0.0.1",
            "-p",
            str(port),
            "-U",
            "postgres",
            "optuna",
        )
        yield f"postgresql+psycopg2://postgres@127.0.0.1:{port}/optuna"
    finally:
        run(pg_ctl, "-D", str(data), "-m", "fast", "-w", "stop")


@contextmanager
def ray_head(directory: Path, num_cpus: int = 2) -> Iterator[tuple[str, dict[str, str]]]:
    """
    ``ray start --head`` on 127.0.0.1 with its own temporary directory and a fresh token (Ray
    authenticates clients by token), stopped with its whole process group afterwards.

    :param directory: a short temporary path (Ray's sockets live under it)
    :return: the address to join, and the environment a client needs (the token's file)
    """
    if not Path(RAY).exists():
        pytest.skip("Ray (the cluster extra) is not installed")
    directory.mkdir(parents=True, exist_ok=True)
    token = directory / "token"
    token.write_text(secrets.token_hex(32))
    environment = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token)}
    # Every port Ray would otherwise take from a fixed default is chosen here: a free port drawn for
    # one component can be another's default (CI once drew 52365, the dashboard agent's).
    port, client_port, agent_port, agent_grpc_port = free_ports(4)
    command = [
        RAY, "start", "--head", "--block", "--node-ip-address", "127.0.0.1", "--port", str(port),
        "--ray-client-server-port", str(client_port), "--dashboard-agent-listen-port", str(agent_port),
        "--dashboard-agent-grpc-port", str(agent_grpc_port), "--temp-dir", str(directory), "--num-cpus", str(num_cpus),
        "--include-dashboard", "false", "--disable-usage-stats",
    ]  # fmt: skip
    log = (directory / "ray_start.log").open("w")
    head = subprocess.Popen(command, env=environment, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    address = f"127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while subprocess.run([RAY, "status", "--address", address], env=environment, capture_output=True).returncode:
            if head.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("ray start --head failed:\n" + (directory / "ray_start.log").read_text()[-3000:])
            time.sleep(0.5)
        yield address, environment
    finally:
        # Ctrl-C is how `ray start --block` stops; whatever survives it goes with the process group.
        with suppress(ProcessLookupError):
            os.killpg(head.pid, signal.SIGINT)
        with suppress(subprocess.TimeoutExpired):
            head.wait(10)
        with suppress(ProcessLookupError):
            os.killpg(head.pid, signal.SIGKILL)
        head.wait()
        log.close()
