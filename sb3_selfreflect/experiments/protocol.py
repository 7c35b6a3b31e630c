"""
The paper's experiment (§III) in simulation: goal identification, one exploratory run, fitting the
deep features, 30 training episodes with self-reflection, 5 cool-down episodes without learning.
"""

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, StopTrainingOnMaxEpisodes
from stable_baselines3.common.monitor import Monitor
from tqdm import tqdm

import sb3_selfreflect.envs  # noqa: F401  (registers VisualHoming-v0)
from sb3_selfreflect.common.checkpoints import write_atomically
from sb3_selfreflect.common.episodes import EpisodeRecord
from sb3_selfreflect.common.threads import torch_threads
from sb3_selfreflect.envs.homing.visual_homing import VisualHomingEnv
from sb3_selfreflect.experiments.evaluation import greedy_episode
from sb3_selfreflect.experiments.keywords import key_values
from sb3_selfreflect.experiments.learners import make_algorithm
from sb3_selfreflect.experiments.report import format_table, stage_summary
from sb3_selfreflect.selfreflect_ac import SelfReflectAC, SelfReflectionCallback, figures, paper_hyperparameters
from sb3_selfreflect.vision.features import DeepNRBFeatures, actor_learning_rate
from sb3_selfreflect.vision.simulated import FeatureFit, fit_features, fit_home_test
from sb3_selfreflect.vision.visual_goal import SIGMOID_CRITIC_REWARD, VisualGoalWrapper

ALGORITHMS: tuple[str, ...] = ("selfreflect_ac", "a2c", "ppo")

# Where the protocol's SelfReflectAC differs from its configuration: success is what the agent sees
# (the visual goal ended the episode), not the simulator's ground truth; and stage 1 the paper's
# way, ε = 0.05 from the first episode (the step cost explores): 1,784 training steps against
# ~5,000 with ε falling from 1.0, the same cool-down, 3 episodes at the cap in 700 against 25 in
# 350 (20 seeds, docs/RESULTS.md, issue 41).
SELFREFLECT_PRESET: dict[str, Any] = dict(success_key=None, exploration_initial_eps=0.05)
# How the protocol's SelfReflectAC reflects (SelfReflectionCallback): a good episode learned again
# by 3 backward sweeps of TD updates. At ε = 0.05 the paper's form (eq. 17, the traces re-added)
# took 1.23x the training steps of this one over 20 paired seeds, and stopped outside home 10 times
# in 700 episodes against 5 (docs/RESULTS.md, issue 41).
REFLECTION_PRESET: dict[str, Any] = dict(replay_sweeps=3)
# The ground truth each episode record keeps from the world's last info.
GROUND_TRUTH_KEYS: tuple[str, ...] = (
    "visual_home",
    "orientation_ok",
    "deep_nrb",
    "distance_to_home",
    "pose",
    "oracle_steps",
)


def protocol_hyperparameters(training_episodes: int) -> dict[str, Any]:
    """
    The protocol's SelfReflectAC beside its constructor's defaults (and beneath the paper's
    configuration when that is asked for): :data:`SELFREFLECT_PRESET`, and ε reaching its final
    value by the last training episode (SB3's step schedule did not, on half the seeds: cool-down
    success IQM 0.83 against 0.63 over 10 seeds in the open arena, docs/history/BENCHMARKS.md).

    :param training_episodes: episodes of learning
    :return: keyword arguments of :class:`SelfReflectAC`
    """
    return {**SELFREFLECT_PRESET, "exploration_episodes": training_episodes}


def protocol_world(overrides: list[str] | None = None) -> dict[str, Any]:
    """
    The protocol's world, ``VisualHoming-v0`` as registered (its defaults are the paper's world:
    ``docs/WORLDS.md``), with ``KEY=VALUE`` overrides from a command line (:func:`key_values`).

    :param overrides: e.g. ``["layout=block", "forward_step=0.25"]``
    :return: keyword arguments of ``VisualHoming-v0``: the overrides
    """
    try:
        return key_values(overrides or [])
    except ValueError as error:
        raise ValueError(f"world override {error}") from error


def add_goal_view_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--n-goal-views`` and ``--goal-view-distances``, :class:`FeatureFit`'s goal-view layout."""
    parser.add_argument("--n-goal-views", type=int, default=FeatureFit.n_goal_views, help="goal views per distance")
    parser.add_argument(
        "--goal-view-distances",
        type=float,
        nargs="*",
        default=list(FeatureFit.goal_view_distances),
        help="metres behind home of each set of goal views",
    )


def goal_view_layout(args: argparse.Namespace) -> dict[str, Any]:
    """:return: the :class:`FeatureFit` fields that :func:`add_goal_view_arguments` reads"""
    return dict(n_goal_views=args.n_goal_views, goal_view_distances=tuple(args.goal_view_distances))


@dataclass
class ProtocolConfig:
    """
    One run of the protocol.

    :param seed: seeds the world, the exploration, the features and the agent
    :param algo: ``"selfreflect_ac"``, or ``"a2c"``/``"ppo"`` (SB3, same features and episodes)
    :param env_kwargs: keyword arguments of ``VisualHoming-v0``
    :param fit: goal views, exploratory run and feature model
    :param reward_kwargs: keyword arguments of :class:`VisualReward` (the paper's configuration
        adds :data:`SIGMOID_CRITIC_REWARD` under them)
    :param observe_bumps: the features end with a bump bit (:class:`VisualGoal`)
    :param algo_kwargs: hyperparameters of the algorithm (for SelfReflectAC, on top of its
        configuration and :data:`SELFREFLECT_PRESET`)
    :param paper_configuration: SelfReflectAC in the paper's configuration
        (:func:`paper_hyperparameters`, sigmoid critic, shifted reward); ``False`` (default): with the
        constructor's defaults, which take the paper's reward mix as it is (behind the barrier the
        paper's configuration never learned: ``docs/history/BENCHMARKS.md``)
    :param actor_step: in the paper's configuration, SelfReflectAC's ``actor_learning_rate`` is
        ``actor_step`` / mean ‖F‖² of the exploration images (unless ``algo_kwargs`` sets it): the
        same effective step as ``actor_learning_rate=50`` on one-hot features
    :param reflection_kwargs: keyword arguments of :class:`SelfReflectionCallback` (default:
        :data:`REFLECTION_PRESET`; ``{}``: the paper's eq. 17); ``None``: no reflection (the ablation)
    :param training_episodes: the paper: 30
    :param cooldown_episodes: the paper: 5
    :param max_episode_steps: the paper: 500
    """

    seed: int = 0
    algo: str = "selfreflect_ac"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    fit: FeatureFit = field(default_factory=FeatureFit)
    reward_kwargs: dict[str, Any] = field(default_factory=dict)
    observe_bumps: bool = False
    algo_kwargs: dict[str, Any] = field(default_factory=dict)
    paper_configuration: bool = False
    actor_step: float = 50.0
    reflection_kwargs: dict[str, Any] | None = field(default_factory=lambda: dict(REFLECTION_PRESET))
    training_episodes: int = 30
    cooldown_episodes: int = 5
    max_episode_steps: int = 500

    def __post_init__(self) -> None:
        if self.algo not in ALGORITHMS:
            raise ValueError(f"algo={self.algo!r} is unknown; expected one of {ALGORITHMS}")
        if self.reflection_kwargs is not None and self.algo != "selfreflect_ac":
            raise ValueError(f"reflection needs SelfReflectAC; use reflection_kwargs=None with algo={self.algo!r}")
        for name in ("training_episodes", "max_episode_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 1")


def protocol_record(index: int, info: dict[str, Any], truncated: bool, **kwargs: Any) -> EpisodeRecord:
    """
    The :class:`EpisodeRecord` of a protocol episode, with the world's ground truth at its end.
    Success is the paper's (:func:`~sb3_selfreflect.common.episodes.episode_success`): home by
    ground truth when the episode ends, before the step cap.

    :param index: episode index, from 0
    :param info: the last step's info
    :param truncated: the episode hit the step cap
    :param kwargs: further fields of :meth:`EpisodeRecord.from_info`
    """
    return EpisodeRecord.from_info(index, info, truncated, keep=GROUND_TRUTH_KEYS, **kwargs)


def show_episode(progress: tqdm, record: EpisodeRecord) -> None:
    """Advance the progress bar by one episode and show how it ended."""
    progress.update(1)
    progress.set_postfix_str(f"last: {record.phase} {record.length} steps, {'home' if record.success else 'not home'}")


class EpisodeRecorder(BaseCallback):
    """
    Keeps the one :class:`EpisodeRecord` of every training episode, with the world's ground truth
    at its end, logs it, and shows it on ``progress``. SelfReflectAC's record of the episode (in its
    ``episode_history``, which its reflection decides by and marks) is that record, the ground
    truth added to it; another algorithm's is built here.

    :param progress: the protocol's progress bar
    """

    def __init__(self, progress: tqdm) -> None:
        super().__init__()
        self.records: list[EpisodeRecord] = []
        self.progress = progress

    def _on_step(self) -> bool:
        if self.locals["dones"][0]:
            info = self.locals["infos"][0]
            if isinstance(self.model, SelfReflectAC):
                record = self.model.episode_history[-1].keep(info, GROUND_TRUTH_KEYS)
            else:
                record = protocol_record(
                    len(self.records),
                    info,
                    truncated=bool(info.get("TimeLimit.truncated", False)),
                    learned=True,
                    end_timestep=self.num_timesteps,
                )
            self.records.append(record)
            show_episode(self.progress, record)
            self.logger.record("protocol/steps", float(record.length))
            self.logger.record("protocol/success", float(record.success))
            self.logger.record("protocol/deep_nrb", float(record.end_info["deep_nrb"]))
        return True


def make_model(
    config: ProtocolConfig, env: gym.Env, features: DeepNRBFeatures, tensorboard_log: str | None
) -> BaseAlgorithm:
    """The algorithm of ``config`` on ``env``, its step sizes suited to ``features``."""
    common: dict[str, Any] = dict(seed=config.seed, tensorboard_log=tensorboard_log, verbose=0)
    if config.algo == "selfreflect_ac":
        kwargs = protocol_hyperparameters(config.training_episodes)
        if config.paper_configuration:  # the paper's settings over the preset (its ε starts at 0.3)
            kwargs = {
                **kwargs,
                **paper_hyperparameters(actor_learning_rate=actor_learning_rate(features, config.actor_step)),
            }
        return make_algorithm("selfreflect_ac", env, **common, **{**kwargs, **config.algo_kwargs})
    return make_algorithm(config.algo, env, **common, **config.algo_kwargs)


def cooldown(
    model: BaseAlgorithm, env: gym.Env, episodes: int, first_index: int, progress: tqdm
) -> list[EpisodeRecord]:
    """The cool-down: ``episodes`` episodes of the greedy policy, with no learning, shown on ``progress``."""
    records = []
    for episode in range(episodes):
        end = greedy_episode(model, env)
        records.append(protocol_record(first_index + episode, end.info, end.truncated, learned=False))
        show_episode(progress, records[-1])
    return records


@torch_threads(1)
def run_protocol(config: ProtocolConfig, out_dir: str | Path, verbose: bool = True) -> dict[str, Any]:
    """
    Run the whole protocol and write its results to ``out_dir``: ``episodes.json`` (per-episode
    records, stage summary, config), ``fig3_steps.png``, ``fig4_parameters.png`` (SelfReflectAC),
    ``features.npz``, ``model.zip`` and TensorBoard logs under ``tensorboard/``. It runs on one torch
    thread: the same records whatever the machine's threads and load, the benchmark's and the
    user's command alike.

    :param config: what to run
    :param out_dir: folder for the results (created)
    :param verbose: show the phases and a progress bar over the episodes (stderr), then print the
        per-episode table and the stage averages
    :return: the JSON document written to ``episodes.json``
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    world_kwargs = {"terminate_on_success": False, **config.env_kwargs}
    world = gym.make("VisualHoming-v0", max_episode_steps=config.max_episode_steps, **world_kwargs)
    world.reset(seed=config.seed)
    assert isinstance(world.unwrapped, VisualHomingEnv)
    if verbose:
        images = config.fit.exploration_images
        print(f"[1/3] goal views, exploratory run ({images} images), feature fit", file=sys.stderr, flush=True)
    features = fit_features(world.unwrapped, config.fit, config.seed)
    features.save(out / "features.npz")
    home_test = fit_home_test(world.unwrapped, config.fit, features)
    prepared = time.perf_counter()

    shift = SIGMOID_CRITIC_REWARD if config.paper_configuration and config.algo == "selfreflect_ac" else {}
    reward = {**shift, **config.reward_kwargs}
    env = Monitor(VisualGoalWrapper(world, features, reward, config.observe_bumps, home_test))
    model = make_model(config, env, features, str(out / "tensorboard"))
    if verbose:
        print(f"[2/3] {config.training_episodes} training episodes, [3/3] cool-down", file=sys.stderr, flush=True)
    total = config.training_episodes + config.cooldown_episodes
    progress = tqdm(total=total, desc="episodes", unit="ep", disable=not verbose, file=sys.stderr)
    recorder = EpisodeRecorder(progress)
    callbacks: list[BaseCallback] = [recorder, StopTrainingOnMaxEpisodes(config.training_episodes)]
    if config.reflection_kwargs is not None:
        callbacks.append(SelfReflectionCallback(**config.reflection_kwargs))
    model.learn(
        config.training_episodes * config.max_episode_steps,
        callback=callbacks,
        log_interval=1,
        tb_log_name=config.algo,
    )
    records = recorder.records
    model.save(out / "model.zip")
    trained = time.perf_counter()
    records += cooldown(model, env, config.cooldown_episodes, len(records), progress)
    progress.close()
    env.close()

    stages = stage_summary(records, config.training_episodes)
    cooled = [r for r in records if not r.learned]
    seconds = dict(preparation=prepared - started, training=trained - prepared, total=time.perf_counter() - started)
    result = dict(
        config=asdict(config),
        records=[r.to_dict() for r in records],
        stages=stages,
        cooldown_success_rate=float(np.mean([r.success for r in cooled])) if cooled else None,
        feature_model=dict(n_features=features.n_features, reconstruction_error=features.reconstruction_error),
        home_threshold=home_test.threshold,
        seconds=seconds,
    )
    write_atomically(out / "episodes.json", json.dumps(result, indent=2))
    figures.save(
        figures.steps_figure(records, stages, title=f"{config.algo}, seed {config.seed}"), out / "fig3_steps.png"
    )
    if isinstance(model, SelfReflectAC):
        figures.save(figures.parameters_figure(model.policy), out / "fig4_parameters.png")
    if verbose:
        print(format_table(records, stages, seconds))
    return result
