"""
rl-zoo3 glue. rl-zoo3 has no plug-in hook for a new algorithm and parses ``--gym-packages`` after
``--algo``, so :func:`register` adds SelfReflectAC to its registries (algorithm, Optuna sampler,
trial converter), imports the worlds, and mends a flaw: ``env_kwargs`` from the YAML never reach
the evaluation env, and ``record_video`` ignores the YAML's ``env_kwargs`` altogether.

For the benchmarks and searches that train an entry outside rl-zoo3's command line:
:func:`zoo_entry` reads one, :func:`build_model` builds its model and training VecEnv as rl-zoo3
does, :func:`evaluate_on_maps` drives the trained car on held-out maps.
"""

from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import optuna
import yaml
from rl_zoo3 import exp_manager, hyperparams_opt, utils
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    VecEnv,
    VecFrameStack,
    VecNormalize,
    unwrap_vec_normalize,
)

import sb3_selfreflect.envs  # noqa: F401  (registers the environment ids)
from sb3_selfreflect.common.episodes import episode_success
from sb3_selfreflect.experiments.learners import make_algorithm
from sb3_selfreflect.experiments.studies import StudyOptions, fail_stale_trials, is_database_url, study_storage
from sb3_selfreflect.selfreflect_ac.selfreflect_ac import SelfReflectAC

ALGO_ID = "selfreflect_ac"
# The shipped rl-zoo3 hyperparameters, one file per algorithm, inside the package (a wheel has them).
ZOO_CONFIGS = Path(__file__).resolve().parents[1] / "zoo_configs"
# The sampler's hidden layers, by name (Optuna's categorical choices must be plain values).
NET_ARCHS: dict[str, list[int]] = {"none": [], "small": [64, 64], "medium": [256, 256]}
# The car's learners the U-trap benchmark compares (scripts/bench_car.py): (rl-zoo3 algorithm, shipped
# config file, frames stacked or None).
CAR_LEARNERS: dict[str, tuple[str, str, int | None]] = {
    "A2C": ("a2c", "a2c.yml", None),
    "A2C, 4 stacked frames": ("a2c", "a2c.yml", 4),
    "RecurrentPPO": ("ppo_lstm", "ppo_lstm.yml", None),
}

# Keys of an rl-zoo3 YAML entry that are not hyperparameters of the algorithm.
ZOO_KEYS = frozenset(
    {
        "n_envs",
        "n_timesteps",
        "policy",
        "normalize",
        "env_wrapper",
        "vec_env_wrapper",
        "callback",
        "env_kwargs",
        "frame_stack",
        "monitor_kwargs",
        "normalize_kwargs",
    }
)


def sample_selfreflect_ac_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """
    Optuna sampler of SelfReflectAC's hyperparameters (rl-zoo3's sampler signature), around the
    constructor's defaults: accumulating traces cut on exploration, the l2 overshoot bound, one
    step size (the unit head's critic learns nothing, so the actor's is the one that acts), the
    averaged policy's share. The paper's configuration (conjugate traces, β rules, a separate
    actor step) is not searched: ``docs/ALGORITHM.md`` measured it.

    :param trial: the trial
    :param n_actions: unused
    :param n_envs: unused
    :param additional_args: unused
    :return: hyperparameters for the constructor
    """
    sampled: dict[str, Any] = {
        "learning_rate": trial.suggest_float("learning_rate", 0.05, 2.0, log=True),
        "kappa": trial.suggest_float("kappa", 1.0, 32.0, log=True),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.003, 0.2, log=True),
        "trace_lambda": trial.suggest_float("trace_lambda", 0.0, 0.99),
        "exploration_fraction": trial.suggest_float("exploration_fraction", 0.05, 0.8),
        "exploration_final_eps": trial.suggest_float("exploration_final_eps", 0.0, 0.2),
        "net_arch": trial.suggest_categorical("net_arch", ["none", "small", "medium"]),
        "average_share": trial.suggest_float("average_share", 0.01, 0.3, log=True),
    }
    trial.set_user_attr("gamma", 1 - sampled["one_minus_gamma"])
    return convert_selfreflect_ac_params(sampled)


def convert_selfreflect_ac_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Sampled values → constructor hyperparameters (what ``--trial-id`` loads from a study).

    :param sampled_params: the trial's parameters
    :return: hyperparameters
    """
    params = dict(sampled_params)
    params["gamma"] = 1 - params.pop("one_minus_gamma")
    if "net_arch" in params:
        params["policy_kwargs"] = dict(net_arch=NET_ARCHS[params.pop("net_arch")])
    return params


class ExperimentManager(exp_manager.ExperimentManager):
    """
    rl-zoo3's experiment manager, with the YAML's ``env_kwargs`` given to the evaluation env too,
    ``--trial-id 0`` loaded from the study (rl-zoo3 tests the id for truth and skipped it), and a
    database study that survives its workers (:mod:`sb3_selfreflect.experiments.studies`).
    """

    # Heartbeats and retries of the study (``sb3-selfreflect optimize --heartbeat-interval ...``).
    study_options: ClassVar[StudyOptions] = StudyOptions()

    def hyperparameters_optimization(self) -> None:
        if not self.storage or not is_database_url(self.storage):
            return super().hyperparameters_optimization()
        storage, create_study = study_storage(self.storage, self.study_options), optuna.create_study

        def create_resilient_study(*args: Any, **kwargs: Any) -> optuna.Study:
            study = create_study(*args, **{**kwargs, "storage": storage})
            # Before rl-zoo3 counts the trials for --max-total-trials: a dead worker's trial is
            # RUNNING until failed, and would be counted for ever.
            fail_stale_trials(study)
            return study

        # rl-zoo3 builds its study from the URL, with no heartbeat; its one call is the only seam.
        optuna.create_study = create_resilient_study
        try:
            return super().hyperparameters_optimization()
        finally:
            optuna.create_study = create_study

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        if self.trial_id != 0 or not (self.storage and self.study_name):
            return super().read_hyperparameters()
        print("Loading from Optuna study...")
        # The trial's values first, then the command line's --hyperparams, as rl-zoo3 orders them.
        given = self.custom_hyperparams
        self.custom_hyperparams = {**self.load_trial(self.storage, self.study_name, 0), **(given or {})}
        try:
            return super().read_hyperparameters()
        finally:
            self.custom_hyperparams = given

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]):
        result = super()._preprocess_hyperparams(hyperparams)
        # rl-zoo3 bound eval_env_kwargs to the (empty) command-line env_kwargs before reading the YAML.
        if self._eval_env_kwargs_args is None:
            self.eval_env_kwargs = self.env_kwargs
        return result


_stock_create_test_env = utils.create_test_env


def create_test_env(*args: Any, **kwargs: Any):
    """rl-zoo3's ``create_test_env``, with the saved config's ``env_kwargs`` under the given ones."""
    hyperparams = kwargs["hyperparams"] = dict(kwargs.get("hyperparams") or {})
    kwargs["env_kwargs"] = {**(hyperparams.pop("env_kwargs", None) or {}), **(kwargs.get("env_kwargs") or {})}
    return _stock_create_test_env(*args, **kwargs)


def register() -> None:
    """Make ``selfreflect_ac`` and the worlds known to rl-zoo3 (idempotent)."""
    import rl_zoo3.train

    utils.ALGOS[ALGO_ID] = SelfReflectAC
    hyperparams_opt.HYPERPARAMS_SAMPLER[ALGO_ID] = sample_selfreflect_ac_params
    hyperparams_opt.HYPERPARAMS_CONVERTER[ALGO_ID] = convert_selfreflect_ac_params
    rl_zoo3.train.ExperimentManager = ExperimentManager  # type: ignore[misc]  # rl-zoo3 has no hook for it
    # record_video runs as a fresh __main__ and imports create_test_env from rl_zoo3.utils.
    utils.create_test_env = create_test_env


def shipped_config(algo: str, env_id: str | None) -> Path | None:
    """:return: the shipped ``zoo_configs/<algo>.yml`` when it has an entry for ``env_id``, else ``None``"""
    if env_id is None or not algo.isidentifier():  # a name, not a path out of the folder
        return None
    path = ZOO_CONFIGS / f"{algo}.yml"
    if not path.is_file():
        return None
    return path if env_id in (yaml.safe_load(path.read_text()) or {}) else None


def zoo_entry(config_file: str | Path, env_id: str) -> dict[str, Any]:
    """
    :param config_file: an rl-zoo3 YAML file (e.g. ``ZOO_CONFIGS / "a2c.yml"``)
    :param env_id: the entry's id
    :return: the entry's hyperparameters, as the file writes them
    :raises ValueError: naming the file, when it has no such entry
    """
    entries = yaml.safe_load(Path(config_file).read_text()) or {}
    if env_id not in entries:
        raise ValueError(f"{config_file}: no entry {env_id!r} (it has {', '.join(map(str, entries)) or 'none'})")
    return dict(entries[env_id])


def effective_entry(
    config_file: str | Path, env_id: str, env_overrides: dict[str, Any], hyper_overrides: dict[str, Any]
) -> dict[str, Any]:
    """The entry of :func:`zoo_entry` with a command line's world (``env_kwargs``) and hyperparameter overrides."""
    entry = zoo_entry(config_file, env_id)
    entry["env_kwargs"] = {**(entry.get("env_kwargs") or {}), **env_overrides}
    entry.update(hyper_overrides)
    return entry


def build_model(
    algo: str, entry: dict[str, Any], env_id: str, seed: int, frame_stack: int | None = None
) -> tuple[BaseAlgorithm, VecEnv]:
    """
    An SB3 model of rl-zoo3's algorithm ``algo`` and its (normalised, frame-stacked) training VecEnv,
    as rl-zoo3 builds them from a YAML entry, by :func:`~sb3_selfreflect.experiments.learners.make_algorithm`
    (``policy_kwargs`` read as keyword literals, where rl-zoo3 itself runs the string through ``eval``).

    :param algo: a name of rl-zoo3's ``ALGOS`` (``a2c``, ``ppo_lstm``, ...; ``selfreflect_ac`` after :func:`register`)
    :param entry: the entry (:func:`zoo_entry`)
    :param env_id: the world
    :param seed: the run's seed
    :param frame_stack: frames stacked, unless the entry says (``None``: none)
    """
    if algo not in utils.ALGOS:  # before the world is built
        raise ValueError(f"algo={algo!r} is not one of rl-zoo3's algorithms ({', '.join(sorted(utils.ALGOS))})")
    entry = dict(entry)
    env_kwargs = entry.pop("env_kwargs", None) or {}
    entry.pop("n_timesteps", None)
    frame_stack = entry.pop("frame_stack", frame_stack)
    venv: VecEnv = make_vec_env(env_id, n_envs=entry.pop("n_envs", 1), seed=seed, env_kwargs=env_kwargs)
    if entry.pop("normalize", False):
        venv = VecNormalize(venv, gamma=entry.get("gamma", 0.99))
    if frame_stack:
        venv = VecFrameStack(venv, frame_stack)
    return make_algorithm(algo, venv, seed, algorithms=utils.ALGOS, **entry), venv


def evaluate_on_maps(
    model: BaseAlgorithm,
    venv: VecEnv,
    env_id: str,
    env_kwargs: dict[str, Any],
    map_seeds: list[int],
    deterministic: bool = True,
) -> tuple[float, list[list[tuple[float, float]]]]:
    """
    Success of a car, one episode per map of a map family (``SonarCar-v0``'s ``map_seed``), through
    the training pipeline with its normalisation frozen (and its frame stack, and the policy's
    memory, reset per map); ``deterministic=False`` samples the actions, as rl-zoo3's ``enjoy
    --stochastic`` does (``enjoy`` alone acts deterministically, but on Atari and MiniGrid).
    Success is :func:`~sb3_selfreflect.common.episodes.episode_success`: the world's ``is_success``
    at an end before the step cap.

    :return: the share of maps reached, and each episode's path of positions
    """
    normalize = unwrap_vec_normalize(venv)
    successes, paths = [], []
    for map_seed in map_seeds:
        world = {**env_kwargs, "map_seed": map_seed}
        env: VecEnv = DummyVecEnv([lambda: gym.make(env_id, **world)])  # noqa: B023  (called at once, in the loop)
        if normalize is not None:
            frozen = VecNormalize(env, training=False, norm_reward=False, clip_obs=normalize.clip_obs)
            frozen.obs_rms = normalize.obs_rms
            env = frozen
        if isinstance(venv, VecFrameStack):
            env = VecFrameStack(env, venv.stacked_obs.n_stack)
        env.seed(0)
        obs = env.reset()
        state, start, done = None, np.ones(1, bool), False
        path = [tuple(env.get_attr("car_map")[0].start[:2])]
        while not done:
            action, state = model.predict(obs, state=state, episode_start=start, deterministic=deterministic)  # type: ignore[arg-type]
            obs, _, dones, infos = env.step(action)
            start, done = dones, bool(dones[0])
            path.append(tuple(infos[0]["position"]))
        successes.append(episode_success(infos[0], bool(infos[0].get("TimeLimit.truncated", False))))
        paths.append(path)
    return float(np.mean(successes)), paths
