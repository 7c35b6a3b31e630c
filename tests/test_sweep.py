"""The sweep runner: results on disk, failures reported, resume after a kill; process pool, local Ray, Ray cluster."""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import local_servers
import pytest

from sb3_selfreflect.experiments.sweep import Job, positive_int, resolve_backend, result_path, run_sweep

# Run as a script, so that Ray sends its job function by value and the test can kill it mid-sweep.
SCRIPT = textwrap.dedent(
    """
    import argparse, json, os, signal, time
    from pathlib import Path
    from sb3_selfreflect.experiments.sweep import Job, add_sweep_arguments, run_sweep

    def tiny(index, sleep, marks, fail, die):
        with open(Path(marks) / f"{index}.runs", "a") as file:
            file.write(f"{os.getpid()}:{os.getsid(0)}\\n")  # the Ray node's session, in the tests
        time.sleep(sleep)
        if index == die:
            os.kill(os.getpid(), signal.SIGKILL)
        if index == fail:
            raise ValueError(f"job {index} was told to fail")
        return {"index": index, "square": index * index, "pid": os.getpid()}

    parser = argparse.ArgumentParser()
    parser.add_argument("out")
    parser.add_argument("--jobs", type=int, default=5)
    parser.add_argument("--sleep", type=float, default=0.0)
    parser.add_argument("--fail", type=int, default=-1)
    parser.add_argument("--die", type=int, default=-1)
    add_sweep_arguments(parser)
    args = parser.parse_args()
    marks = Path(args.out) / "marks"
    marks.mkdir(parents=True, exist_ok=True)
    kwargs = dict(sleep=args.sleep, marks=str(marks), fail=args.fail, die=args.die)
    jobs = [Job(f"tiny/{i}", dict(index=i, **kwargs)) for i in range(args.jobs)]
    sweep = run_sweep(tiny, jobs, Path(args.out) / "results", args.workers, args.backend, args.address)
    print(json.dumps(dict(results=sweep.results, failures=sweep.failures, ran=sweep.ran, driver=os.getpid())))
    """
)


def sweep_command(tmp_path: Path, *args: str) -> list[str]:
    script = tmp_path / "sweep_script.py"
    script.write_text(SCRIPT)
    return [sys.executable, str(script), str(tmp_path / "sweep"), *args]


def run_script(tmp_path: Path, *args: str, env: dict[str, str] | None = None) -> dict:
    done = subprocess.run(sweep_command(tmp_path, *args), capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def executions(tmp_path: Path) -> dict[int, int]:
    return {int(p.stem): len(p.read_text().split()) for p in (tmp_path / "sweep/marks").glob("*.runs")}


def finished(tmp_path: Path) -> set[str]:
    return {f"tiny/{p.stem}" for p in (tmp_path / "sweep/results/tiny").glob("*.json")}


def kill_then_resume(tmp_path: Path, args: list[str], env: dict[str, str] | None = None) -> None:
    """Kill the sweep (its whole process group) once two jobs are done; the re-run runs only the rest."""
    command = sweep_command(tmp_path, "--jobs", "6", "--sleep", "1.5", *args)
    running = subprocess.Popen(
        command, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    deadline = time.monotonic() + 120
    while len(finished(tmp_path)) < 2:
        assert running.poll() is None, running.stderr.read().decode()[-3000:]  # type: ignore[union-attr]
        assert time.monotonic() < deadline, "no job finished within 120 s"
        time.sleep(0.05)
    os.killpg(running.pid, signal.SIGKILL)
    running.wait()
    before = finished(tmp_path)
    assert 2 <= len(before) < 6
    counts = executions(tmp_path)
    record = run_script(tmp_path, "--jobs", "6", "--sleep", "0.1", *args, env=env)
    # A task the cluster had not yet dropped may still write its result after the kill: the re-run
    # then skips it too. What must hold: nothing finished before the kill runs again, the rest does.
    assert set(record["ran"]).isdisjoint(before) and len(record["ran"]) <= 6 - len(before)
    assert sorted(record["results"]) == [f"tiny/{i}" for i in range(6)]
    after = executions(tmp_path)
    for key in before:
        index = int(key.split("/")[1])
        assert after[index] == counts[index], f"{key} was finished before the kill and ran again"


def check_outcome(record: dict, tmp_path: Path) -> None:
    """Five jobs, job 3 told to fail: four results on disk and in the record, one traceback."""
    assert sorted(record["results"]) == ["tiny/0", "tiny/1", "tiny/2", "tiny/4"]
    for key, result in record["results"].items():
        index = int(key.split("/")[1])
        assert result["square"] == index * index
        assert json.loads(result_path(tmp_path / "sweep/results", key).read_text()) == result
        assert result["pid"] != record["driver"]
    assert list(record["failures"]) == ["tiny/3"]
    assert "ValueError: job 3 was told to fail" in record["failures"]["tiny/3"]
    assert "ValueError: job 3" in (tmp_path / "sweep/results/tiny/3.failed.txt").read_text()


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["process", "ray"])
def test_sweep_writes_each_result_and_reports_a_failure_without_stopping(tmp_path, backend: str) -> None:
    record = run_script(tmp_path, "--fail", "3", "--backend", backend)
    check_outcome(record, tmp_path)
    # A re-run runs only the failed job (now told to succeed) and keeps the rest.
    again = run_script(tmp_path, "--backend", backend)
    assert again["ran"] == ["tiny/3"] and again["failures"] == {}
    assert executions(tmp_path) == {0: 1, 1: 1, 2: 1, 3: 2, 4: 1}
    assert not (tmp_path / "sweep/results/tiny/3.failed.txt").exists()


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["process", "ray"])
def test_a_killed_sweep_resumes_with_only_the_missing_jobs(tmp_path, backend: str) -> None:
    kill_then_resume(tmp_path, ["--backend", backend])


@pytest.mark.slow
def test_a_job_whose_ray_worker_dies_is_reported_and_the_others_finish(tmp_path) -> None:
    record = run_script(tmp_path, "--die", "2", "--backend", "ray")
    assert sorted(record["results"]) == ["tiny/0", "tiny/1", "tiny/3", "tiny/4"]
    assert list(record["failures"]) == ["tiny/2"] and "WorkerCrashedError" in record["failures"]["tiny/2"]
    assert executions(tmp_path)[2] == 3  # Ray retried the lost worker twice
    again = run_script(tmp_path, "--backend", "ray")
    assert again["ran"] == ["tiny/2"] and sorted(again["results"]) == [f"tiny/{i}" for i in range(5)]


@pytest.mark.slow
def test_a_local_ray_listens_and_talks_on_loopback_only(tmp_path) -> None:
    environment = {k: v for k, v in os.environ.items() if k != "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"}
    command = sweep_command(tmp_path, "--jobs", "2", "--sleep", "3", "--backend", "ray")
    sweep = subprocess.Popen(command, env=environment, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while len(list((tmp_path / "sweep/marks").glob("*.runs"))) < 2:
        assert sweep.poll() is None, sweep.stderr.read()[-3000:]  # type: ignore[union-attr]
        assert time.monotonic() < deadline, "the jobs did not start within 120 s"
        time.sleep(0.05)
    # The driver, Ray's servers it started (GCS, raylet, agents) and the workers running the jobs.
    sockets = local_servers.tcp_addresses(local_servers.descendants(sweep.pid))
    _, err = sweep.communicate(timeout=300)
    assert sweep.returncode == 0, err[-3000:]
    assert len(sockets) > 10 and local_servers.off_loopback(sockets) == [], sockets


@pytest.mark.slow
def test_a_ray_cluster_joined_by_address_runs_the_sweep_and_resumes_it() -> None:
    # Ray's socket paths must stay short: a directory directly under /tmp, not pytest's deep tmp_path.
    with tempfile.TemporaryDirectory(prefix="ray", dir="/tmp") as directory:
        root = Path(directory)
        with local_servers.ray_head(root / "head") as (address, env, _):
            first = root / "first"
            first.mkdir()
            record = run_script(first, "--fail", "3", "--address", address, env=env)
            check_outcome(record, first)
            second = root / "second"
            second.mkdir()
            kill_then_resume(second, ["--address", address], env=env)


def sessions(tmp_path: Path) -> dict[int, int]:
    """The session (the Ray node, in the tests) each job of the sweep under ``tmp_path`` last ran in."""
    marks = {int(p.stem): p.read_text().split() for p in (tmp_path / "sweep/marks").glob("*.runs")}
    return {index: int(runs[-1].split(":")[1]) for index, runs in marks.items() if runs}


def without_pids(results: dict) -> dict:
    return {key: {k: v for k, v in result.items() if k != "pid"} for key, result in results.items()}


@pytest.mark.slow
def test_a_sweep_on_two_ray_nodes_survives_losing_one() -> None:
    """
    A head (1 CPU) and a second node joined by address (2 CPUs), as on two machines. The second
    node's processes are killed mid-sweep: its jobs run again on the head, each job's result is
    written once and the results are an undisturbed run's. Then, the node back, the driver is
    killed and the sweep resumed: nothing finished runs twice.
    """
    with tempfile.TemporaryDirectory(prefix="ray", dir="/tmp") as directory:
        root = Path(directory)
        with local_servers.ray_head(root / "head", num_cpus=1) as (address, env, head):
            with local_servers.ray_worker_node(root / "node", address, env, num_cpus=2) as node:
                calm = root / "calm"
                calm.mkdir()
                undisturbed = run_script(calm, "--jobs", "6", "--address", address, env=env)
                assert sorted(undisturbed["results"]) == [f"tiny/{i}" for i in range(6)]
                assert node.process.pid in sessions(calm).values(), "no job ran on the second node"
                # Both nodes listen and talk on loopback only.
                sockets = local_servers.tcp_addresses(head.pids() + node.pids())
                assert len(sockets) > 10 and local_servers.off_loopback(sockets) == []

                lost = root / "lost"
                lost.mkdir()
                command = sweep_command(lost, "--jobs", "6", "--sleep", "4", "--address", address)
                sweep = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                deadline = time.monotonic() + 120
                # Wait for a job running on the second node, then take the node away.
                while node.process.pid not in sessions(lost).values():
                    assert sweep.poll() is None, sweep.stderr.read()[-3000:]  # type: ignore[union-attr]
                    assert time.monotonic() < deadline, "no job reached the second node within 120 s"
                    time.sleep(0.05)
                finished_before = {int(key.split("/")[1]) for key in finished(lost)}
                node.kill()
                out, err = sweep.communicate(timeout=300)
                assert sweep.returncode == 0, err[-3000:]
            record = json.loads(out.strip().splitlines()[-1])
            assert record["failures"] == {}
            assert without_pids(record["results"]) == without_pids(undisturbed["results"])
            runs = {int(p.stem): p.read_text().split() for p in (lost / "sweep/marks").glob("*.runs")}
            on_node = {i for i, marks in runs.items() if any(m.endswith(f":{node.process.pid}") for m in marks)}
            cut_short = on_node - finished_before
            assert cut_short, "the killed node was running no job"
            for index, marks in runs.items():
                # A job the node was running ran again on the head; every other job ran once.
                assert len(marks) == (2 if index in cut_short else 1), (index, marks, node.process.pid)
                if index in cut_short:
                    assert marks[1] == f"{record['results'][f'tiny/{index}']['pid']}:{head.process.pid}"
            # The machine comes back; the driver is killed mid-sweep and the sweep resumed.
            with local_servers.ray_worker_node(root / "back", address, env, num_cpus=2):
                again = root / "again"
                again.mkdir()
                kill_then_resume(again, ["--address", address], env=env)


def test_sweep_in_process_and_its_errors(tmp_path) -> None:
    jobs = [Job(f"pow/{i}", dict(base=i, exp=3)) for i in range(3)]
    sweep = run_sweep(pow, jobs, tmp_path, workers=2, backend="process", progress=False)
    assert sweep.results == {"pow/0": 0, "pow/1": 1, "pow/2": 8} and sweep.failures == {}
    assert run_sweep(pow, jobs, tmp_path, backend="process", progress=False).ran == []
    # A lost result is the only job run again; the others are read back from disk.
    result_path(tmp_path, "pow/1").unlink()
    again = run_sweep(pow, jobs, tmp_path, backend="process", progress=False)
    assert again.ran == ["pow/1"] and again.results == sweep.results
    with pytest.raises(ValueError, match="unique; repeated: pow/0"):
        run_sweep(pow, [jobs[0], jobs[0]], tmp_path, progress=False)
    with pytest.raises(ValueError, match=r"relative paths inside the results directory: '\.\./x'"):
        run_sweep(pow, [Job("../x", dict(base=1, exp=1))], tmp_path, progress=False)
    with pytest.raises(ValueError, match="unknown sweep backend 'slurm'"):
        resolve_backend("slurm", None)
    with pytest.raises(ValueError, match="cannot be used with the process backend"):
        resolve_backend("process", "head:6379")


def test_without_ray_the_same_sweep_runs_on_a_process_pool(monkeypatch) -> None:
    from sb3_selfreflect.experiments import sweep

    monkeypatch.setattr(sweep, "ray_available", lambda: False)
    assert resolve_backend("auto", None) == "process"
    with pytest.raises(ValueError, match=r"needs Ray: pip install 'sb3-selfreflect\[cluster\]'"):
        resolve_backend("ray", None)
    monkeypatch.setattr(sweep, "ray_available", lambda: True)
    assert resolve_backend("auto", None) == "ray"


def test_counts_on_the_command_line_must_be_whole_and_positive() -> None:
    assert positive_int("3") == 3
    for text, message in (("0", "0 must be at least 1"), ("-1", "-1 must be at least 1"), ("two", "'two' is not")):
        with pytest.raises(argparse.ArgumentTypeError, match=message):
            positive_int(text)


COUNT_FLAGS = [
    ("bench_protocol.py", "--seeds", "0"), ("bench_general.py", "--workers", "0"), ("bench_car.py", "--u-seeds", "0"),
    ("bench_general.py", "--first-seed", "-1"),
    ("bench_car.py", "--curve-every", "-1"), ("bench_grid_reflection.py", "--eval-episodes", "0"),
    ("bench_home_test.py", "--per-ring", "0"), ("bench_home_test.py", "--reach-poses", "0"),
    ("bench_overhead.py", "--threads", "0"), ("bench_step_backends.py", "--calls", "0"),
    ("diagnose_cooldown.py", "--episodes", "0"), ("diagnose_general.py", "--final-episodes", "-1"),
    ("diagnose_visual_homing.py", "--episodes", "-2"), ("imitate_oracle.py", "--rounds", "0"),
    ("imitate_oracle.py", "--max-steps", "0"),
]  # fmt: skip


@pytest.mark.parametrize(("script", "flag", "value"), COUNT_FLAGS)
def test_each_scripts_counts_refuse_what_is_no_count_naming_the_flag(script: str, flag: str, value: str) -> None:
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, str(root / "scripts" / script), flag, value], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 2 and f"argument {flag}: {value} must be" in done.stderr, done.stderr
