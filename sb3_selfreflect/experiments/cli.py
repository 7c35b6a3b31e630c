"""
``sb3-selfreflect``: rl-zoo3's train, enjoy, record-video and hyperparameter search with
SelfReflectAC and the worlds registered, the same flags; plus this project's own commands.

    sb3-selfreflect train --algo selfreflect_ac --env GridHoming-v0      # the shipped YAML entry
    sb3-selfreflect train --algo a2c --env SonarCar-v0 --conf-file my.yml  # another one
    sb3-selfreflect enjoy --algo selfreflect_ac --env GridHoming-v0 -f logs
    sb3-selfreflect record-video --algo a2c --env SonarCar-v0 -f logs
    sb3-selfreflect optimize --algo selfreflect_ac --env GridHoming-v0 --storage sqlite:///study.db --study-name s
"""

import argparse
import difflib
import importlib
import inspect
import os
import random
import runpy
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import gymnasium as gym
import yaml

if TYPE_CHECKING:
    from sb3_selfreflect.experiments.studies import StudyOptions

USAGE = (
    "usage: sb3-selfreflect {train,enjoy,record-video,optimize} [rl-zoo3 flags...]\n"
    "       sb3-selfreflect paper [--seed 0] [--out runs/paper] [--world KEY=VALUE ...]   (docs/PROTOCOL.md)\n"
    "       sb3-selfreflect robot {goal-views,explore,fit-features,train} [flags...]   (docs/ROBOT.md)\n"
    "       sb3-selfreflect twin [--nxt-port 2727] [--camera-port 8000] [--time-scale 1]\n"
    "       sb3-selfreflect car-studio [--map FILE] [--maps DIR] [--model PATH] [--models DIR]   (docs/WORLDS.md)\n"
    "       sb3-selfreflect <command> --help   for the flags (they are rl-zoo3's)\n"
    "       set SB3_SELFREFLECT_DEBUG=1 to see tracebacks"
)


class UsageError(Exception):
    """A mistake in what the user asked for, reported in one line."""


def _flag(argv: list[str], *names: str) -> str | None:
    for i, arg in enumerate(argv):
        for name in names:
            if arg == name and i + 1 < len(argv):
                return argv[i + 1]
            if arg.startswith(name + "="):
                return arg.split("=", 1)[1]
    return None


def with_shipped_config(argv: list[str]) -> list[str]:
    """
    ``argv`` with ``--conf-file`` the shipped ``zoo_configs/<algo>.yml`` when it names none and that
    file has an entry for ``--env`` (rl-zoo3 would look in its own folder, which has none for this
    project's algorithm and worlds).
    """
    from sb3_selfreflect.experiments.zoo import shipped_config

    if _flag(argv, "-conf", "--conf-file") is not None or "-h" in argv or "--help" in argv:
        return argv
    shipped = shipped_config(_flag(argv, "--algo") or "ppo", _flag(argv, "--env"))
    return argv if shipped is None else [*argv, "--conf-file", str(shipped)]


def check_config(argv: list[str]) -> None:
    """
    Check the YAML entry rl-zoo3 is about to use, so that a mistake is named before any training:
    a missing entry, an unknown hyperparameter.

    :raises UsageError: naming the file, the entry and the problem
    """
    from rl_zoo3.utils import ALGOS

    from sb3_selfreflect.experiments.zoo import ZOO_KEYS

    algo, env_id, conf = _flag(argv, "--algo") or "ppo", _flag(argv, "--env"), _flag(argv, "-conf", "--conf-file")
    if algo not in ALGOS:
        raise UsageError(f"unknown --algo {algo!r}; expected one of {sorted(ALGOS)}")
    if env_id is not None and env_id not in gym.registry:
        close = difflib.get_close_matches(env_id, list(gym.registry), n=1)
        raise UsageError(f"unknown --env {env_id!r}" + (f"; did you mean {close[0]!r}?" if close else ""))
    if conf is None or env_id is None:
        return
    path = Path(conf)
    if not path.is_file():
        raise UsageError(f"config file {conf}: does not exist")
    try:
        entries = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as error:
        raise UsageError(f"config file {conf}: not valid YAML: {error}".replace("\n", " ")) from error
    if env_id not in entries:
        if "default" in entries:
            return
        raise UsageError(f"config file {conf}: no entry for {env_id!r} (entries: {', '.join(map(str, entries))})")
    accepted = set(inspect.signature(ALGOS[algo].__init__).parameters) - {"self", "env", "_init_setup_model"}
    unknown = sorted(set(entries[env_id]) - accepted - ZOO_KEYS)
    if unknown:
        raise UsageError(f"config file {conf}, entry {env_id}: unknown hyperparameter(s) {unknown} for {algo}")


def study_options(argv: list[str]) -> tuple[list[str], "StudyOptions"]:
    """
    ``optimize``'s own flags, which rl-zoo3 does not know: the heartbeats and retries of a
    database study (:class:`~sb3_selfreflect.experiments.studies.StudyOptions`).

    :return: the flags left for rl-zoo3, and the options
    :raises UsageError: for a value the options refuse
    """
    from sb3_selfreflect.experiments.studies import StudyOptions

    defaults = StudyOptions()
    parser = argparse.ArgumentParser(prog="sb3-selfreflect optimize", add_help=False)
    parser.add_argument("--heartbeat-interval", type=int, default=defaults.heartbeat_interval)
    parser.add_argument("--grace-period", type=int, default=defaults.grace_period)
    parser.add_argument("--max-retry", type=int, default=defaults.max_retry)
    known, rest = parser.parse_known_args(argv)
    try:
        return rest, StudyOptions(known.heartbeat_interval, known.grace_period, known.max_retry)
    except ValueError as error:
        raise UsageError(str(error)) from error


def prepare_study(argv: list[str], options: "StudyOptions", attempts: int = 20) -> None:
    """
    Create the Optuna study of ``--storage``/``--study-name`` before rl-zoo3 does: workers that
    start together on one database otherwise race to create its tables. rl-zoo3 then loads it.
    """
    import optuna

    from sb3_selfreflect.experiments.studies import is_database_url, study_storage

    storage, name = _flag(argv, "--storage"), _flag(argv, "--study-name")
    if storage is None or name is None or not is_database_url(storage):
        return  # no shared study, or rl-zoo3's journal file, which locks by itself
    for attempt in range(attempts):
        try:
            optuna.create_study(
                storage=study_storage(storage, options), study_name=name, load_if_exists=True, direction="maximize"
            )
            return
        except Exception as error:  # the other worker's half-made schema: a database error of any driver
            if attempt == attempts - 1:
                raise UsageError(f"cannot open the study {name!r} on {storage}: {error}".splitlines()[0]) from error
            time.sleep(0.2 + 0.3 * random.random())


def _train() -> None:
    from rl_zoo3.train import train

    train()


def _enjoy() -> None:
    from rl_zoo3.enjoy import enjoy

    enjoy()


def _record_video() -> None:
    runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=True)


COMMANDS: dict[str, tuple[Callable[[], None], list[str]]] = {
    "train": (_train, []),
    "optimize": (_train, ["--optimize-hyperparameters"]),
    "enjoy": (_enjoy, []),
    "record-video": (_record_video, []),
}
# This project's own commands: the paper's experiment in simulation, the real robot's protocol, its twin.
OWN_COMMANDS: dict[str, str] = {
    "paper": "sb3_selfreflect.experiments.paper",
    "robot": "sb3_selfreflect.experiments.robot",
    "twin": "sb3_selfreflect.envs.nxt.twin",
    "car-studio": "sb3_selfreflect.studio.server",
}


def main(argv: list[str] | None = None) -> int:
    """
    :param argv: command and flags (default: ``sys.argv[1:]``)
    :return: exit status: 0 done, 2 a usage or input error (one line on stderr)
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command in OWN_COMMANDS:
        return _own(command, rest)
    if command not in COMMANDS:
        print(f"sb3-selfreflect: unknown command {command!r}\n{USAGE}", file=sys.stderr)
        return 2
    run, extra = COMMANDS[command]
    from sb3_selfreflect.experiments.studies import database_error, describe, redacted
    from sb3_selfreflect.experiments.zoo import ExperimentManager, register

    register()
    saved = sys.argv
    try:
        if command == "optimize":
            rest, ExperimentManager.study_options = study_options(rest)
        if command in ("train", "optimize"):
            rest = with_shipped_config(rest)
        sys.argv = [f"sb3-selfreflect {command}", *extra, *rest]
        if "-h" not in rest and "--help" not in rest:
            check_config(rest)
            if command == "optimize":
                prepare_study(rest, ExperimentManager.study_options)
        run()
    except UsageError as error:
        print(f"sb3-selfreflect {command}: error: {error}", file=sys.stderr)
        return 2
    except Exception as error:
        if os.environ.get("SB3_SELFREFLECT_DEBUG"):
            traceback.print_exc()
        lost = database_error(error)
        if lost is not None:  # the study's database went away mid-study
            storage = redacted(_flag(rest, "--storage") or "")
            print(
                f"sb3-selfreflect {command}: error: lost the study's database {storage}: {describe(lost)}. "
                "The finished trials are kept; run the same command again to continue the study.",
                file=sys.stderr,
            )
            return 1
        if not isinstance(error, (ValueError, TypeError, KeyError, FileNotFoundError, AssertionError)):
            raise
        message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        print(f"sb3-selfreflect {command}: error: {type(error).__name__}: {message}", file=sys.stderr)
        return 2
    finally:
        sys.argv = saved
    return 0


def _own(command: str, argv: list[str]) -> int:
    try:
        importlib.import_module(OWN_COMMANDS[command]).main(argv)
    except (ValueError, RuntimeError, TimeoutError, FileNotFoundError, OSError) as error:
        if os.environ.get("SB3_SELFREFLECT_DEBUG"):
            traceback.print_exc()
        print(f"sb3-selfreflect {command}: error: {type(error).__name__}: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
