"""
Speed of the simulated worlds: steps/s with random actions (median of repeats), the cost of
the camera render alone, of the top-down render, and of a reset.

    python scripts/bench_envs.py --steps 1000 --repeats 5
"""

import argparse
import statistics
import sys
import time

import gymnasium as gym
import numpy as np

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect.experiments.sweep import positive_int


def timed(fn, repeats: int) -> float:
    """:return: median seconds of one call of ``fn`` over ``repeats`` calls"""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def visual_homing(width: int, height: int, steps: int, repeats: int) -> None:
    env = gym.make("VisualHoming-v0", image_width=width, image_height=height, render_mode="rgb_array")
    env.reset(seed=0)
    rng = np.random.default_rng(0)

    def run() -> None:
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(int(rng.integers(3)))
            if terminated or truncated:
                env.reset()

    rates = [steps / timed(run, 1) for _ in range(repeats)]
    camera = timed(env.unwrapped.camera, 200)
    topdown = timed(env.render, 50)
    reset = timed(env.reset, 20)
    print(
        f"VisualHoming-v0 {width}x{height}: {statistics.median(rates):7.0f} steps/s "
        f"(min {min(rates):.0f}, max {max(rates):.0f}); camera render {camera * 1e3:.2f} ms; "
        f"top-down render {topdown * 1e3:.2f} ms; reset {reset * 1e3:.1f} ms"
    )
    env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=positive_int, default=1000)
    parser.add_argument("--repeats", type=positive_int, default=5)
    args = parser.parse_args()
    print(f"command: python {' '.join(sys.argv)}")
    for width, height in ((160, 120), (80, 60)):
        visual_homing(width, height, args.steps, args.repeats)


if __name__ == "__main__":
    main()
