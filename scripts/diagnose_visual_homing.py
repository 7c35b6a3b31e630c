"""
Why the paper's protocol is hard in VisualHoming-v0 behind a barrier (``layout="block"``, 0.25 m
steps), in three measurements:

1. exploration: how often a uniformly random walk reaches home (position within the goal
   radius, heading within 30°) in a 500-step episode, per layout (robot kinematics only);
2. the visual signal: how well DeepNRB separates views of home from views elsewhere, and how
   many views far from home pass the 0.97 goal threshold, for σ from the data's median distance
   and for the calibrated σ, with goal views at home only or at three distances;
3. a greedy DeepNRB climber: with a noise-free one-step lookahead of every action, does always
   taking the action that raises DeepNRB most lead home?

    python scripts/diagnose_visual_homing.py --episodes 40
"""

import argparse
import sys

import gymnasium as gym
import numpy as np

import envs  # noqa: F401  (registers the ids)
from envs.arena import build_arena, make_arena
from envs.bullet import direct_client
from envs.diff_drive import DiffDriveRobot
from sb3_selfreflect.vision.features import DeepNRBFeatures
from sb3_selfreflect.vision.simulated import explore

# The world these measurements explain: the short barrier and the robot's default 0.25 m steps.
BARRIER_WORLD = dict(layout="block", forward_step=0.25, goal_radius=0.4, goal_heading_tolerance=30.0)


def random_walk_success(layout: str, episodes: int, radius: float, tolerance: float) -> tuple[float, float | None]:
    client = direct_client()
    spec = make_arena(layout)
    build_arena(client, spec)
    robot = DiffDriveRobot(client)
    rng = np.random.default_rng(0)
    hits = []
    home = np.array(spec.home)
    for _ in range(episodes):
        x, y, heading = spec.start
        robot.place(
            x + rng.uniform(-0.05, 0.05), y + rng.uniform(-0.05, 0.05), heading + np.deg2rad(rng.uniform(-10, 10))
        )
        for step in range(500):
            action = rng.integers(3)
            if action == 0:
                robot.move(0.25 * (1 + 0.05 * rng.standard_normal()), np.deg2rad(2) * rng.standard_normal())
            else:
                robot.move(0.0, (1 if action == 1 else -1) * np.deg2rad(45) * (1 + 0.1 * rng.standard_normal()))
            off = abs((robot.pose[2] - home[2] + np.pi) % (2 * np.pi) - np.pi)
            if np.hypot(*(robot.pose[:2] - home[:2])) <= radius and off <= np.deg2rad(tolerance):
                hits.append(step + 1)
                break
    client.disconnect()
    return len(hits) / episodes, float(np.median(hits)) if hits else None


def sample_views(world, rng, n: int, near: bool) -> np.ndarray:
    hx, hy, hh = world.spec_arena.home
    views = []
    while len(views) < n:
        if near:
            r, a = rng.uniform(0, 0.2), rng.uniform(0, 2 * np.pi)
            pose = (hx + r * np.cos(a), hy + r * np.sin(a), hh + np.deg2rad(rng.uniform(-30, 30)))
        else:
            pose = (*rng.uniform(-1.0, 1.0, 2), rng.uniform(-np.pi, np.pi))
            if np.hypot(pose[0] - hx, pose[1] - hy) < 0.5:
                continue
        if not world.robot.place(*pose):
            views.append(world.camera())
    return np.stack(views)


def greedy_climber(world, features: DeepNRBFeatures, episodes: int) -> list[tuple[int, bool, float]]:
    results = []
    for episode in range(episodes):
        _, info = world.reset(seed=200 + episode)
        steps = 0
        while steps < 150:
            steps += 1
            pose = world.robot.pose.copy()
            scores = []
            for action in range(3):
                distance = world.motion.forward_step if action == 0 else 0.0
                turn = 0.0 if action == 0 else (1 if action == 1 else -1) * world.motion.turn_angle
                bumped, _, _ = world.robot.move(distance, turn)
                scores.append(features.deep_nrb(world.camera())[0] - (0.05 if bumped else 0.0))
                world.robot.place(*pose)
            _, _, _, _, info = world.step(int(np.argmax(scores)))
            if features.deep_nrb(world.camera())[0] >= 0.97:
                break
        results.append((steps, bool(info["is_success"]), round(info["distance_to_home"], 2)))
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=40)
    args = parser.parse_args()
    print(f"command: python {' '.join(sys.argv)}")
    print("\n1. random walk, 500 steps, home = within radius and heading within 30°")
    for layout in ("barrier", "block", "open"):
        for radius in (0.2, 0.4):
            rate, median = random_walk_success(layout, args.episodes, radius, 30.0)
            print(
                f"   {layout:8s} radius {radius:.1f} m: reaches home in {rate:.0%} of episodes (median steps {median})"
            )

    world_env = gym.make("VisualHoming-v0", terminate_on_success=False, **BARRIER_WORLD)
    world_env.reset(seed=0)
    world = world_env.unwrapped
    rng = np.random.default_rng(0)
    images, _ = explore(world, 400, rng)
    home, far = sample_views(world, rng, 100, near=True), sample_views(world, rng, 400, near=False)
    print("\n2. DeepNRB: home views (within 0.2 m, ±30°) against views > 0.5 m away")
    for distances in ((0.0,), (-0.1, 0.0, 0.15)):
        goal = world.goal_views(5, 60.0, distances)
        for label, kwargs in (("median σ (sigma_scale=1)", dict(sigma_scale=1.0)), ("calibrated σ", {})):
            features = DeepNRBFeatures(**kwargs).fit(images, goal)
            nrb_home, nrb_far = features.deep_nrb(home), features.deep_nrb(far)
            auc = float((nrb_home[:, None] > nrb_far[None]).mean())
            print(
                f"   goal views at {distances} m, {label:24s}: AUC {auc:.3f}; home views ≥ 0.97: "
                f"{(nrb_home >= 0.97).mean():.0%} (median {np.median(nrb_home):.3f}); far views ≥ 0.97: "
                f"{(nrb_far >= 0.97).mean():.2%} (max {nrb_far.max():.3f})"
            )
    print("\n3. greedy DeepNRB climber (calibrated σ, goal views at three distances), 150 steps")
    for name, layout in (("block", "block"), ("open", "open")):
        climber_env = gym.make("VisualHoming-v0", terminate_on_success=False, **{**BARRIER_WORLD, "layout": layout})
        climber_env.reset(seed=0)
        climber = climber_env.unwrapped
        goal = climber.goal_views(5, 60.0, (-0.1, 0.0, 0.15))
        features = DeepNRBFeatures().fit(explore(climber, 300, np.random.default_rng(1))[0], goal)
        results = greedy_climber(climber, features, 6)
        print(f"   {name}: (steps, truly home, path distance left) {results}")


if __name__ == "__main__":
    main()
