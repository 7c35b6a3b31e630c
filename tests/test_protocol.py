"""The paper's protocol end to end, shortened: records, stages, figures, TensorBoard, the script."""

import json
import multiprocessing
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3.common.monitor import Monitor
from tqdm import tqdm

from sb3_selfreflect import EpisodeRecord, SelfReflectAC
from sb3_selfreflect.envs.homing.reflex import Reflex
from sb3_selfreflect.envs.homing.visual_homing import shows_home_poster
from sb3_selfreflect.experiments.protocol import (
    REFLECTION_PRESET,
    ProtocolConfig,
    cooldown,
    protocol_record,
    protocol_world,
    run_protocol,
)
from sb3_selfreflect.experiments.report import format_table, stage_summary
from sb3_selfreflect.experiments.zoo import ZOO_CONFIGS
from sb3_selfreflect.vision.simulated import FeatureFit

ROOT = Path(__file__).resolve().parents[1]
SHORT = dict(
    training_episodes=3,
    cooldown_episodes=2,
    max_episode_steps=25,
    fit=FeatureFit(exploration_images=80, feature_kwargs=dict(epochs=100)),
)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["selfreflect_ac", "a2c"])
def test_protocol_writes_records_stages_figures_and_logs(tmp_path, capsys, algo: str) -> None:
    reflection = {} if algo == "selfreflect_ac" else None
    result = run_protocol(ProtocolConfig(seed=1, algo=algo, reflection_kwargs=reflection, **SHORT), tmp_path)
    shown = capsys.readouterr()
    assert "[1/3] goal views, exploratory run (80 images), feature fit" in shown.err
    assert "episodes: 100%" in shown.err and "5/5" in shown.err and "last: cooldown" in shown.err
    assert "stage 3: cool-down" in shown.out
    records = result["records"]
    assert [r["phase"] for r in records] == ["train"] * 3 + ["cooldown"] * 2
    assert [r["episode"] for r in records] == [1, 2, 3, 4, 5]
    truth = [r["end_info"] for r in records]
    assert all(1 <= r["length"] <= 25 for r in records)
    assert all(0 <= t["deep_nrb"] <= 1 and t["oracle_steps"] > 0 and len(t["pose"]) == 3 for t in truth)
    assert json.loads((tmp_path / "episodes.json").read_text())["records"] == records
    assert {s["name"][:7] for s in result["stages"]} == {"stage 1", "stage 2", "stage 3"}
    assert (tmp_path / "fig3_steps.png").stat().st_size > 5000
    assert (tmp_path / "fig4_parameters.png").exists() == (algo == "selfreflect_ac")
    assert (tmp_path / "features.npz").exists() and (tmp_path / "model.zip").exists()
    if algo == "selfreflect_ac":  # ε anneals over the training episodes, not over SB3's step budget
        model = SelfReflectAC.load(tmp_path / "model.zip")
        assert model.exploration_episodes == 3
        # One record an episode: a training record is the model's own, its decision and judgement
        # included, with the world's ground truth added.
        assert [e.to_dict() for e in model.episode_history] == records[:3]
        assert all(r["judged_success"] is not None for r in records[:3])
        assert all(r["judged_success"] is None for r in records[3:])
    assert list((tmp_path / "tensorboard").rglob("events.out.tfevents*"))
    table = format_table([EpisodeRecord.from_dict(r) for r in records], result["stages"], result["seconds"])
    assert "stage 3: cool-down" in table and table.count("\n") >= 8


def burn(seconds: float) -> None:
    """A CPU-bound process: the busy machine."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pass


@pytest.mark.slow
def test_the_same_seed_gives_the_same_records_on_any_threads_and_load(tmp_path) -> None:
    config = ProtocolConfig(seed=2, **SHORT)
    runs = []
    for threads, busy in ((1, 0), (2, 2)):
        burners = [multiprocessing.Process(target=burn, args=(120.0,), daemon=True) for _ in range(busy)]
        for burner in burners:
            burner.start()
        th.set_num_threads(threads)
        try:
            runs.append(run_protocol(config, tmp_path / f"threads{threads}", verbose=False))
        finally:
            th.set_num_threads(1)
            for burner in burners:
                burner.terminate()
        assert th.get_num_threads() == 1
    one, two = (np.load(tmp_path / f"threads{n}" / "features.npz") for n in (1, 2))
    assert sorted(one.files) == sorted(two.files)
    for name in one.files:
        assert np.array_equal(one[name], two[name]), f"features.npz's {name} differs with the threads"
    assert runs[0]["records"] == runs[1]["records"]
    assert runs[0]["home_threshold"] == runs[1]["home_threshold"]


def test_the_cooldown_acts_greedily_and_does_not_learn() -> None:
    acted: list[tuple[np.ndarray, int]] = []

    class Watch(gym.Wrapper):
        def reset(self, **kwargs):
            self.seen, info = super().reset(**kwargs)
            return self.seen, info

        def step(self, action):
            acted.append((self.seen, int(action)))
            self.seen, *rest = super().step(action)
            return self.seen, *rest

    env = Monitor(Watch(gym.make("GridHoming-v0", max_episode_steps=30)))
    model = SelfReflectAC(
        "BlendedPolicy", env, seed=0
    )  # untrained: ε = 1, a sampled action is mostly not the greedy one
    before = [p.detach().clone() for p in model.policy.parameters()]
    records = cooldown(model, env, 3, first_index=7, progress=tqdm(disable=True))
    assert [(r.index, r.learned) for r in records] == [(7, False), (8, False), (9, False)]
    assert sum(r.length for r in records) == len(acted)
    assert all(model.predict(seen, deterministic=True)[0] == action for seen, action in acted)
    assert all(th.equal(a, b) for a, b in zip(before, model.policy.parameters()))


def test_stage_summary_follows_the_papers_split() -> None:
    records = [EpisodeRecord(i - 1, 10 * i, 0.0, i % 2 == 0, False, i <= 30) for i in range(1, 36)]
    stages = stage_summary(records, 30)
    assert [(s["first"], s["last"]) for s in stages] == [(1, 9), (10, 30), (31, 35)]
    assert stages[0]["mean_steps"] == 50.0 and stages[2]["mean_steps"] == 330.0
    assert [s["success_rate"] for s in stages] == [4 / 9, 11 / 21, 0.4]


@pytest.mark.slow
def test_reproduce_paper_script_flags(tmp_path) -> None:
    with pytest.raises(ValueError, match="algo='sac'"):
        ProtocolConfig(algo="sac")
    with pytest.raises(ValueError, match="reflection needs SelfReflectAC"):
        ProtocolConfig(algo="ppo")
    run = subprocess.run(
        [sys.executable, str(ROOT / "scripts/reproduce_paper.py"), "--help"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0 and "--seed" in run.stdout and "--json" in run.stdout and "--world" in run.stdout
    command = subprocess.run(
        [sys.executable, "-m", "sb3_selfreflect", "paper", "--help"], capture_output=True, text=True, check=False
    )
    assert command.returncode == 0 and command.stdout == run.stdout  # one parser: the script is an alias


def test_world_overrides_are_read_as_yaml_and_checked() -> None:
    world = protocol_world(["layout=block", "forward_step=0.25", "terminate_on_success=false"])
    assert world == {"layout": "block", "forward_step": 0.25, "terminate_on_success": False}
    assert protocol_world() == {}  # the registered world is the protocol's
    for bad in ("layout", "=block", "forward step=1"):
        with pytest.raises(ValueError, match="is not KEY=VALUE"):
            protocol_world([bad])


def test_yaml_visual_homing_worlds_are_the_protocols() -> None:
    for name in ("selfreflect_ac.yml", "a2c.yml"):
        entry = yaml.safe_load((ZOO_CONFIGS / name).read_text())["VisualHoming-v0"]
        assert entry["env_kwargs"] == {"terminate_on_success": False}, name


def test_the_registered_world_is_the_papers_behind_a_low_barrier() -> None:
    env = gym.make("VisualHoming-v0")
    assert (env.unwrapped.spec_arena.size, env.unwrapped.motion.forward_step, env.unwrapped.goal_radius) == (
        1.8,
        0.15,
        0.4,
    )
    world = env.unwrapped
    spec = world.spec_arena
    rects = np.array(
        [
            (b.center[0] - b.half[0], b.center[1] - b.half[1], b.center[0] + b.half[0], b.center[1] + b.half[1])
            for b in (spec.blocks[i] for i in spec.barriers)
        ]
    )
    assert max(spec.blocks[i].height for i in spec.barriers) < world.robot.spec.camera_height
    for seed in range(10):
        _, info = env.reset(seed=seed)
        start, home = np.array(info["pose"][:2]), np.array(spec.home[:2])
        line = start + np.linspace(0, 1, 200)[:, None] * (home - start)
        inside = [
            (line[:, 0] >= r[0]) & (line[:, 0] <= r[2]) & (line[:, 1] >= r[1]) & (line[:, 1] <= r[3]) for r in rects
        ]
        assert np.any(inside), "the straight line home crosses the barrier"
        assert info["oracle_steps"] >= 8 and not info["is_success"]
        assert shows_home_poster(world.camera()), "the camera sees the home poster over the barrier"
    assert world.reflex == Reflex(backoff=0.05, turn=90.0, side="random"), "the robot has the paper's reflex"
    env.close()


def test_an_episode_at_the_step_cap_is_a_failure_even_at_home() -> None:
    info = {"is_success": True, "episode": {"l": 500, "r": -5.0}, "orientation_ok": True}
    assert not protocol_record(0, info, truncated=True, learned=False).success
    assert protocol_record(0, {**info, "episode": {"l": 40, "r": 0.5}}, truncated=False, learned=False).success
    assert not protocol_record(0, {**info, "is_success": False}, truncated=False, learned=True).success


@pytest.mark.slow
def test_imitation_rollouts_label_the_oracles_way_home_and_only_that() -> None:
    """The oracle's episode is labelled step by step; a visual-stop one is not."""
    from sb3_selfreflect.experiments import imitation as module
    from sb3_selfreflect.vision.simulated import fit_features
    from sb3_selfreflect.vision.visual_goal import VisualGoal

    env = gym.make("VisualHoming-v0", max_episode_steps=None, terminate_on_success=False)
    _, info = env.reset(seed=3)
    fit = FeatureFit(n_goal_views=3, goal_view_distances=(0.0,), exploration_images=60)
    goal = VisualGoal(fit_features(env.unwrapped, fit, seed=0))
    run = module.rollout(env, goal, None, 3, 100, visual_stop=False)
    assert run["home"] and run["stopped"] and not run["pressed"]
    # Every action taken is labelled; the world's motion noise costs the oracle a few replanned steps.
    assert run["steps"] == len(run["y"]) == len(run["x"])
    assert info["oracle_steps"] <= run["steps"] <= 2 * info["oracle_steps"]
    assert run["distance"] <= env.unwrapped.goal_radius
    policy = module.LinearPolicy().fit(np.stack(run["x"]), np.array(run["y"]))
    frozen = module.rollout(env, goal, policy, 3, 30, visual_stop=True)
    assert frozen["x"] == [] and frozen["y"] == [] and 1 <= frozen["steps"] <= 30
    env.close()


def test_imitation_policy_minimises_the_regularised_cross_entropy() -> None:
    """The imitation's linear policy: at its fit, a numpy gradient of its loss is zero."""
    from sb3_selfreflect.experiments.imitation import LinearPolicy

    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 5)) * [1.0, 2.0, 0.5, 1.0, 3.0] + 4.0
    y = np.argmax(x[:, :3] - x[:, :3].mean(axis=0) + rng.normal(scale=0.5, size=(300, 3)), axis=1)
    policy = LinearPolicy(l2=1e-2).fit(x, y)
    z = (x - x.mean(axis=0)) / (x.std(axis=0) + 1e-6)
    design = np.hstack([z, np.ones((len(z), 1))])
    weights = policy.weights.numpy()
    scores = design @ weights
    probabilities = np.exp(scores - scores.max(axis=1, keepdims=True))
    probabilities /= probabilities.sum(axis=1, keepdims=True)
    gradient = design.T @ (probabilities - np.eye(3)[y]) / len(y)
    gradient[:-1] += 2 * 1e-2 * weights[:-1]
    assert np.abs(gradient).max() < 1e-5
    assert (policy.act(x) == np.argmax(scores, axis=1)).all()
    assert (policy.act(x) == y).mean() > 0.7  # chance: 1/3


def test_the_profile_times_each_part_and_puts_the_originals_back(monkeypatch) -> None:
    monkeypatch.syspath_prepend(str(ROOT / "scripts"))
    import profile_protocol

    from sb3_selfreflect.selfreflect_ac.traces import EligibilityTrace

    original = EligibilityTrace.reset
    trace = EligibilityTrace(4, gamma=0.9, trace_lambda=0.8)
    trace.trace += 1.0
    totals: dict[str, list[float]] = {label: [0.0, 0] for label, *_ in profile_protocol.PARTS}
    with profile_protocol.timers(totals):
        assert EligibilityTrace.reset is not original
        trace.reset()
        trace.reset()
    assert EligibilityTrace.reset is original
    assert float(trace.trace.abs().sum()) == 0.0, "the timed call still did its work"
    assert totals["trace resets"][1] == 2 and totals["trace resets"][0] > 0
    assert all(calls == 0 for label, (_, calls) in totals.items() if label != "trace resets")


def test_the_benchmark_pairs_variants_seed_by_seed(monkeypatch) -> None:
    monkeypatch.syspath_prepend(str(ROOT / "scripts"))
    import bench_protocol

    def run(variant: str, seed: int, success: float, steps: int) -> dict:
        return dict(variant=variant, seed=seed, cooldown_success=success, train_steps=steps)

    runs = [run("A", s, 1.0, 1000 + 10 * s) for s in range(4)] + [run("B", s, 0.8, 1200 + 10 * s) for s in range(5)]
    (line,) = bench_protocol.paired(runs, [("A", "B")])
    # Seeds 0-3 only (B's seed 4 has no partner): every pair 0.2 better and 200 steps faster.
    assert line.startswith("A minus B, over 4 seeds: cool-down success +0.20 [+0.20, +0.20] (better on 4, worse on 0)")
    assert "training steps -200 [-200, -200] (ratio 0.84)" in line  # 4060 / 4860
    assert bench_protocol.paired(runs, [("A", "C")]) == []


def test_every_variant_is_a_valid_run_of_the_protocol() -> None:
    from sb3_selfreflect.experiments.variants import VARIANTS, variant_config

    configs = {name: variant_config(name, 3, {"layout": "block"}) for name in VARIANTS}
    assert all(config.seed == 3 for config in configs.values())
    assert configs["SelfReflectAC (reflect + rewind)"] == ProtocolConfig(seed=3, env_kwargs={"layout": "block"})
    # A variant's world entry goes over the command line's world; SB3's learners do not reflect.
    assert configs["SelfReflectAC, no reflex"].env_kwargs == {"layout": "block", "reflex": None}
    assert configs["SB3 PPO"].algo == "ppo" and configs["SB3 PPO"].reflection_kwargs is None
    assert configs["SelfReflectAC, replay x5"].reflection_kwargs == {**REFLECTION_PRESET, "replay_sweeps": 5}
