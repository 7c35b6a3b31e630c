"""
A trained car found as rl-zoo3's ``enjoy`` finds it: the algorithm from the log folder, the saved
``config.yml`` (frame stack, normalisation, ``env_kwargs``), ``args.yml`` and ``vecnormalize.pkl``;
and the vectorised ``SonarCar-v0`` world it drives in, on any map.

A model folder is code: SB3's zip holds cloudpickled objects, ``vecnormalize.pkl`` is a pickle,
and ``config.yml`` names wrapper classes to import. Load only folders of your own. The YAML files
are read with a safe loader that knows the one Python type rl-zoo3 writes there (``OrderedDict``),
so they at least run nothing.
"""

import copy
import io
import os
import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import yaml
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecNormalize

from sb3_selfreflect.common.checkpoints import save_atomically, write_atomically
from sb3_selfreflect.experiments.keywords import literal_keywords

CAR_ENTRY_POINT = "sb3_selfreflect.envs.car.sonar_car:SonarCarEnv"


@dataclass
class CarModel:
    """
    :param model: the loaded algorithm
    :param algo: its rl-zoo3 name (``a2c``, ``ppo_lstm``, ...)
    :param env_id: the id it was trained on (one of the ``SonarCar-v0`` family)
    :param path: the model file
    :param hyperparams: the saved configuration, as rl-zoo3's ``create_test_env`` takes it
    :param stats_path: the folder of ``config.yml`` and ``vecnormalize.pkl`` (None: a bare zip)
    :param env_kwargs: the world's keyword arguments it was trained with
    """

    model: BaseAlgorithm
    algo: str
    env_id: str
    path: Path
    hyperparams: dict[str, Any] = field(default_factory=dict)
    stats_path: str | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)

    def make_env(self, map_file: Path, n_envs: int = 1, training: bool = False) -> VecEnv:
        """
        The world it was trained in, wrapped as ``enjoy`` wraps it, on ``map_file``.

        :param map_file: the map (any file ``SonarCar-v0(map=...)`` reads)
        :param n_envs: copies of the world
        :param training: normalisation statistics keep updating and rewards are normalised as in training
        :raises ValueError: when the model's observation or action space is not the world's
        """
        from sb3_selfreflect.experiments.zoo import create_test_env

        env_kwargs = {**self.env_kwargs, "map": str(map_file), "render_mode": "rgb_array"}
        env_kwargs.pop("map_seed", None)
        env_kwargs.pop("map_seeds", None)  # an evaluation's held-out maps: the studio drives its own
        venv = create_test_env(
            self.env_id,
            n_envs=n_envs,
            stats_path=self.stats_path,
            seed=0,
            should_render=False,
            hyperparams=copy.deepcopy(self.hyperparams),
            env_kwargs=env_kwargs,
            vec_env_cls=DummyVecEnv,  # in the studio's worker thread: no subprocesses to outlive it
        )
        spaces = (venv.observation_space, venv.action_space)
        if spaces != (self.model.observation_space, self.model.action_space):
            venv.close()
            raise ValueError(
                f"model {self.path.name} takes observations {self.model.observation_space} and actions "
                f"{self.model.action_space}, but {self.env_id} gives {spaces[0]} and takes {spaces[1]}: "
                "it was trained for another world or observation"
            )
        normalization = find_vec_normalize(venv)
        if normalization is not None and training:
            normalization.training = True
            normalization.norm_reward = bool(self.hyperparams.get("normalize_kwargs", {}).get("norm_reward", True))
        return venv

    def save(self, folder: Path, venv: VecEnv) -> Path:
        """
        Write the model in rl-zoo3's layout, ``folder/<algo>/<env id>_1/<env id>.zip`` beside
        ``<env id>/`` with its configuration and normalisation, which :func:`load_car_model` and
        ``enjoy --algo <algo> --env <env id> -f folder --exp-id 1`` read. A later save replaces it.

        :return: the model file written
        """
        run = folder / self.algo / f"{self.env_id}_1"
        stats = run / self.env_id
        stats.mkdir(parents=True, exist_ok=True)
        if self.stats_path is not None:
            for name in ("config.yml", "args.yml"):
                source = Path(self.stats_path) / name
                if source.is_file() and source.resolve() != (stats / name).resolve():
                    write_atomically(stats / name, source.read_bytes())
        normalization = find_vec_normalize(venv)
        if normalization is not None:
            pickled = io.BytesIO()
            pickle.dump(normalization, pickled)  # what VecNormalize.save writes, but through no planted link
            write_atomically(stats / "vecnormalize.pkl", pickled.getvalue())
        return save_atomically(self.model, run / f"{self.env_id}.zip")


def find_vec_normalize(venv: VecEnv) -> VecNormalize | None:
    """The ``VecNormalize`` in a chain of wrappers, if any."""
    while True:
        if isinstance(venv, VecNormalize):
            return venv
        if not isinstance(venv, VecEnvWrapper):
            return None
        venv = venv.venv


def load_car_model(path: str | Path, algo: str | None = None) -> CarModel:
    """
    :param path: an SB3 model file; in rl-zoo3's layout (``<log folder>/<algo>/<env id>_<n>/<file>.zip``)
        its algorithm, configuration and normalisation are found beside it
    :param algo: rl-zoo3's name of the algorithm (``None``: from the layout)
    :raises ValueError: naming the file and what is wrong (no file, unknown algorithm, not a car's world,
        not loadable)
    """
    from rl_zoo3.utils import ALGOS

    from sb3_selfreflect.experiments.zoo import register

    register()
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"model {path}: no such file")
    folder = path.parent
    configured = sorted(d.name for d in folder.iterdir() if (d / "config.yml").is_file())
    env_id = path.stem if path.stem in configured else configured[0] if configured else "SonarCar-v0"
    if algo is None:
        algo = folder.parent.name if configured else None
        if algo not in ALGOS:
            raise ValueError(
                f"model {path}: cannot tell which algorithm saved it (not in rl-zoo3's <algo>/<env>_<n>/ layout); "
                f"name it, one of {sorted(ALGOS)}"
            )
    if algo not in ALGOS:
        raise ValueError(f"model {path}: unknown algorithm {algo!r}; expected one of {sorted(ALGOS)}")
    if env_id not in gym.registry or gym.spec(env_id).entry_point != CAR_ENTRY_POINT:
        raise ValueError(f"model {path}: trained on {env_id}, not a world of the SonarCar-v0 family")
    hyperparams, stats_path = saved_hyperparams(folder / env_id)
    env_kwargs = dict(hyperparams.pop("env_kwargs", None) or {})
    args_file = folder / env_id / "args.yml"
    if args_file.is_file():
        env_kwargs = dict(read_saved_yaml(args_file).get("env_kwargs") or env_kwargs)
    try:
        model = ALGOS[algo].load(os.fspath(path), device="cpu")
    except Exception as error:  # a zip of another algorithm or not a model at all: any library's error
        raise ValueError(f"model {path}: cannot be loaded as {algo}: {error}".splitlines()[0]) from error
    return CarModel(model, algo, env_id, path, hyperparams, stats_path, env_kwargs)


class _SavedYamlLoader(yaml.SafeLoader):
    """YAML's safe loader, and the ``OrderedDict`` rl-zoo3 dumps its configuration as (read as a dict)."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict[Any, Any]:
    if not isinstance(node, yaml.SequenceNode):
        raise yaml.constructor.ConstructorError(None, None, "an OrderedDict written in another form", node.start_mark)
    (pairs,) = loader.construct_sequence(node, deep=True) or [[]]
    return dict(pairs)


_SavedYamlLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict)


def read_saved_yaml(path: Path) -> dict[str, Any]:
    """
    rl-zoo3's ``config.yml`` or ``args.yml``, read without constructing any other Python object.

    :raises ValueError: naming the file, for YAML that is not a mapping or holds other Python objects
    """
    try:
        data = yaml.load(path.read_text(), Loader=_SavedYamlLoader)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ValueError(f"{path}: not rl-zoo3's saved configuration{where}; only plain YAML is read") from error
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not rl-zoo3's saved configuration (not a mapping)")
    return data


def saved_hyperparams(stats_path: Path) -> tuple[dict[str, Any], str | None]:
    """
    rl-zoo3's ``get_saved_hyperparams(stats_path, norm_reward=True)``, reading ``config.yml`` with
    :func:`read_saved_yaml` and a ``normalize`` string as a Python literal (rl-zoo3 evaluates it).

    :return: the hyperparameters (with ``normalize_kwargs`` when normalised) and the folder, or
        ``({}, None)`` when there is no such folder
    :raises ValueError: naming the file and what cannot be read
    """
    if not stats_path.is_dir():
        return {}, None
    config = stats_path / "config.yml"
    if config.is_file():
        hyperparams = read_saved_yaml(config)
        hyperparams["normalize"] = hyperparams.get("normalize", False)
    else:
        hyperparams = {"normalize": (stats_path / "obs_rms.pkl").is_file()}
    normalize = hyperparams["normalize"]
    if isinstance(normalize, str):
        try:
            normalize = literal_keywords(normalize)
        except ValueError as error:
            raise ValueError(
                f"{config}: normalize is neither a literal dict nor dict(...) of literals (VecNormalize's keywords)"
            ) from error
    if isinstance(normalize, dict):
        hyperparams["normalize_kwargs"] = normalize
    elif normalize:
        hyperparams["normalize_kwargs"] = {"norm_obs": normalize, "norm_reward": True}
    return hyperparams, str(stats_path)
