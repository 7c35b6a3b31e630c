"""
The calibration of a VisualHoming-v0 world for the paper's protocol, and what its features can
tell, in five measurements (default: the protocol's world, ``VisualHoming-v0`` as registered):

1. the task: the oracle's fewest actions from the start region, and how often a uniformly random
   walk reaches home within 500 steps (and in how many);
2. what the camera sees from the start: the share of start poses whose image shows the home
   poster's red stripes, and a picture (start view, home view, top-down) with ``--picture``;
3. the visual signal: how well DeepNRB separates views of home (within 0.2 m, ±30°) from views
   more than 0.5 m away (AUC), how many far views pass the 0.97 goal threshold, and how many of
   the near misses do (0.45–0.9 m from home, facing the poster within 20°: where a learner that
   stops at the first view passing 0.97 stops short);
4. localisation: can a linear read-out of the feature vector tell where the robot is? Ridge
   regression from features to position on held-out views (R²), and to "behind the barrier or
   not" (accuracy), for the similarities alone and with the pooled codes (``include_codes``);
5. a greedy DeepNRB climber: with a noise-free one-step lookahead of every action, does always
   taking the action that raises DeepNRB most lead home from the start?

    python scripts/diagnose_visual_homing.py --episodes 40 --picture docs/images/protocol_world.png
    python scripts/diagnose_visual_homing.py --world layout=block forward_step=0.25 arena_size=2.4 barrier_gap=0.9
"""

import argparse
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect.envs.homing.visual_homing import VisualHomingEnv, shows_home_poster
from sb3_selfreflect.experiments.protocol import add_goal_view_arguments, goal_view_layout, protocol_world
from sb3_selfreflect.experiments.sweep import positive_int
from sb3_selfreflect.vision.features import DeepNRBFeatures
from sb3_selfreflect.vision.simulated import FeatureFit, explore


def random_walk(world_kwargs: dict[str, Any], episodes: int) -> tuple[list[int], list[int]]:
    """:return: the oracle's steps of each episode's start, and the steps of the walks that got home"""
    env = gym.make("VisualHoming-v0", max_episode_steps=500, **world_kwargs)
    rng = np.random.default_rng(0)
    oracle, arrivals = [], []
    for episode in range(episodes):
        _, info = env.reset(seed=episode)
        oracle.append(info["oracle_steps"])
        for step in range(500):
            _, _, terminated, _, _ = env.step(int(rng.integers(3)))
            if terminated:
                arrivals.append(step + 1)
                break
    env.close()
    return oracle, arrivals


def start_views(world: VisualHomingEnv, n: int) -> tuple[float, np.ndarray]:
    """:return: the share of ``n`` start poses that see the poster, and the first start view"""
    first, seen = None, 0
    for seed in range(n):
        image, _ = world.reset(seed=seed)
        first = image if first is None else first
        seen += shows_home_poster(image)
    assert first is not None
    return seen / n, first


def sample_views(world: VisualHomingEnv, rng: np.random.Generator, n: int, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """
    :param kind: ``"home"`` (within 0.2 m of home, ±30° of its heading), ``"far"`` (anywhere > 0.5 m
        away) or ``"near miss"`` (0.45-0.9 m away, facing the poster within 20°)
    :return: ``n`` camera images from free poses of that kind, and the poses
    """
    hx, hy, hh = world.spec_arena.home
    half = world.spec_arena.size / 2 - world.robot.spec.radius
    poster = (hx, world.spec_arena.size / 2)
    views, poses = [], []
    while len(views) < n:
        if kind == "far":
            pose = (*rng.uniform(-half, half, 2), rng.uniform(-np.pi, np.pi))
            if np.hypot(pose[0] - hx, pose[1] - hy) < 0.5:
                continue
        else:
            r, a = rng.uniform(*((0, 0.2) if kind == "home" else (0.45, 0.9))), rng.uniform(0, 2 * np.pi)
            x, y = hx + r * np.cos(a), hy + r * np.sin(a)
            if kind == "home":
                pose = (x, y, hh + np.deg2rad(rng.uniform(-30, 30)))
            else:
                pose = (x, y, np.arctan2(poster[1] - y, poster[0] - x) + np.deg2rad(rng.uniform(-20, 20)))
        if not world.robot.place(*pose):
            views.append(world.camera())
            poses.append(pose)
    return np.stack(views), np.array(poses)


def ridge_probe(train: np.ndarray, targets: np.ndarray, test: np.ndarray, l2: float = 1.0) -> np.ndarray:
    """Ridge regression from features (with a bias) to targets, fitted on ``train``, applied to ``test``."""
    mean = train.mean(axis=0)
    a, b = train - mean, test - mean
    weights = np.linalg.solve(a.T @ a + l2 * np.eye(a.shape[1]), a.T @ (targets - targets.mean(axis=0)))
    return b @ weights + targets.mean(axis=0)


def localisation(
    features: DeepNRBFeatures, views: np.ndarray, poses: np.ndarray, barrier_y: float
) -> tuple[float, float]:
    """:return: held-out R² of (x, y) and accuracy of "behind the barrier" from a linear read-out"""
    f = features.features(views).astype(np.float64)
    n = len(f) * 2 // 3
    behind = (poses[:, 1] < barrier_y).astype(np.float64)[:, None]
    xy = ridge_probe(f[:n], poses[:n, :2], f[n:])
    r2 = 1.0 - ((xy - poses[n:, :2]) ** 2).sum() / ((poses[n:, :2] - poses[n:, :2].mean(axis=0)) ** 2).sum()
    side = ridge_probe(f[:n], behind[:n], f[n:])
    return float(r2), float(((side > 0.5) == (behind[n:] > 0.5)).mean())


def greedy_climber(world: VisualHomingEnv, features: DeepNRBFeatures, episodes: int) -> list[tuple[int, bool, float]]:
    """:return: (steps, truly home, path distance left) of each climb from the start, 150 steps at most"""
    results = []
    for episode in range(episodes):
        _, info = world.reset(seed=200 + episode)
        steps = 0
        while steps < 150:
            steps += 1
            pose = world.robot.pose.copy()
            scores = []
            for action in range(3):
                bumped, _, _ = world.robot.move(*world.motion.displacement(action))
                scores.append(features.deep_nrb(world.camera())[0] - (0.05 if bumped else 0.0))
                world.robot.place(*pose)
            _, _, _, _, info = world.step(int(np.argmax(scores)))
            if features.deep_nrb(world.camera())[0] >= 0.97:
                break
        results.append((steps, bool(info["is_success"]), round(info["distance_to_home"], 2)))
    return results


def picture(world: VisualHomingEnv, start_view: np.ndarray, path: Path) -> None:
    """Save the start view, the view at home and the top-down map side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    home_view = world.goal_views(1)[0]
    world.reset(seed=0)
    panels = [(start_view, "camera at the start"), (home_view, "camera at home"), (world.top_down(), "the world")]
    figure, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for axis, (image, title) in zip(axes, panels):
        axis.imshow(image)
        axis.set_title(title)
        axis.axis("off")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=90)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=positive_int, default=40, help="random-walk episodes")
    parser.add_argument(
        "--world", nargs="*", default=[], help="VisualHoming-v0 KEY=VALUE overrides of the protocol's world"
    )
    parser.add_argument("--picture", type=Path, default=None, help="save the start view, home view and map here")
    parser.add_argument(
        "--goal-view-spread",
        type=float,
        nargs="*",
        default=[FeatureFit().goal_view_spread],
        help="degrees, each measured",
    )
    add_goal_view_arguments(parser)
    args = parser.parse_args()
    print(f"command: python {' '.join(sys.argv)}")
    world_kwargs = protocol_world(args.world)
    print(f"world: {world_kwargs}")

    oracle, arrivals = random_walk(world_kwargs, args.episodes)
    print(f"\n1. oracle actions from the start: median {np.median(oracle):.0f} (min {min(oracle)}, max {max(oracle)})")
    print(
        f"   random walk, 500 steps: home in {len(arrivals) / args.episodes:.0%} of {args.episodes} episodes"
        f" (median steps {np.median(arrivals) if arrivals else None})"
    )

    world_env = gym.make("VisualHoming-v0", terminate_on_success=False, **world_kwargs)
    world_env.reset(seed=0)
    world = world_env.unwrapped
    assert isinstance(world, VisualHomingEnv)
    seen, start_view = start_views(world, 20)
    print(f"\n2. the home poster is in view from {seen:.0%} of 20 start poses")
    if args.picture is not None:
        picture(world, start_view, args.picture)
        print(f"   picture: {args.picture}")

    fit = FeatureFit(**goal_view_layout(args))
    rng = np.random.default_rng(0)
    images, _ = explore(world, fit.exploration_images, rng, fit.exploration_walk)
    home, _ = sample_views(world, rng, 100, "home")
    far, _ = sample_views(world, rng, 400, "far")
    misses, _ = sample_views(world, rng, 300, "near miss")
    probe_views, probe_poses = sample_views(world, rng, 600, "far")
    barriers = [world.spec_arena.blocks[i].center[1] for i in world.spec_arena.barriers]
    barrier_y = min(barriers) if barriers else 0.0
    print("\n3-4. DeepNRB (home views within 0.2 m, ±30°, against views > 0.5 m away, and near misses) and")
    print(
        f"   linear read-outs of the features (position R², behind y = {barrier_y:.2f} or not, "
        "held-out thirds of 600 views)"
    )
    fitted = {}
    for spread in args.goal_view_spread:
        goal = world.goal_views(fit.n_goal_views, spread, fit.goal_view_distances)
        for label, kwargs in (("similarities", {}), ("similarities + pooled codes", dict(include_codes=True))):
            features = DeepNRBFeatures(**kwargs).fit(images, goal)
            fitted.setdefault(spread, features)
            nrb_home, nrb_far = features.deep_nrb(home), features.deep_nrb(far)
            auc = float((nrb_home[:, None] > nrb_far[None]).mean())
            r2, side = localisation(features, probe_views, probe_poses, barrier_y)
            print(
                f"   goal views over {spread:.0f}°, {label:28s} ({features.n_features} features): AUC {auc:.3f}; "
                f"home views ≥ 0.97 {(nrb_home >= 0.97).mean():.0%}; far views ≥ 0.97 {(nrb_far >= 0.97).mean():.2%}; "
                f"near misses ≥ 0.97 {(features.deep_nrb(misses) >= 0.97).mean():.0%}; "
                f"position R² {r2:.2f}; behind-the-barrier accuracy {side:.0%}"
            )
    results = greedy_climber(world, fitted[args.goal_view_spread[0]], 6)
    print(f"\n5. greedy DeepNRB climber from the start, 150 steps: home {sum(r[1] for r in results)} of {len(results)}")
    print(f"   (steps, truly home, path distance left) {results}")


if __name__ == "__main__":
    main()
