"""
Save what VisualHoming-v0 looks like: the robot's camera at the start, at home (the goal views)
and along the shortest path, and the top-down view with that path, as PNG files.

    python scripts/render_views.py --out docs/images --layout barrier
"""

import argparse
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect.envs.homing.visual_homing import VisualHomingEnv


def enlarge(image: np.ndarray, factor: int = 2) -> np.ndarray:
    return cv2.resize(image, None, fx=factor, fy=factor, interpolation=cv2.INTER_NEAREST)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    parser.add_argument("--layout", default="barrier")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    env = gym.make(
        "VisualHoming-v0",
        layout=args.layout,
        distance_noise=0.0,
        turn_noise=0.0,
        drift_noise=0.0,
    )
    world = env.unwrapped
    assert isinstance(world, VisualHomingEnv)
    obs, info = env.reset(seed=args.seed)
    frames = [obs]
    for action in world.oracle_actions or []:
        obs, _, terminated, _, info = env.step(action)
        frames.append(obs)
    picks = [frames[i] for i in np.linspace(0, len(frames) - 1, 4).round().astype(int)]
    goal_views = list(world.goal_views(3))
    sheet = np.vstack([np.hstack([enlarge(f) for f in picks[:3]]), np.hstack([enlarge(g) for g in goal_views])])
    files = {
        f"visual_homing_{args.layout}_camera.png": sheet,
        f"visual_homing_{args.layout}_topdown.png": world.top_down(),
    }
    for name, image in files.items():
        cv2.imwrite(str(args.out / name), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        print(f"wrote {args.out / name} {image.shape[1]}x{image.shape[0]}")
    print(f"shortest path: {info['oracle_steps']} actions, reached home: {terminated}")
    print("camera sheet: top row start → along the path; bottom row the 3 goal views")
    env.close()


if __name__ == "__main__":
    main()
