"""The sb3-selfreflect command line (rl-zoo3 underneath), run for real as subprocesses."""

import os
import re
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import gymnasium as gym
import local_servers
import optuna
import pytest
import torch as th
import yaml
from helpers import rewritten
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

from sb3_selfreflect.experiments.zoo import ZOO_CONFIGS

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow
# The console script pip installed beside this interpreter: `make test` runs the venv's python
# without activating the venv, so the script need not be on PATH.
CLI = str(Path(sys.executable).with_name("sb3-selfreflect"))


def cli(*args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([CLI, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False)


def tags(folder: Path) -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for events in folder.rglob("events.out.tfevents*"):
        for event in EventFileLoader(str(events)).Load():
            for value in event.summary.value:
                found.setdefault(value.metadata.plugin_data.plugin_name, set()).add(value.tag)
    return found


def test_the_shipped_entries_are_the_default_config_file() -> None:
    from sb3_selfreflect.experiments.cli import with_shipped_config

    flags = ["--algo", "selfreflect_ac", "--env", "GridHoming-v0"]
    assert with_shipped_config(flags) == [*flags, "--conf-file", str(ZOO_CONFIGS / "selfreflect_ac.yml")]
    assert with_shipped_config([*flags, "--conf-file", "mine.yml"]) == [*flags, "--conf-file", "mine.yml"]
    # rl-zoo3's own entries stay its own: the shipped a2c.yml has no CartPole.
    assert with_shipped_config(["--algo", "a2c", "--env", "CartPole-v1"]) == ["--algo", "a2c", "--env", "CartPole-v1"]
    # --algo names a file of the folder only as a plain name, never a path out of it.
    outside = ["--algo", "../zoo_configs/selfreflect_ac", "--env", "GridHoming-v0"]
    assert with_shipped_config(outside) == outside


def test_train_selfreflect_ac_with_the_shipped_entry_then_enjoy(tmp_path) -> None:
    run = cli(
        "train", "--algo", "selfreflect_ac", "--env", "GridHoming-v0",
        "-n", "3000", "-f", "logs", "-tb", "tb", "--seed", "0", cwd=tmp_path,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    model = tmp_path / "logs/selfreflect_ac/GridHoming-v0_1/GridHoming-v0.zip"
    assert model.exists()
    config = yaml.load((model.parent / "GridHoming-v0/config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert "env_kwargs" not in dict(config)  # the defaults learn from the world's own reward
    found = tags(tmp_path / "tb")
    assert {
        "train/td_error",
        "train/lambda_actor",
        "reflection/reflected",
        "rollout/ep_len_mean",
    } <= found["scalars"]
    assert {"figures/steps_per_episode", "figures/parameters"} <= found["images"]
    assert {"weights/actor_forward", "weights/critic"} <= found["histograms"]
    assert "_hparams_/experiment" in found["hparams"]
    enjoy_flags = ["--algo", "selfreflect_ac", "--env", "GridHoming-v0", "-f", "logs", "--no-render"]
    enjoy = cli("enjoy", *enjoy_flags, "-n", "50", cwd=tmp_path)
    assert enjoy.returncode == 0, enjoy.stderr[-2000:]
    assert "GridHoming-v0.zip" in enjoy.stdout
    # A damaged model: one line that names it, no traceback.
    good = model.with_name("good.zip")
    model.rename(good)
    rewritten(good, model, "policy.pth", b"not a torch state")
    damaged = cli("enjoy", *enjoy_flags, "-n", "5", cwd=tmp_path)
    assert damaged.returncode == 2 and "Traceback" not in damaged.stderr, damaged.stderr[-2000:]
    assert "error: ValueError: cannot load the model" in damaged.stderr and "GridHoming-v0.zip" in damaged.stderr


def test_train_a2c_sonar_car_then_record_a_video_and_evaluate_with_its_normalisation(tmp_path) -> None:
    run = cli(
        "train", "--algo", "a2c", "--env", "SonarCar-v0", "--conf-file", str(ZOO_CONFIGS / "a2c.yml"),
        "-n", "2000", "-f", "logs", "--seed", "0", cwd=tmp_path,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    assert (tmp_path / "logs/a2c/SonarCar-v0_1/SonarCar-v0.zip").exists()
    video = cli(
        "record-video", "--algo", "a2c", "--env", "SonarCar-v0", "-f", "logs", "-n", "40", "-o", "video", cwd=tmp_path
    )
    assert video.returncode == 0, video.stderr[-2000:]
    (mp4,) = list((tmp_path / "video").glob("*.mp4"))
    capture = cv2.VideoCapture(str(mp4))
    ok, frame = capture.read()
    assert ok and frame.shape == (372, 492, 3), "the top-down render of the trained world"
    assert capture.get(cv2.CAP_PROP_FRAME_COUNT) >= 40
    # The saved VecNormalize statistics: rl-zoo3's enjoy loads them, and so does docs/TRAINING.md's snippet.
    enjoy = cli("enjoy", "--algo", "a2c", "--env", "SonarCar-v0", "-f", "logs", "--no-render", "-n", "50", cwd=tmp_path)
    assert enjoy.returncode == 0, enjoy.stderr[-2000:]
    assert "Loading running average" in enjoy.stdout
    (snippet,) = re.findall(r"```python\n(.*?)```", (ROOT / "docs/TRAINING.md").read_text(), flags=re.S)
    done = subprocess.run([sys.executable, "-c", snippet], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert re.fullmatch(r"reached the target: (True|False) in \d+ steps\n", done.stdout.splitlines(True)[-1])


def test_train_then_enjoy_on_held_out_u_traps_gives_the_benchmarks_number(tmp_path, monkeypatch) -> None:
    # The user's path (train the shipped SonarCarUTrap-v0 entry, enjoy it on the held-out maps) and
    # scripts/bench_car.py's own must agree map by map for one seed; a short budget keeps it a test.
    maps = range(1_000_000, 1_000_010)
    run = cli(
        "train", "--algo", "ppo_lstm", "--env", "SonarCarUTrap-v0", "--conf-file", str(ZOO_CONFIGS / "ppo_lstm.yml"),
        "-n", "2048", "-f", "logs", "--seed", "0", cwd=tmp_path,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    enjoy = cli(
        "enjoy", "--algo", "ppo_lstm", "--env", "SonarCarUTrap-v0", "-f", "logs", "--no-render", "-n", "4000",
        "--verbose", "2", "--env-kwargs", f"map_seeds:range({maps.start}, {maps.stop})", cwd=tmp_path,
    )  # fmt: skip
    assert enjoy.returncode == 0, enjoy.stderr[-2000:]
    outcomes = re.findall(r"^Success\? (True|False)$", enjoy.stdout, flags=re.M)
    assert len(outcomes) >= len(maps), enjoy.stdout[-2000:]  # 4000 steps: at least 10 episodes of <= 400
    monkeypatch.syspath_prepend(str(ROOT / "scripts"))
    import bench_car

    mine = bench_car.train_and_evaluate(
        "RecurrentPPO", "ppo_lstm", "ppo_lstm.yml", "SonarCarUTrap-v0", 0, list(maps), None,
        hyper_overrides={"n_timesteps": 2048},
    )  # fmt: skip
    home = [len(path) < 401 for path in mine["paths"]]  # ended before the 400-step truncation
    assert [outcome == "True" for outcome in outcomes[: len(maps)]] == home
    assert mine["success"] == sum(home) / len(maps)


def test_python_dash_m_works_the_same(tmp_path) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "sb3_selfreflect", "train", "--algo", "selfreflect_ac", "--env", "GridHoming-v0",
         "--conf-file", str(ZOO_CONFIGS / "selfreflect_ac.yml"), "-n", "200", "-f", "logs"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    assert (tmp_path / "logs/selfreflect_ac/GridHoming-v0_1/GridHoming-v0.zip").exists()


def two_workers_share_one_study(tmp_path: Path, storage: str) -> None:
    def worker(index: int) -> subprocess.CompletedProcess:
        return cli(
            "optimize", "--algo", "selfreflect_ac", "--env", "GridHoming-v0",
            "--conf-file", str(ZOO_CONFIGS / "selfreflect_ac.yml"),
            "-n", "300", "--n-trials", "1", "--n-jobs", "1", "--sampler", "random", "--pruner", "none",
            "--storage", storage, "--study-name", "shared", "--eval-episodes", "1", "--n-evaluations", "1",
            "-f", f"logs{index}", "--seed", str(index), cwd=tmp_path,
        )  # fmt: skip

    with ThreadPoolExecutor(2) as pool:
        runs = list(pool.map(worker, [1, 2]))
    for run in runs:
        assert run.returncode == 0, run.stderr[-2000:]
    study = optuna.load_study(study_name="shared", storage=storage)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.COMPLETE] * 2
    assert study.trials[0].params != study.trials[1].params


def test_optimize_two_workers_share_one_study(tmp_path) -> None:
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    two_workers_share_one_study(tmp_path, storage)
    # Train with trial 0's hyperparameters (rl-zoo3 alone ignores --trial-id 0 and uses the YAML's),
    # the command line's --hyperparams over them.
    first = optuna.load_study(study_name="shared", storage=storage).trials[0].params
    run = cli(
        "train", "--algo", "selfreflect_ac", "--env", "GridHoming-v0",
        "--conf-file", str(ZOO_CONFIGS / "selfreflect_ac.yml"), "-n", "200", "-f", "trained",
        "--storage", storage, "--study-name", "shared", "--trial-id", "0", "--hyperparams", "kappa:40.0", cwd=tmp_path,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    assert "Loading from Optuna study" in run.stdout
    saved = yaml.unsafe_load((tmp_path / "trained/selfreflect_ac/GridHoming-v0_1/GridHoming-v0/config.yml").read_text())
    assert dict(saved)["learning_rate"] == first["learning_rate"]
    assert dict(saved)["gamma"] == pytest.approx(1 - first["one_minus_gamma"])
    assert dict(saved)["kappa"] == 40.0 != first["kappa"]


def test_optimize_two_workers_share_one_study_on_postgresql(tmp_path) -> None:
    with local_servers.postgres_server() as server:
        storage = server.url
        two_workers_share_one_study(tmp_path, storage)
        # Both workers' trials, each with its own worker's log folder, sit in the server's one study.
        study = optuna.load_study(study_name="shared", storage=storage)
        assert {t.number for t in study.trials} == {0, 1}
        assert storage.startswith("postgresql+psycopg2://postgres@127.0.0.1:")


def test_yaml_env_kwargs_reach_the_evaluation_env(tmp_path) -> None:
    from rl_zoo3.exp_manager import ExperimentManager as StockManager

    from sb3_selfreflect.experiments.zoo import ExperimentManager, register

    register()
    managers = {}
    for name, manager_class in (("stock", StockManager), ("mended", ExperimentManager)):
        manager = manager_class(
            args=None,
            algo="a2c",
            env_id="SonarCar-v0",
            log_folder=str(tmp_path),
            config=str(ZOO_CONFIGS / "a2c.yml"),
            verbose=0,
        )
        hyperparams, _ = manager.read_hyperparameters()
        manager._preprocess_hyperparams(hyperparams)
        managers[name] = manager
    expected = yaml.safe_load((ZOO_CONFIGS / "a2c.yml").read_text())["SonarCar-v0"]["env_kwargs"]
    assert {"map": "random", "wall_mode": "block"}.items() <= expected.items()
    assert managers["stock"].env_kwargs == expected and managers["stock"].eval_env_kwargs == {}, "the rl-zoo3 flaw"
    assert managers["mended"].eval_env_kwargs == expected


GRID = "GridHoming-v0:\n  policy: BlendedPolicy\n  n_timesteps: 10\n"
BAD_INPUT = [
    (["--env", "GridHoming-v0"], GRID + "  learning_rat: 0.5\n", "unknown hyperparameter(s) ['learning_rat']"),
    (["--env", "GridHomng-v0"], GRID, "unknown --env 'GridHomng-v0'; did you mean 'GridHoming-v0'?"),
    (["--env", "SonarCar-v0"], GRID, "no entry for 'SonarCar-v0'"),
    (["--env", "GridHoming-v0"], GRID + "  gamma: 3.0\n", "gamma=3.0 is out of range"),
]


@pytest.mark.parametrize(("args", "config", "message"), BAD_INPUT)
def test_bad_input_is_one_clear_line(tmp_path, args: list[str], config: str, message: str) -> None:
    (tmp_path / "conf.yml").write_text(config)
    run = cli("train", "--algo", "selfreflect_ac", *args, "--conf-file", "conf.yml", "-f", "logs", cwd=tmp_path)
    assert run.returncode == 2
    errors = [line for line in run.stderr.splitlines() if line.strip()]
    assert len(errors) == 1 and message in errors[0], run.stderr
    assert "Traceback" not in run.stderr


def test_optimize_refuses_a_grace_period_that_would_fail_live_trials(tmp_path) -> None:
    run = cli(
        "optimize", "--algo", "selfreflect_ac", "--env", "GridHoming-v0",
        "--conf-file", str(ZOO_CONFIGS / "selfreflect_ac.yml"), "--storage", f"sqlite:///{tmp_path / 'study.db'}",
        "--study-name", "s", "--heartbeat-interval", "5", "--grace-period", "5", cwd=tmp_path,
    )  # fmt: skip
    assert run.returncode == 2 and "Traceback" not in run.stderr
    errors = [line for line in run.stderr.splitlines() if line.strip()]
    assert errors == [
        "sb3-selfreflect optimize: error: grace_period=5 must be longer than heartbeat_interval=5: "
        "a live trial would be taken for a dead one"
    ]


def test_unknown_command_and_debug_tracebacks(tmp_path) -> None:
    run = cli("fly", cwd=tmp_path)
    assert run.returncode == 2 and "unknown command 'fly'" in run.stderr
    (tmp_path / "conf.yml").write_text("GridHoming-v0:\n  policy: BlendedPolicy\n  n_timesteps: 10\n  gamma: 3.0\n")
    debug = subprocess.run(
        [CLI, "train", "--algo", "selfreflect_ac", "--env", "GridHoming-v0", "--conf-file", "conf.yml", "-f", "logs"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300, check=False,
        env={**os.environ, "SB3_SELFREFLECT_DEBUG": "1"},
    )  # fmt: skip
    assert debug.returncode == 2 and "Traceback" in debug.stderr


def test_the_sampler_searches_the_defaults_space_and_builds_a_model() -> None:
    from sb3_selfreflect import SelfReflectAC
    from sb3_selfreflect.experiments.zoo import NET_ARCHS, sample_selfreflect_ac_params

    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(5):
        trial = study.ask()
        params = sample_selfreflect_ac_params(trial, n_actions=4, n_envs=1, additional_args={})
        assert {"trace_mode", "beta_rule", "actor_learning_rate"}.isdisjoint(params)
        model = SelfReflectAC("BlendedPolicy", gym.make("GridHoming-v0"), **params)
        drawn = trial.params
        # Every value drawn, read back from what the model runs with (after any conversion).
        hidden = [layer.out_features for layer in model.policy.actor_net if isinstance(layer, th.nn.Linear)][:-1]
        start, end = model.exploration_schedule(1.0), model.exploration_schedule(0.0)
        early = 0.02  # before the shortest fraction drawn ends the fall: ε on its slope
        built = {
            "learning_rate": model.lr_schedule(0.5),
            "kappa": model.kappa,
            "one_minus_gamma": 1 - model.critic_trace.gamma,
            "trace_lambda": model.actor_trace.trace_lambda,
            "exploration_fraction": early * (end - start) / (model.exploration_schedule(1 - early) - start),
            "exploration_final_eps": end,
            "net_arch": next(name for name, arch in NET_ARCHS.items() if arch == hidden),
            "average_share": model.average_share,
        }  # fmt: skip
        assert built.keys() == drawn.keys(), "a drawn value no check reads"
        for name, value in drawn.items():
            assert built[name] == (pytest.approx(value) if isinstance(value, float) else value), name
        assert model.trace_mode == "accumulating" and model.averaged_policy is not None
        assert trial.user_attrs["gamma"] == pytest.approx(model.gamma)


FAULT_FLAGS = [
    "--algo", "selfreflect_ac", "--env", "GridHoming-v0", "--conf-file", str(ZOO_CONFIGS / "selfreflect_ac.yml"),
    "-n", "3000", "--max-total-trials", "4", "--n-jobs", "1", "--sampler", "random", "--pruner", "none",
    "--study-name", "faults", "--eval-episodes", "1", "--n-evaluations", "2",
    "--heartbeat-interval", "1", "--grace-period", "3",
]  # fmt: skip


def study_worker(tmp_path: Path, storage: str, index: int) -> subprocess.Popen:
    """An ``optimize`` worker of the study "faults" (4 trials), in its own session, writing ``worker<index>.log``."""
    command = [CLI, "optimize", *FAULT_FLAGS, "--storage", storage, "-f", f"logs{index}", "--seed", str(index)]
    log = (tmp_path / f"worker{index}.log").open("a")
    return subprocess.Popen(command, cwd=tmp_path, stdout=log, stderr=log, start_new_session=True)


def study_trials(storage: str, *states: optuna.trial.TrialState) -> list[optuna.trial.FrozenTrial]:
    return optuna.load_study(study_name="faults", storage=storage).get_trials(states=states or None)


def wait_for_running_trials(storage: str, count: int, workers: list[subprocess.Popen], tmp_path: Path) -> None:
    deadline = time.monotonic() + 180
    while len(study_trials(storage, optuna.trial.TrialState.RUNNING)) < count:
        logs = "\n".join(p.read_text() for p in sorted(tmp_path.glob("worker*.log")))
        assert all(worker.poll() is None for worker in workers), logs[-3000:]
        assert time.monotonic() < deadline, f"{count} trial(s) did not start within 180 s"
        time.sleep(0.1)


def test_a_killed_worker_and_a_database_restart_lose_no_trial(tmp_path) -> None:
    """
    Two workers on one PostgreSQL study of 4 trials: one is killed (SIGKILL) mid-trial, then the
    server restarts while the other trains. The dead worker's trial is failed once its heartbeat is
    stale and run again; a worker the restart cut off (a database call while the server was down)
    stops naming the database, and a re-run continues the study. Bounded: each run has a timeout, at most three re-runs.
    """
    with local_servers.postgres_server() as server:
        optuna.create_study(study_name="faults", storage=server.url, direction="maximize")
        killed, survivor = study_worker(tmp_path, server.url, 1), study_worker(tmp_path, server.url, 2)
        wait_for_running_trials(server.url, 2, [killed, survivor], tmp_path)
        os.killpg(killed.pid, signal.SIGKILL)
        killed.wait()
        server.restart()
        outcomes = [survivor.wait(timeout=600)]
        for attempt in range(3):
            if len(study_trials(server.url, optuna.trial.TrialState.COMPLETE)) >= 4:
                break
            outcomes.append(study_worker(tmp_path, server.url, 3 + attempt).wait(timeout=600))
        logs = "\n".join(p.read_text() for p in sorted(tmp_path.glob("worker*.log")))
        assert set(outcomes) <= {0, 1}, logs[-4000:]
        if 1 in outcomes:  # a worker the restart cut off says what happened, in one line
            assert "error: lost the study's database postgresql+psycopg2://postgres@127.0.0.1:" in logs
        everything = study_trials(server.url)
        by_state = {state: [t for t in everything if t.state == state] for state in optuna.trial.TrialState}
        assert len(by_state[optuna.trial.TrialState.COMPLETE]) == 4, [(t.number, t.state) for t in everything]
        assert by_state[optuna.trial.TrialState.RUNNING] == by_state[optuna.trial.TrialState.WAITING] == []
        # The killed worker's trial failed, and its copy (Optuna marks it with the trial it retries)
        # finished. A trial failed otherwise is one a database call during the restart cut short:
        # its worker stopped with the message above.
        retried = {t.system_attrs["failed_trial"]: t for t in everything if "failed_trial" in t.system_attrs}
        failed = [t.number for t in by_state[optuna.trial.TrialState.FAIL]]
        assert set(failed) & set(retried), [(t.number, t.state, t.system_attrs) for t in everything]
        for number in set(failed) & set(retried):
            assert retried[number].state == optuna.trial.TrialState.COMPLETE
            # The copy keeps what the dead trial had drawn (all of it, or what it drew before the kill).
            assert everything[number].params.items() <= retried[number].params.items()
        assert len(set(failed) - set(retried)) <= outcomes.count(1)


def test_a_worker_whose_database_stops_says_so_and_a_rerun_finishes_the_study(tmp_path) -> None:
    with local_servers.postgres_server() as server:
        optuna.create_study(study_name="faults", storage=server.url, direction="maximize")
        worker = study_worker(tmp_path, server.url, 1)
        wait_for_running_trials(server.url, 1, [worker], tmp_path)
        server.stop()
        assert worker.wait(timeout=600) == 1
        log = (tmp_path / "worker1.log").read_text()
        assert "optimize: error: lost the study's database postgresql+psycopg2://postgres@127.0.0.1:" in log
        assert "run the same command again to continue the study" in log and "Traceback" not in log
        server.start()
        assert study_worker(tmp_path, server.url, 2).wait(timeout=600) == 0, (tmp_path / "worker2.log").read_text()
        trials = study_trials(server.url)
        states = [t.state for t in trials]
        assert states.count(optuna.trial.TrialState.COMPLETE) == 4, states
        assert optuna.trial.TrialState.RUNNING not in states and optuna.trial.TrialState.WAITING not in states
