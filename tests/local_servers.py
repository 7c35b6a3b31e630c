"""
Throw-away servers for the tests: a PostgreSQL server and a Ray head node, on 127.0.0.1 in a
temporary directory; and a headless Chromium.
"""

import ipaddress
import os
import re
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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

# The Ray command pip installed beside this interpreter (the venv need not be on PATH).
RAY = str(Path(sys.executable).with_name("ray"))
# Ray replaces 127.0.0.1 by the machine's network address wherever a node may join from another
# machine (ray._private.services.resolve_ip_for_localhost), so --node-ip-address 127.0.0.1 alone
# leaves its servers on every interface, talking over that address. Its switch for one-machine
# Ray, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0, keeps every process on loopback (servers bound to
# 127.0.0.1) but makes `ray start --address` refuse to join a second node; this runs Ray's own
# CLI with that refusal alone lifted.
RAY_LOOPBACK = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
RAY_JOIN = [
    sys.executable,
    "-c",
    "import types, ray._private.ray_constants as constants, ray.scripts.scripts as cli; "
    "cli.ray_constants = types.SimpleNamespace(**{**vars(constants), 'ENABLE_RAY_CLUSTER': True}); cli.main()",
]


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


def studio_address(studio: subprocess.Popen) -> tuple[list[str], re.Match[str]]:
    """
    Read a running ``car-studio`` command's output up to the line with its address.

    :return: the lines read, and the match of that address (group 1 the URL, 2 the port, 3 the token)
    """
    lines: list[str] = []
    while not any("car studio on" in line for line in lines):
        line = studio.stdout.readline()  # type: ignore[union-attr]
        assert line, f"the command ended: {''.join(lines)}"
        lines.append(line)
    printed = re.search(r"car studio on (http://127\.0\.0\.1:(\d+)/\?token=([\w-]+)) ", lines[-1])
    assert printed is not None, lines[-1]
    return lines, printed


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


@dataclass
class PostgresServer:
    """A throw-away PostgreSQL server (:func:`postgres_server`)."""

    url: str  # the SQLAlchemy URL of its database ``optuna``, for Optuna's ``storage``
    pg_ctl: str
    data: Path
    log: Path
    options: str  # the server's own flags: address, port, socket directory
    as_user: list[str]

    def restart(self) -> None:
        """Stop the server (fast: cutting its clients off) and start it again on the same port."""
        self.stop()
        self.start()

    def stop(self) -> None:
        """Stop the server (fast: cutting its clients off); :meth:`start` brings it back."""
        _run(self.as_user, self.pg_ctl, "-D", str(self.data), "-m", "fast", "-w", "stop")

    def start(self) -> None:
        # -l keeps the server off this process's pipes, which pg_ctl would otherwise wait on.
        _run(self.as_user, self.pg_ctl, "-D", str(self.data), "-o", self.options, "-l", str(self.log), "-w", "start")

    def running(self) -> bool:
        status = subprocess.run([*self.as_user, self.pg_ctl, "-D", str(self.data), "status"], capture_output=True)
        return status.returncode == 0


def _run(as_user: list[str], *command: str) -> None:
    done = subprocess.run([*as_user, *command], capture_output=True, text=True, timeout=60)
    if done.returncode:
        raise RuntimeError(f"{' '.join(command)} failed: {done.stderr.strip() or done.stdout.strip()}")


@contextmanager
def postgres_server() -> Iterator[PostgresServer]:
    """
    A PostgreSQL server on 127.0.0.1 with trust authentication and a database ``optuna``, its
    data and socket in a temporary directory directly under /tmp (pytest's are private to root,
    and PostgreSQL refuses to run as root, so as root it runs as the ``postgres`` user).
    """
    initdb, pg_ctl = postgres_binaries()
    with tempfile.TemporaryDirectory(prefix="pg", dir="/tmp") as name:
        directory = Path(name)
        as_user: list[str] = []
        if os.geteuid() == 0:
            as_user = ["runuser", "-u", "postgres", "--"]
            shutil.chown(directory, "postgres")
        data, port = directory / "data", free_port()
        _run(as_user, initdb, "-A", "trust", "-U", "postgres", "-D", str(data))
        server = PostgresServer(
            f"postgresql+psycopg2://postgres@127.0.0.1:{port}/optuna",
            pg_ctl,
            data,
            directory / "log",
            f"-h 127.0.0.1 -p {port} -k {directory}",
            as_user,
        )
        server.start()
        try:
            createdb = str(Path(initdb).resolve().with_name("createdb"))
            _run(as_user, createdb, "-h", "127.0.0.1", "-p", str(port), "-U", "postgres", "optuna")
            yield server
        finally:
            if server.running():
                server.stop()


def _live_processes() -> Iterator[tuple[int, int, int]]:
    """(pid, parent pid, session id) of every live process, from /proc."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with suppress(OSError):
            # The fields after the command name (which may hold spaces) start with the state.
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if fields[0] != "Z":
                yield int(stat.parent.name), int(fields[1]), int(fields[3])


def descendants(pid: int) -> list[int]:
    """``pid`` and every live process below it."""
    children: dict[int, list[int]] = {}
    for child, parent, _ in _live_processes():
        children.setdefault(parent, []).append(child)
    found, stack = [], [pid]
    while stack:
        found.append(stack.pop())
        stack.extend(children.get(found[-1], []))
    return found


def tcp_addresses(pids: list[int]) -> list[tuple[str, str]]:
    """(local, remote) IP addresses of every TCP socket the processes ``pids`` hold (listening ones: remote any)."""
    inodes = set()
    for pid in pids:
        with suppress(OSError):
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                with suppress(OSError):
                    target = os.readlink(fd)
                    if target.startswith("socket:["):
                        inodes.add(target[8:-1])
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[9] in inodes:
                found.append((_ip(fields[1]), _ip(fields[2])))
    return found


def _ip(hex_address: str) -> str:
    raw = bytes.fromhex(hex_address.split(":")[0])
    # /proc/net/tcp* write the address as 32-bit words in host (little-endian) order.
    words = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
    return str(ipaddress.ip_address(words))


def off_loopback(sockets: list[tuple[str, str]]) -> list[tuple[str, str]]:
    """
    The sockets of ``sockets`` (:func:`tcp_addresses`) not on loopback: a local address other than
    127.0.0.0/8 or ::1 (a server on every interface included), or a peer elsewhere.
    """

    def ip(address: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
        parsed = ipaddress.ip_address(address)
        mapped = parsed.ipv4_mapped if isinstance(parsed, ipaddress.IPv6Address) else None
        return mapped or parsed

    return [
        (local, remote)
        for local, remote in sockets
        if not ip(local).is_loopback or not (ip(remote).is_loopback or ip(remote).is_unspecified)
    ]


@dataclass
class RayNode:
    """A Ray node started with ``ray start --block`` in its own session (:func:`ray_head`, :func:`ray_worker_node`)."""

    process: subprocess.Popen
    log: Path

    def pids(self) -> list[int]:
        """
        The node's processes: ``ray start`` and all it started (raylet, agents, workers), which
        keep its session when their parent dies.
        """
        return [pid for pid, _, session in _live_processes() if session == self.process.pid]

    def kill(self) -> list[int]:
        """SIGKILL every process of the node, as a machine that goes away; return their PIDs."""
        pids = self.pids()
        for pid in pids:
            with suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        self.process.wait()
        return pids


@contextmanager
def _ray_node(command: list[str], directory: Path, environment: dict[str, str]) -> Iterator[RayNode]:
    """Run ``ray start ... --block`` until the block ends, then stop it with its whole session."""
    log = directory / "ray_start.log"
    with log.open("w") as output:
        process = subprocess.Popen(
            command, env=environment, stdout=output, stderr=subprocess.STDOUT, start_new_session=True
        )
        node = RayNode(process, log)
        try:
            yield node
        finally:
            # Ctrl-C is how `ray start --block` stops; whatever survives it goes with the process group.
            with suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGINT)
            with suppress(subprocess.TimeoutExpired):
                process.wait(10)
            for pid in node.pids():
                with suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            process.wait()


def _node_ports() -> list[str]:
    # Every port Ray would otherwise take from a fixed default is chosen here: a free port drawn for
    # one component can be another's default (CI once drew 52365, the dashboard agent's), and two
    # nodes on one machine would both take it.
    agent_port, agent_grpc_port, runtime_env_port, metrics_port = free_ports(4)
    return [
        "--dashboard-agent-listen-port", str(agent_port), "--dashboard-agent-grpc-port", str(agent_grpc_port),
        "--runtime-env-agent-port", str(runtime_env_port), "--metrics-export-port", str(metrics_port),
    ]  # fmt: skip


@contextmanager
def ray_head(directory: Path, num_cpus: int = 2) -> Iterator[tuple[str, dict[str, str], RayNode]]:
    """
    ``ray start --head`` on 127.0.0.1 with its own temporary directory and a fresh token (Ray
    authenticates clients by token), stopped with its whole process group afterwards.

    :param directory: a short temporary path (Ray's sockets live under it)
    :return: the address to join, the environment a client needs (the token's file, loopback), the node
    """
    if not Path(RAY).exists():
        pytest.skip("Ray (the cluster extra) is not installed")
    directory.mkdir(parents=True, exist_ok=True)
    token = directory / "token"
    token.write_text(secrets.token_hex(32))
    environment = {**os.environ, **RAY_LOOPBACK, "RAY_AUTH_TOKEN_PATH": str(token)}
    port, client_port = free_ports(2)
    command = [
        RAY, "start", "--head", "--block", "--node-ip-address", "127.0.0.1", "--port", str(port),
        "--ray-client-server-port", str(client_port), *_node_ports(), "--temp-dir", str(directory),
        "--num-cpus", str(num_cpus), "--include-dashboard", "false", "--disable-usage-stats",
    ]  # fmt: skip
    address = f"127.0.0.1:{port}"
    with _ray_node(command, directory, environment) as head:
        deadline = time.monotonic() + 60
        while subprocess.run([RAY, "status", "--address", address], env=environment, capture_output=True).returncode:
            if head.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("ray start --head failed:\n" + head.log.read_text()[-3000:])
            time.sleep(0.5)
        yield address, environment, head


@contextmanager
def ray_worker_node(directory: Path, address: str, environment: dict[str, str], num_cpus: int) -> Iterator[RayNode]:
    """
    A second node joining the head at ``address`` (``ray start --address``), as another machine
    would, on 127.0.0.1 with its own CPUs, ports and temporary directory.
    """
    directory.mkdir(parents=True, exist_ok=True)
    command = [
        *RAY_JOIN, "start", "--address", address, "--block", "--node-ip-address", "127.0.0.1", *_node_ports(),
        "--num-cpus", str(num_cpus), "--disable-usage-stats",
    ]  # fmt: skip
    with _ray_node(command, directory, environment) as node:
        deadline = time.monotonic() + 60
        while not _alive_nodes(address, environment) >= 2:
            if node.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("ray start --address failed:\n" + node.log.read_text()[-3000:])
            time.sleep(0.5)
        yield node


def _alive_nodes(address: str, environment: dict[str, str]) -> int:
    status = subprocess.run([RAY, "status", "--address", address], env=environment, capture_output=True, text=True)
    section = status.stdout.split("Active:", 1)[-1].split("Pending:", 1)[0]
    return section.count("node_")
