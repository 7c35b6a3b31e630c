"""
The paper's experiment (§III) in simulation: goal identification, one exploratory run, fitting the
deep features, 30 training episodes with self-reflection, 5 cool-down episodes without learning.
"""

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, StopTrainingOnMaxEpisodes
from stable_baselines3.common.monitor import Monitor

import envs  # noqa: F401  (registers VisualHoming-v0)
from envs.visual_homing import VisualHomingEnv
from sb3_selfreflect import figures
from sb3_selfreflect.reflection import SelfReflectionCallback
from sb3_selfreflect.selfreflect_ac import SelfReflectAC
from sb3_selfreflect.visual_features import DeepNRBFeatures
from sb3_selfreflect.visual_goal import VisualGoalWrapper

ALGORITHMS: tuple[str, ...] = ("selfreflect_ac", "a2c", "ppo")
# Paper's stages (Fig. 3): before any reflection, with reflection, cool-down.
STAGE_NAMES = ("stage 1: episodes 1-9", "stage 2: episodes 10-30", "stage 3: cool-down 31-35")

# The world of the experiment: "home" means near home *and* facing the poster, as the goal views do.
# No barrier and 0.12 m steps (about the paper's 13 steps home): behind a barrier nothing learns
# in 30 episodes (docs/PROTOCOL.md).
PROTOCOL_WORLD: dict[str, Any] = dict(layout="open", forward_step=0.12, goal_radius=0.4, goal_heading_tolerance=30.0)
SELFREFLECT_DEFAULTS: dict[str, Any] = dict(
    learning_rate=0.5,
    gamma=0.9,
    trace_mode="conjugate",
    lambda_max=0.9,
    exploration_initial_eps=0.3,
    exploration_final_eps=0.05,
    exploration_fraction=0.5,
    success_key=None,
)


def protocol_world(overrides: list[str] | None = None) -> dict[str, Any]:
    """
    The protocol's world with ``KEY=VALUE`` overrides from a command line, values read as YAML.

    :param overrides: e.g. ``["layout=block", "forward_step=0.25"]``
    :return: keyword arguments of ``VisualHoming-v0``
    """
    world = dict(PROTOCOL_WORLD)
    for item in overrides or []:
        key, sep, value = item.partition("=")
        if not sep or not key.isidentifier():
            raise ValueError(f"world override {item!r} is not KEY=VALUE (e.g. layout=block)")
        world[key] = yaml.safe_load(value)
    return world


@dataclass
class ProtocolConfig:
    """
    One run of the protocol.

    :param seed: seeds the world, the exploration, the features and the agent
    :param algo: ``"selfreflect_ac"``, or ``"a2c"``/``"ppo"`` (SB3, same features and episodes)
    :param env_kwargs: keyword arguments of ``VisualHoming-v0``
    :param n_goal_views: snapshots of home per distance
    :param goal_view_spread: degrees between the first and the last goal view
    :param goal_view_distances: metres behind home of each set of goal views
    :param exploration_images: images of the exploratory run
    :param exploration_walk: steps of random walk from each place the robot is put down
    :param feature_kwargs: keyword arguments of :class:`DeepNRBFeatures`
    :param reward_kwargs: keyword arguments of :class:`VisualReward`
    :param algo_kwargs: hyperparameters of the algorithm (for SelfReflectAC, on top of
        :data:`SELFREFLECT_DEFAULTS`)
    :param actor_step: SelfReflectAC's ``actor_learning_rate`` is ``actor_step`` / mean ‖F‖² of the
        exploration images (unless ``algo_kwargs`` sets it): the same effective step as
        ``actor_learning_rate=50`` on one-hot features
    :param reflection_kwargs: keyword arguments of :class:`SelfReflectionCallback`; ``None``: no
        reflection (the ablation)
    :param training_episodes: the paper: 30
    :param cooldown_episodes: the paper: 5
    :param max_episode_steps: the paper: 500
    """

    seed: int = 0
    algo: str = "selfreflect_ac"
    env_kwargs: dict[str, Any] = field(default_factory=lambda: dict(PROTOCOL_WORLD))
    n_goal_views: int = 5
    goal_view_spread: float = 60.0
    goal_view_distances: tuple[float, ...] = (-0.1, 0.0, 0.15)
    exploration_images: int = 400
    exploration_walk: int = 20
    feature_kwargs: dict[str, Any] = field(default_factory=dict)
    reward_kwargs: dict[str, Any] = field(default_factory=dict)
    algo_kwargs: dict[str, Any] = field(default_factory=dict)
    actor_step: float = 50.0
    reflection_kwargs: dict[str, Any] | None = field(default_factory=dict)
    training_episodes: int = 30
    cooldown_episodes: int = 5
    max_episode_steps: int = 500

    def __post_init__(self) -> None:
        if self.algo not in ALGORITHMS:
            raise ValueError(f"algo={self.algo!r} is unknown; expected one of {ALGORITHMS}")
        if self.reflection_kwargs is not None and self.algo != "selfreflect_ac":
            raise ValueError(f"reflection needs SelfReflectAC; use reflection_kwargs=None with algo={self.algo!r}")
        for name in ("n_goal_views", "exploration_images", "training_episodes", "max_episode_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 1")


def explore(
    world: VisualHomingEnv, n_images: int, rng: np.random.Generator, walk: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """
    The exploratory run: random actions (forward more often than turns, a turn after a bump),
    the robot being put down at a random free place every ``walk`` steps, as a person would carry
    it around so that the images cover the whole arena.

    :param world: the simulated world
    :param n_images: images to collect
    :param rng: random generator
    :param walk: steps between two placements
    :return: the images, (n_images, H, W, 3) uint8, and the poses they were taken at, (n_images, 3)
    """
    half = world.spec_arena.size / 2 - world.robot.spec.radius
    images: list[np.ndarray] = []
    poses: list[np.ndarray] = []
    while len(images) < n_images:
        x, y, heading = rng.uniform(-half, half), rng.uniform(-half, half), rng.uniform(-np.pi, np.pi)
        if world.robot.place(x, y, heading):
            continue
        image, info = world.reset(options={"pose": (x, y, heading)})
        images.append(image)
        poses.append(world.robot.pose.copy())
        for _ in range(walk - 1):
            if len(images) == n_images:
                break
            bumped = info["collided"]
            action = int(rng.integers(1, 3)) if bumped or rng.random() > 0.6 else 0
            before = world.robot.pose.copy()
            image, _, _, _, info = world.step(action)
            if not np.array_equal(world.robot.pose, before):  # a blocked step shows nothing new
                images.append(image)
                poses.append(world.robot.pose.copy())
    return np.stack(images), np.stack(poses)


def fit_features(world: VisualHomingEnv, config: ProtocolConfig) -> DeepNRBFeatures:
    """
    Goal identification, the exploratory run and the feature model, in the simulated world.

    :param world: the simulated world
    :param config: its ``seed``, goal-view, exploration and ``feature_kwargs`` settings
    :return: the fitted features
    """
    goal_views = world.goal_views(config.n_goal_views, config.goal_view_spread, tuple(config.goal_view_distances))
    rng = np.random.default_rng(config.seed)
    images, _ = explore(world, config.exploration_images, rng, config.exploration_walk)
    return DeepNRBFeatures(**{"seed": config.seed, **config.feature_kwargs}).fit(images, goal_views)


class SimulatedVisualGoalWrapper(VisualGoalWrapper):
    """
    :class:`VisualGoalWrapper` for a simulated VisualHoming world that loads its feature model
    from ``features``, or first fits it (:func:`fit_features`) and saves it there. For rl-zoo3 YAML
    (``env_wrapper``), where nothing else would prepare the file.

    :param env: a VisualHoming-v0 environment
    :param features: path of the ``.npz`` feature model
    :param reward: keyword arguments of :class:`VisualReward`
    :param seed: seed of the fitting
    :param fit_kwargs: goal-view, exploration and ``feature_kwargs`` fields of :class:`ProtocolConfig`
    """

    def __init__(
        self,
        env: gym.Env,
        features: str,
        reward: dict[str, float] | None = None,
        seed: int = 0,
        **fit_kwargs: Any,
    ) -> None:
        path = Path(features)
        if not path.exists():
            model = fit_features(env.unwrapped, ProtocolConfig(seed=seed, **fit_kwargs))
            path.parent.mkdir(parents=True, exist_ok=True)
            model.save(path)
        super().__init__(env, str(path), reward)


class EpisodeRecorder(BaseCallback):
    """Keeps the end-of-episode ground truth of every training episode and logs it."""

    def __init__(self) -> None:
        super().__init__()
        self.records: list[dict[str, Any]] = []

    def _on_step(self) -> bool:
        if self.locals["dones"][0]:
            record = episode_record(self.locals["infos"][0], len(self.records) + 1, "train")
            self.records.append(record)
            for key in ("steps", "success", "deep_nrb"):
                self.logger.record(f"protocol/{key}", float(record[key]))
        return True


def episode_record(info: dict[str, Any], episode: int, phase: str) -> dict[str, Any]:
    """The record of one finished episode, from its last ``info`` (Monitor's ``episode`` entry included)."""
    return dict(
        episode=episode,
        phase=phase,
        steps=int(info["episode"]["l"]),
        episode_return=float(info["episode"]["r"]),
        success=bool(info["is_success"]),
        visual_home=bool(info["visual_home"]),
        orientation_ok=bool(info["orientation_ok"]),
        deep_nrb=float(info["deep_nrb"]),
        distance_to_home=float(info["distance_to_home"]),
        final_pose=[round(float(v), 3) for v in info["pose"]],
        oracle_steps=info["oracle_steps"],
        decision=None,
    )


def actor_learning_rate(features: DeepNRBFeatures, actor_step: float = 50.0) -> float:
    """
    SelfReflectAC's α_θ for these features: ``actor_step`` / mean ‖F‖², the effective step of
    ``actor_learning_rate=actor_step`` on one-hot features (``docs/ALGORITHM.md``, "Scales").
    """
    return actor_step / features.mean_square_norm


def make_model(
    config: ProtocolConfig, env: gym.Env, features: DeepNRBFeatures, tensorboard_log: str | None
) -> BaseAlgorithm:
    """The algorithm of ``config`` on ``env``, its step sizes suited to ``features``."""
    common = dict(seed=config.seed, tensorboard_log=tensorboard_log, verbose=0)
    if config.algo == "selfreflect_ac":
        kwargs = {**SELFREFLECT_DEFAULTS, "actor_learning_rate": actor_learning_rate(features, config.actor_step)}
        return SelfReflectAC("BlendedPolicy", env, **common, **{**kwargs, **config.algo_kwargs})
    algorithm = {"a2c": A2C, "ppo": PPO}[config.algo]
    return algorithm("MlpPolicy", env, device="cpu", **common, **config.algo_kwargs)


def stage_summary(records: list[dict[str, Any]], training_episodes: int) -> list[dict[str, Any]]:
    """Average steps of the paper's three stages (the first two scale with ``training_episodes``)."""
    split = max(1, round(training_episodes * 9 / 30))
    bounds = [(1, split), (split + 1, training_episodes), (training_episodes + 1, len(records))]
    stages = []
    for name, (first, last) in zip(STAGE_NAMES, bounds):
        chosen = [r for r in records if first <= r["episode"] <= last]
        if chosen:
            stages.append(
                dict(
                    name=name,
                    first=first,
                    last=last,
                    mean_steps=float(np.mean([r["steps"] for r in chosen])),
                    success_rate=float(np.mean([r["success"] for r in chosen])),
                )
            )
    return stages


def run_protocol(config: ProtocolConfig, out_dir: str | Path, verbose: bool = True) -> dict[str, Any]:
    """
    Run the whole protocol and write its results to ``out_dir``: ``episodes.json`` (per-episode
    records, stage summary, config), ``fig3_steps.png``, ``fig4_parameters.png`` (SelfReflectAC),
    ``features.npz``, ``model.zip`` and TensorBoard logs under ``tensorboard/``.

    :param config: what to run
    :param out_dir: folder for the results (created)
    :param verbose: print the per-episode table and the stage averages
    :return: the JSON document written to ``episodes.json``
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    world_kwargs = {"terminate_on_success": False, **config.env_kwargs}
    world = gym.make("VisualHoming-v0", max_episode_steps=config.max_episode_steps, **world_kwargs)
    world.reset(seed=config.seed)
    features = fit_features(world.unwrapped, config)
    features.save(out / "features.npz")
    prepared = time.perf_counter()

    env = Monitor(VisualGoalWrapper(world, features, config.reward_kwargs))
    model = make_model(config, env, features, str(out / "tensorboard"))
    recorder = EpisodeRecorder()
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
    if isinstance(model, SelfReflectAC):
        for record, episode in zip(records, model.episode_history):
            record["decision"] = episode.decision
    model.save(out / "model.zip")
    trained = time.perf_counter()

    for episode in range(config.cooldown_episodes):
        observation, info = env.reset()
        done = False
        while not done:
            action, _ = model.predict(observation, deterministic=True)
            observation, _, terminated, truncated, info = env.step(int(action))
            done = terminated or truncated
        records.append(episode_record(info, config.training_episodes + episode + 1, "cooldown"))
    env.close()

    stages = stage_summary(records, config.training_episodes)
    cooldown = [r for r in records if r["phase"] == "cooldown"]
    result = dict(
        config=asdict(config),
        records=records,
        stages=stages,
        cooldown_success_rate=float(np.mean([r["success"] for r in cooldown])) if cooldown else None,
        feature_model=dict(n_features=features.n_features, reconstruction_error=features.reconstruction_error),
        seconds=dict(preparation=prepared - started, training=trained - prepared, total=time.perf_counter() - started),
    )
    (out / "episodes.json").write_text(json.dumps(result, indent=2))
    figures.save(
        figures.steps_figure(records, stages, title=f"{config.algo}, seed {config.seed}"), out / "fig3_steps.png"
    )
    if isinstance(model, SelfReflectAC):
        figures.save(figures.parameters_figure(model.policy), out / "fig4_parameters.png")
    if verbose:
        print(format_table(result))
    return result


def format_table(result: dict[str, Any]) -> str:
    """The per-episode table and the stage averages, as the paper reports them."""
    lines = [f"{'ep':>3} {'phase':9} {'steps':>5} {'home':>5} {'oriented':>8} {'DeepNRB':>7} {'oracle':>6}  decision"]
    for r in result["records"]:
        lines.append(
            f"{r['episode']:>3} {r['phase']:9} {r['steps']:>5} {'yes' if r['success'] else 'no':>5} "
            f"{'yes' if r['orientation_ok'] else 'no':>8} {r['deep_nrb']:7.3f} {r['oracle_steps']!s:>6}  "
            f"{r['decision'] or ''}"
        )
    lines.append("")
    for stage in result["stages"]:
        lines.append(f"{stage['name']:26s} mean steps {stage['mean_steps']:6.1f}   home {stage['success_rate']:.0%}")
    seconds = result["seconds"]
    lines.append(
        f"time: {seconds['total']:.0f} s "
        f"({seconds['preparation']:.0f} s features, {seconds['training']:.0f} s training)"
    )
    return "\n".join(lines)
