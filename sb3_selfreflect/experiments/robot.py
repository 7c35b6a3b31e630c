"""
The paper's protocol on the real robot (or its twin): goal views, an exploratory run, the
feature model, then training. Each stage saves a file the next one loads.

    sb3-selfreflect twin --nxt-port 2727 --camera-port 8000
    sb3-selfreflect robot goal-views --out goal_views.npz  ...
    sb3-selfreflect robot home-views --out home_views.npz ...
    sb3-selfreflect robot near-misses --places 8 --out near_misses.npz ...
    sb3-selfreflect robot explore --steps 300 --out exploration.npz ...
    sb3-selfreflect robot fit-features --goal-views goal_views.npz --exploration exploration.npz --out features.npz \
        --home-views home_views.npz --near-misses near_misses.npz --home-test home_test.npz
    sb3-selfreflect robot train --features features.npz --home-test home_test.npz --episodes 30 --out runs/robot ...

``home-views`` asks the operator to put the robot at each place of the home test's snapshots
(:data:`~sb3_selfreflect.vision.home_test.HOME_VIEWS`: in front of home and beside it, facing
the poster) and turns through views there as at home; ``near-misses`` does the same at a few
places just outside home (0.4-0.7 m away); ``fit-features`` then calibrates the home test on
them (:mod:`sb3_selfreflect.vision.home_test`).
"""

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import StopTrainingOnMaxEpisodes

from sb3_selfreflect.common.checkpoints import AtomicCheckpointCallback, write_atomically
from sb3_selfreflect.envs.actions import exploration_action
from sb3_selfreflect.envs.homing.reflex import Reflex
from sb3_selfreflect.envs.nxt.link import NXTLink
from sb3_selfreflect.envs.nxt.robot import BUMP_SENSORS, ActionSpec, NXTRobotVecEnv, RobotReflex
from sb3_selfreflect.experiments.protocol import REFLECTION_PRESET, protocol_hyperparameters
from sb3_selfreflect.selfreflect_ac import SelfReflectAC, SelfReflectionCallback
from sb3_selfreflect.vision.features import DeepNRBFeatures
from sb3_selfreflect.vision.home_test import HOME_VIEWS, HomeTest, ViewPlaces
from sb3_selfreflect.vision.visual_goal import VisualGoal

# A small turn in place, for the goal views (~10° on an NXT base: 22 degrees each wheel).
GOAL_VIEW_TURN = ActionSpec(-40, 40, degrees=22)


def record_goal_views(env: NXTRobotVecEnv, n: int = 5, turn: ActionSpec = GOAL_VIEW_TURN) -> np.ndarray:
    """
    Goal identification: the robot stands at home facing it; it turns right (n − 1)/2 small
    steps, then takes a view after each small step left.

    :return: (n, H, W, 3) uint8
    """
    right = ActionSpec(turn.right, turn.left, turn.seconds, turn.degrees)
    for _ in range((n - 1) // 2):
        env.act_spec(right)
    views = [env.frame()]
    for _ in range(n - 1):
        views.append(env.act_spec(turn))
    env.link.stop()
    return np.stack(views)


def record_at_places(
    env: NXTRobotVecEnv, prompts: list[str], n: int, wait: Callable[[str], object] = input, settle: float = 0.5
) -> np.ndarray:
    """
    Views at places the operator puts the robot at: for each prompt, the operator puts it there
    and it takes ``n`` views as at home (:func:`record_goal_views`).

    :param prompts: what to tell the operator for each place
    :param wait: shows the operator what to do and returns when the robot stands there (a prompt
        on the terminal)
    :param settle: seconds to wait after that, so that no frame taken before the robot stood there
        (still on its way from the camera) is kept
    :return: (len(prompts) * n, H, W, 3) uint8
    """
    views = []
    for prompt in prompts:
        wait(prompt + ", then press Enter ")
        time.sleep(settle)
        views.append(record_goal_views(env, n))
    return np.concatenate(views)


def near_miss_prompts(places: int) -> list[str]:
    """:return: the operator's prompts for ``places`` near-miss places just outside home"""
    return [
        f"near miss {place + 1} of {places}: put the robot 0.4-0.7 m from home, facing the poster "
        "(each place on another side of home)"
        for place in range(places)
    ]


def home_view_prompts(views: tuple[ViewPlaces, ...] = HOME_VIEWS) -> list[str]:
    """:return: the operator's prompts for the places of the home test's snapshots, each place once"""
    places = list(dict.fromkeys(place for group in views for place in group.places))
    return [
        f"home view {index + 1} of {len(places)}: put the robot {abs(left):.2f} m to the "
        f"{'left' if left >= 0 else 'right'} of home and {ahead:.2f} m ahead of it (toward the poster), "
        "facing the poster"
        for index, (left, ahead) in enumerate(places)
    ]


def record_exploration(env: NXTRobotVecEnv, steps: int, seed: int = 0) -> np.ndarray:
    """
    The exploratory run: the exploration walk (:func:`sb3_selfreflect.envs.actions.exploration_action`).

    :return: (steps + 1, H, W, 3) uint8
    """
    rng = np.random.default_rng(seed)
    images = [env.frame()]
    for _ in range(steps):
        images.append(env.act(exploration_action(rng)))
    env.link.stop()
    return np.stack(images)


def train_on_robot(env: NXTRobotVecEnv, episodes: int, out: Path, seed: int = 0, **hyperparameters) -> SelfReflectAC:
    """
    SelfReflectAC with self-reflection on the robot, the model saved atomically after every
    episode to ``out/model.zip`` (a crash keeps the last complete one).
    """
    out.mkdir(parents=True, exist_ok=True)
    model = SelfReflectAC(
        "BlendedPolicy",
        env,
        seed=seed,
        tensorboard_log=str(out / "tensorboard"),
        **hyperparameters,
    )
    callbacks = [
        SelfReflectionCallback(**REFLECTION_PRESET),
        StopTrainingOnMaxEpisodes(episodes),
        AtomicCheckpointCallback(out / "model.zip"),
    ]
    model.learn(episodes * env.max_episode_steps, callback=callbacks, log_interval=1)
    history = [episode.to_dict() for episode in model.episode_history]
    write_atomically(out / "episodes.json", json.dumps(history, indent=2))
    return model


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sb3-selfreflect robot", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    stages = parser.add_subparsers(dest="stage", required=True)
    for name in ("goal-views", "home-views", "near-misses", "explore", "train"):
        stage = stages.add_parser(name)
        stage.add_argument("--camera-url", required=True, help="e.g. http://raspberrypi.local:8000/stream.mjpg")
        stage.add_argument("--backend", action="append", help="nxt-python backend: usb, bluetooth, socket (repeatable)")
        stage.add_argument("--server-host", default=None, help="nxt-server host (socket backend)")
        stage.add_argument("--server-port", type=int, default=None, help="nxt-server port (socket backend)")
        stage.add_argument("--name", default=None, help="brick name to pick")
        stage.add_argument("--time-scale", type=float, default=1.0, help="robot seconds per second (a fast twin: > 1)")
        stage.add_argument("--reset-wait", choices=("touch", "enter", "none"), default="touch")
        stage.add_argument(
            "--reflex",
            choices=(*BUMP_SENSORS, "none"),
            default="touch",
            help="what sets off the reflex (back off 5 cm, turn 90 degrees): a front bumper or the ultrasonic",
        )
        stage.add_argument("--reflex-port", type=int, default=None, help="its port (default: touch 2, ultrasonic 4)")
        stage.add_argument("--reflex-threshold-cm", type=int, default=8, help="ultrasonic: a bump at or below this")
        stage.add_argument(
            "--reflex-side",
            choices=("random", "freer"),
            default="random",
            help="which way it turns: a coin, or the side the ultrasonic on port 4 reads farther",
        )
        stage.add_argument("--seed", type=int, default=0)
    stages.choices["goal-views"].add_argument("--n", type=int, default=5, help="number of views")
    stages.choices["goal-views"].add_argument("--out", type=Path, required=True)
    home = stages.choices["home-views"]
    home.add_argument("--places", type=int, default=None, help="the first N places of the home views (default: all)")
    home.add_argument("--n", type=int, default=9, help="views at each place (the small turn: ~80 degrees in all)")
    home.add_argument("--out", type=Path, required=True)
    near = stages.choices["near-misses"]
    near.add_argument("--places", type=int, default=8, help="places just outside home the operator puts it at")
    near.add_argument("--n", type=int, default=3, help="views at each place")
    near.add_argument("--out", type=Path, required=True)
    stages.choices["explore"].add_argument("--steps", type=int, default=300)
    stages.choices["explore"].add_argument("--out", type=Path, required=True)
    train = stages.choices["train"]
    train.add_argument("--features", type=Path, required=True)
    train.add_argument(
        "--home-test", type=Path, default=None, help="fit-features' calibrated home test (default: DeepNRB 0.97)"
    )
    train.add_argument("--episodes", type=int, default=30)
    train.add_argument("--max-episode-steps", type=int, default=500)
    train.add_argument("--out", type=Path, required=True, help="folder: model.zip, episodes.json, log/, tensorboard/")
    fit = stages.add_parser("fit-features")
    fit.add_argument("--goal-views", type=Path, required=True)
    fit.add_argument("--exploration", type=Path, required=True)
    fit.add_argument("--out", type=Path, required=True)
    fit.add_argument("--near-misses", type=Path, default=None, help="near-misses' views: calibrate the home test")
    fit.add_argument("--home-views", type=Path, default=None, help="the home test's views of home (with --near-misses)")
    fit.add_argument("--home-test", type=Path, default=None, help="where to write the calibrated home test (.npz)")
    fit.add_argument("--seed", type=int, default=0)
    return parser


def _env(args: argparse.Namespace, **kwargs) -> NXTRobotVecEnv:
    find = {
        key: value
        for key, value in (("server_host", args.server_host), ("server_port", args.server_port), ("name", args.name))
        if value is not None
    }
    backends = args.backend or (["socket"] if "server_port" in find else ["usb", "bluetooth"])
    link = NXTLink(backends, find)
    reflex = None
    if args.reflex != "none":
        port = args.reflex_port or {"touch": 2, "ultrasonic": 4}[args.reflex]
        reflex = RobotReflex(
            Reflex(side=args.reflex_side), sensor=args.reflex, port=port, threshold_cm=args.reflex_threshold_cm
        )
    return NXTRobotVecEnv(
        args.camera_url, link, time_scale=args.time_scale, reset_wait=args.reset_wait, reflex=reflex, **kwargs
    )


def main(argv: list[str]) -> None:
    """Run one stage of the robot protocol."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.stage == "fit-features":
        if (args.near_misses is None) != (args.home_test is None):
            parser.error("--near-misses and --home-test go together: the views to calibrate on, the file to write")
        if args.home_views is not None and args.near_misses is None:
            parser.error("--home-views needs --near-misses: the test's threshold is calibrated on them")
        goal = np.load(args.goal_views)["images"]
        images = np.load(args.exploration)["images"]
        features = DeepNRBFeatures(seed=args.seed).fit(images, goal)
        print(f"feature model: {features.save(args.out)}")
        if args.near_misses is not None:
            home_views = None if args.home_views is None else np.load(args.home_views)["images"]
            test = HomeTest.calibrate(features, np.load(args.near_misses)["images"], home_views)
            print(f"home test: {test}: {test.save(args.home_test)}")
        return
    if args.stage == "train":
        features = DeepNRBFeatures.load(args.features)
        home = HomeTest.load(args.home_test) if args.home_test is not None else HomeTest()
        goal = VisualGoal(features, home_test=home)
        env = _env(args, goal=goal, max_episode_steps=args.max_episode_steps, log_dir=str(args.out / "log"))
        try:
            train_on_robot(
                env,
                args.episodes,
                args.out,
                seed=args.seed,
                # The protocol's SelfReflectAC, on the paper's reward mix (VisualGoal's default).
                **protocol_hyperparameters(args.episodes),
            )
        finally:
            env.close()
        print(
            f"model: {args.out / 'model.zip'}; records: {args.out / 'episodes.json'}; transitions: {args.out / 'log'}"
        )
        return
    env = _env(args)
    try:
        if args.stage == "goal-views":
            images = record_goal_views(env, args.n)
        elif args.stage == "home-views":
            images = record_at_places(env, home_view_prompts()[: args.places], args.n)
        elif args.stage == "near-misses":
            images = record_at_places(env, near_miss_prompts(args.places), args.n)
        else:
            images = record_exploration(env, args.steps, args.seed)
    finally:
        env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, images=images)
    print(f"{len(images)} images: {args.out}")
