"""
The car studio's state: the map a user draws, a trained car driving on it, and more training on
it. One worker thread owns the world and the model (PyBullet and torch are driven from it only);
the page's requests check their input, hand the worker commands and read a snapshot of its state.

The page names no path on disk: maps load and save by name inside one folder, models are chosen
from those the command line offered.
"""

import inspect
import math
import os
import queue
import re
import stat
import tempfile
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_selfreflect.common.checkpoints import write_atomically
from sb3_selfreflect.common.episodes import episode_success
from sb3_selfreflect.envs.car.car_maps import (
    BUILTIN_MAPS,
    MAP_SUFFIXES,
    MAX_MAP_BYTES,
    CarMap,
    builtin_map,
    encode_png,
    parse_map,
    read_map_file,
)
from sb3_selfreflect.envs.car.sonar_car import SonarCarEnv
from sb3_selfreflect.studio.car_models import CarModel, find_vec_normalize, load_car_model

# SonarCarEnv's own default, read from its signature (a model's env_kwargs may set another).
CAR_RADIUS: float = inspect.signature(SonarCarEnv).parameters["car_radius"].default
MAX_TRAIN_STEPS = 200_000
# A map's name in the maps folder: one plain file name, no folder, no hidden file.
MAP_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\- ]{0,99}")


class StudioError(ValueError):
    """A request the studio refuses, with the message the page shows."""


class CarStudio:
    """
    :param map_source: the first map: a built-in name or a file ``SonarCar-v0(map=...)`` reads
    :param model: a trained car to drive on the map (None: the map only)
    :param publish: called with each new top-down frame (the MJPEG stream's ``publish``)
    :param step_seconds: pause between the car's steps, so that a person can follow it (>= 0)
    :param save_model: folder where the model is written, in rl-zoo3's layout, after each training
    :param maps: the folder the page loads maps from and saves them to, by name
    :param models: the model files the page may choose from, by name (:func:`offered_models`)
    """

    def __init__(
        self,
        map_source: str = "open",
        model: CarModel | None = None,
        publish: Callable[[np.ndarray], None] = lambda frame: None,
        step_seconds: float = 0.05,
        save_model: Path | None = None,
        maps: Path = Path("."),
        models: dict[str, Path] | None = None,
    ) -> None:
        if not (isinstance(step_seconds, int | float) and math.isfinite(step_seconds) and step_seconds >= 0):
            raise ValueError(f"step_seconds={step_seconds!r} must be a finite number of seconds >= 0")
        if not Path(maps).is_dir():
            raise ValueError(f"maps={str(maps)!r} is not a folder")
        self.publish, self.step_seconds, self.save_model = publish, float(step_seconds), save_model
        self.maps, self.models = Path(maps), dict(models or {})
        self._workdir = tempfile.TemporaryDirectory(prefix="car-studio-")  # the worlds' map files
        self._maps = 0
        self._lock = threading.Lock()
        self._commands: queue.Queue[tuple[str, Any, Future]] = queue.Queue()
        self._state: dict[str, Any] = dict(
            map=None, model=None, episode=0, step=0, successes=0, last_episode=None, sonars=None, sonar_angles=None,
            distance=None, training=None, notice=None, notice_kind="ok", notice_id=0,
        )  # fmt: skip
        self.model: CarModel | None = None
        self._venv: VecEnv | None = None
        self._still: SonarCarEnv | None = None
        # The driving episode: the last observation, the recurrent state (None for a feed-forward policy), and
        # which worlds start an episode (a recurrent policy resets its state there).
        self._observation: Any = None
        self._lstm: Any = None
        self._starts = np.ones(1, bool)
        self._running = threading.Event()
        self._thread: threading.Thread | None = None
        self.map_png = b""
        self.frame: np.ndarray | None = None  # the last top-down view shown
        self.map_file = Path()
        self.car_map = self._accept(self._png_of(map_source))
        if model is not None:
            self._set_model(model)

    # --- requests (any thread) ------------------------------------------------------------------

    def submit_map(self, png: bytes) -> str:
        """
        Take a drawn map (PNG bytes): the car's episode restarts on it.

        :return: what was accepted
        :raises StudioError: naming what is wrong with it (no start, a start in a wall, an unreachable target)
        """
        car_map = self._check(png)
        self._call("map", (png, car_map))
        return f"map accepted: {len(car_map.walls)} wall rows, {len(car_map.sand)} sand rows"

    def load_map(self, name: str) -> str:
        """
        :param name: a built-in map's name, or the name of a map file (``.png``, ``.yaml``, ``.json``)
            in the maps folder
        :return: what was loaded
        :raises StudioError: when it is not there or cannot be read or driven
        """
        if name in BUILTIN_MAPS:
            png = encode_png(builtin_map(name))
        else:
            suffix = self._map_name(name, MAP_SUFFIXES)
            data = self._read_map_file(name)
            try:
                car_map = parse_map(data, suffix, f"map {name}")
            except ValueError as error:
                raise StudioError(str(error)) from error
            png = data if suffix == ".png" else encode_png(car_map)
        return self.submit_map(png).replace("map accepted", f"loaded {name}")

    def save_map(self, name: str) -> str:
        """
        Write the current map, as the PNG ``SonarCar-v0(map=...)`` reads, to ``name`` in the maps folder.

        :raises StudioError: for a name that is not a plain ``.png`` file name, or one that is a link or
            not a regular file
        """
        self._map_name(name, (".png",))
        target = self.maps / name
        try:
            found = os.lstat(target)
        except FileNotFoundError:
            found = None
        if found is not None and not stat.S_ISREG(found.st_mode):
            raise StudioError(f"save to {name!r}: it is a link or not a regular file; choose another name")
        write_atomically(target, self.map_png)  # a crash leaves the old map whole
        return f"saved {name} in {self.maps} (SonarCar-v0(map='{target}') reads it)"

    def map_names(self) -> list[str]:
        """The built-in maps, then the map files of the maps folder (regular files, no links)."""
        names = []
        with os.scandir(self.maps) as entries:
            for entry in entries:
                plain = MAP_NAME.fullmatch(entry.name) and Path(entry.name).suffix.lower() in MAP_SUFFIXES
                if plain and entry.is_file(follow_symlinks=False):
                    names.append(entry.name)
        return [*BUILTIN_MAPS, *sorted(names)]

    def _map_name(self, name: str, suffixes: tuple[str, ...]) -> str:
        """:return: the suffix of a plain file name in the maps folder; :raises StudioError: otherwise"""
        suffix = Path(name).suffix.lower()
        if not MAP_NAME.fullmatch(name) or suffix not in suffixes:
            raise StudioError(
                f"{name[:60]!r} is not a map name: a file name in the maps folder ending in {', '.join(suffixes)}"
                f" (no folders){' or a built-in map: ' + ', '.join(BUILTIN_MAPS) if len(suffixes) > 1 else ''}"
            )
        return suffix

    def _read_map_file(self, name: str) -> bytes:
        """The bytes of a regular file of the maps folder, not through a link, its size checked first."""
        try:
            handle = os.open(self.maps / name, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        except FileNotFoundError as error:
            raise StudioError(f"map {name}: no such file in the maps folder") from error
        except OSError as error:  # ELOOP: a link
            raise StudioError(f"map {name}: cannot be opened (a link or not readable)") from error
        try:
            found = os.fstat(handle)
            if not stat.S_ISREG(found.st_mode):
                raise StudioError(f"map {name}: not a regular file")
            if found.st_size > MAX_MAP_BYTES:
                raise StudioError(f"map {name}: larger than {MAX_MAP_BYTES} bytes")
            return os.read(handle, MAX_MAP_BYTES + 1)
        finally:
            os.close(handle)

    def load_model(self, name: str, algo: str | None = None) -> str:
        """
        :param name: one of :attr:`models`' names
        :param algo: rl-zoo3's name of its algorithm (None: from rl-zoo3's folder layout)
        :raises StudioError: for a name not offered, a file that is not a car's model, or one for another
            observation space
        """
        if name not in self.models:
            raise StudioError(f"no model {name[:60]!r} is offered; start the studio with --model or --models")
        try:
            model = load_car_model(self.models[name], algo)
        except ValueError as error:
            raise StudioError(str(error)) from error
        self._call("model", model)
        return f"driving {model.algo} from {name} (trained on {model.env_id})"

    def train(self, steps: int) -> str:
        """
        Train the car ``steps`` more steps on the current map, in the background (see ``state()["training"]``).

        :raises StudioError: with no model, a bad number of steps, or while a training runs
        """
        if self.model is None:
            raise StudioError("no model to train: start with --model or load one")
        if not 0 < steps <= MAX_TRAIN_STEPS:
            raise StudioError(f"steps={steps}: train between 1 and {MAX_TRAIN_STEPS} steps at a time")
        with self._lock:
            if self._state["training"] is not None and not self._state["training"]["finished"]:
                raise StudioError("a training is already running")
            self._state["training"] = dict(done=0, total=steps, finished=False)
        self._call("train", steps, wait=False)
        return f"training {steps} steps on this map"

    def state(self) -> dict[str, Any]:
        """A snapshot for the page: map, model, episode, sonars, training progress, last notice."""
        with self._lock:
            return {key: (dict(value) if isinstance(value, dict) else value) for key, value in self._state.items()}

    # --- the worker -------------------------------------------------------------------------------

    def start(self) -> "CarStudio":
        """Run the worker thread (the car drives; commands are applied between its steps)."""
        self._running.set()
        self._thread = threading.Thread(target=self._work, name="car-studio", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the worker and close the worlds."""
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=30)
        for env in (self._venv, self._still):
            if env is not None:
                env.close()
        self._workdir.cleanup()

    def _call(self, command: str, argument: Any, wait: bool = True, timeout: float = 120.0) -> None:
        """Hand the worker a command and (``wait``) its outcome; run it in place when no worker runs."""
        done: Future = Future()
        if not self._running.is_set():
            self._apply(command, argument, done)
        else:
            self._commands.put((command, argument, done))
        if not wait:
            return
        try:
            return done.result(timeout=timeout)
        except ValueError as error:
            raise StudioError(str(error)) from error

    def _work(self) -> None:
        while self._running.is_set():
            driving = self._venv is not None and self.model is not None
            try:
                command, argument, done = self._commands.get(timeout=self.step_seconds if driving else 0.2)
            except queue.Empty:
                if driving:
                    self._drive()
                elif self.frame is not None:
                    self.publish(
                        self.frame
                    )  # a still scene, filmed: browsers show a stream's frame once the next one comes
                continue
            self._apply(command, argument, done)

    def _apply(self, command: str, argument: Any, done: Future) -> None:
        try:
            if command == "map":
                png, car_map = argument
                self.car_map = self._accept(png, car_map)
            elif command == "model":
                self._set_model(argument)
            elif command == "train":
                self._train(argument)
            done.set_result(None)
        except Exception as error:  # reported to the page; the studio keeps serving
            done.set_exception(
                error if isinstance(error, ValueError) else ValueError(f"{type(error).__name__}: {error}")
            )
            if command == "train":
                self.report(f"training failed: {error}", "error")
                with self._lock:
                    self._state["training"] = None

    # --- inside the worker ------------------------------------------------------------------------

    @staticmethod
    def _png_of(source: str) -> bytes:
        """The first map, from the command line: a built-in name or a map file anywhere (the user's own)."""
        if source in BUILTIN_MAPS:
            return encode_png(builtin_map(source))
        path = Path(source).expanduser()
        try:
            data = read_map_file(path)
            car_map = parse_map(data, path.suffix, f"map file {path}")
        except ValueError as error:
            raise StudioError(f"{error} (or name a built-in map: {', '.join(BUILTIN_MAPS)})") from error
        return data if path.suffix.lower() == ".png" else encode_png(car_map)

    def _check(self, png: bytes) -> CarMap:
        try:
            car_map = parse_map(png, ".png", "the map")
        except ValueError as error:
            raise StudioError(str(error)) from error
        radius = float(self.model.env_kwargs.get("car_radius", CAR_RADIUS)) if self.model else CAR_RADIUS
        problems = car_map.problems(radius)
        if problems:
            raise StudioError("; ".join(problems))
        return car_map

    def _accept(self, png: bytes, car_map: CarMap | None = None) -> CarMap:
        """Make ``png`` the map: a file of its own (the worlds read files), then the worlds rebuilt on it."""
        car_map = car_map if car_map is not None else self._check(png)
        self._maps += 1
        self.map_file = Path(self._workdir.name) / f"map-{self._maps}.png"
        self.map_file.write_bytes(png)
        self.map_png = png
        with self._lock:
            self._state["map"] = {key: [float(v) for v in getattr(car_map, key)] for key in ("size", "start", "target")}
        self._rebuild()
        return car_map

    def _set_model(self, model: CarModel) -> None:
        venv = model.make_env(self.map_file)  # raises for another observation space: the old model keeps driving
        if self._venv is not None:
            self._venv.close()
        self.model, self._venv = model, venv
        with self._lock:
            name = next((key for key, path in self.models.items() if path == model.path), model.path.name)
            self._state["model"] = dict(algo=model.algo, env_id=model.env_id, name=name)
        self._restart()

    def _rebuild(self) -> None:
        """The worlds on the current map: the model's (wrapped as it was trained), or a still picture."""
        if self.model is not None:
            normalization = find_vec_normalize(self._venv) if self._venv is not None else None
            venv = self.model.make_env(self.map_file)
            if normalization is not None:
                find_vec_normalize(venv).obs_rms = normalization.obs_rms  # type: ignore[union-attr]  # what training learnt
            if self._venv is not None:
                self._venv.close()
            self._venv = venv
            self._restart()
            return
        if self._still is not None:
            self._still.close()
        self._still = SonarCarEnv(map=str(self.map_file))
        _, info = self._still.reset()
        self._show(self._still.top_down(), info)

    def _restart(self) -> None:
        assert self._venv is not None
        self._observation = self._venv.reset()
        self._starts = np.ones(self._venv.num_envs, bool)
        with self._lock:
            self._state.update(step=0, episode=self._state["episode"] + 1)
        self._show(self._venv.env_method("top_down")[0], self._venv.reset_infos[0])

    def _drive(self) -> None:
        assert self._venv is not None and self.model is not None
        action, self._lstm = self.model.model.predict(
            self._observation, state=self._lstm, episode_start=self._starts, deterministic=True
        )
        self._observation, _, dones, infos = self._venv.step(action)
        self._starts = dones
        with self._lock:
            self._state["step"] += 1
            if dones[0]:
                success = episode_success(infos[0], bool(infos[0].get("TimeLimit.truncated", False)))
                self._state["successes"] += success
                self._state["last_episode"] = dict(success=success, steps=self._state["step"])
                self._state.update(step=0, episode=self._state["episode"] + 1)
        self._show(self._venv.env_method("top_down")[0], infos[0])

    def _show(self, frame: np.ndarray, info: dict[str, Any]) -> None:
        with self._lock:
            self._state["sonars"] = list(info["sonars"]) if "sonars" in info else None
            self._state["sonar_angles"] = list(info["sonar_angles"]) if "sonar_angles" in info else None
            self._state["distance"] = info.get("distance")
        self.frame = frame
        self.publish(frame)

    def report(self, text: str, kind: str = "ok") -> None:
        """
        Show ``text`` on the page (a notice that is not the answer to a request).

        :param kind: ``"ok"`` or ``"error"``
        """
        with self._lock:
            self._state.update(notice=text, notice_kind=kind)
            self._state["notice_id"] += 1

    def _train(self, steps: int) -> None:
        assert self.model is not None
        state, lock = self._state, self._lock

        class Progress(BaseCallback):
            def _on_step(self) -> bool:
                with lock:
                    state["training"]["done"] = min(self.num_timesteps - start, steps)
                return True

        model = self.model.model
        venv = self.model.make_env(self.map_file, n_envs=model.n_envs, training=True)
        start = model.num_timesteps
        try:
            model.set_env(venv)
            model.learn(steps, callback=Progress(), reset_num_timesteps=False)
            saved = self.model.save(self.save_model, venv) if self.save_model is not None else None
        finally:
            venv.close()
        drive = find_vec_normalize(self._venv) if self._venv is not None else None
        learnt = find_vec_normalize(venv)
        if drive is not None and learnt is not None:
            drive.obs_rms = learnt.obs_rms
        with lock:
            state["training"] = dict(done=steps, total=steps, finished=True)
        trained = model.num_timesteps - start  # whole rollouts: a little more than asked for
        self.report(f"trained {trained} steps on this map" + (f"; saved {saved}" if saved else ""))
        self._restart()


def offered_models(files: Sequence[Path] = (), folders: Sequence[Path] = (), depth: int = 4) -> dict[str, Path]:
    """
    The models a studio offers its page: each file as named, and every ``.zip`` inside each folder
    (rl-zoo3's ``<algo>/<env>_<n>/<env>.zip`` layout: up to ``depth`` folders down, no link followed),
    named by its path inside the folder.

    :return: name → model file
    """
    offered = {str(file): Path(file) for file in files}
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise ValueError(f"--models {folder}: not a folder")
        for root, subfolders, names in os.walk(folder, followlinks=False):
            inside = Path(root).relative_to(folder)
            if len(inside.parts) >= depth:
                subfolders.clear()
            for name in sorted(names):
                path = Path(root) / name
                if name.endswith(".zip") and not path.is_symlink() and path.is_file():
                    offered[(inside / name).as_posix()] = path
    return offered
