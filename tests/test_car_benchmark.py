"""The car's zoo entries as models (``experiments.zoo``), and scripts/bench_car.py and tune_car.py around them."""

from pathlib import Path

import optuna
import pytest
from rl_zoo3.utils import linear_schedule

import sb3_selfreflect.envs  # noqa: F401  (registers the ids)
from sb3_selfreflect.experiments.zoo import ZOO_CONFIGS, build_model, evaluate_on_maps, zoo_entry

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


@pytest.fixture
def scripts(monkeypatch):
    monkeypatch.syspath_prepend(str(SCRIPTS))
    import bench_car
    import tune_car

    return bench_car, tune_car


def test_the_recurrent_ppo_space_builds_what_it_samples(scripts) -> None:
    _, tune_car = scripts
    params = dict(
        n_envs=8, n_steps=32, learning_rate=1e-3, lr_schedule="linear", shaping=0.05, n_minibatches=2, n_epochs=2,
        one_minus_gamma=0.02, gae_lambda=0.9, ent_coef=1e-3, lstm_hidden_size=32, n_lstm_layers=2,
    )  # fmt: skip
    entry = tune_car.sample(optuna.trial.FixedTrial(params), "ppo_lstm", 1000, {"observe_turning": True})
    assert entry["env_kwargs"] == {"approach_reward": 0.05, "life_penalty": -0.1, "observe_turning": True}
    assert entry["n_timesteps"] == 1000 and entry["learning_rate"] == "lin_0.001"
    model, venv = build_model("ppo_lstm", entry, "SonarCarUTrap-v0", seed=0)
    assert model.batch_size == 128 and model.n_steps == 32 and venv.num_envs == 8 and model.gamma == 0.98
    lstm = model.policy.lstm_actor
    assert (lstm.hidden_size, lstm.num_layers) == (32, 2) and venv.observation_space.shape == (5,)
    # rl-zoo3's "lin_<initial>": the rate falls linearly with the progress remaining, as in its own parser.
    for progress in (1.0, 0.5, 0.1):
        assert model.lr_schedule(progress) == pytest.approx(linear_schedule(1e-3)(progress))
    assert model.lr_schedule(0.5) == pytest.approx(5e-4)


def test_a_curriculum_trains_shallow_and_the_held_out_maps_keep_their_depth() -> None:
    from sb3_selfreflect.envs.car.car_maps import u_trap_map

    kwargs = {"approach_reward": 0.1, "depth_curriculum": 50}
    entry = {**zoo_entry(ZOO_CONFIGS / "a2c.yml", "SonarCarUTrap-v0"), "env_kwargs": kwargs, "n_envs": 2}
    model, venv = build_model("a2c", entry, "SonarCarUTrap-v0", seed=0)
    assert venv.get_attr("depth_curriculum") == [50, 50]
    success, paths = evaluate_on_maps(model, venv, "SonarCarUTrap-v0", kwargs, [1_000_003, 1_000_004])
    assert 0.0 <= success <= 1.0 and len(paths) == 2
    # The evaluation drove the full-depth held-out map: its start is the family's start of that seed.
    assert tuple(paths[0][0]) == pytest.approx(u_trap_map(1_000_003).start[:2])


def test_the_failure_picture_draws_the_missed_maps_of_the_seeds_below_ninety(scripts, tmp_path) -> None:
    import cv2

    bench_car, _ = scripts
    home, lost = [(1.0, 3.0)] * 50, [(1.0, 3.0)] * 401  # a path of 401 points ran the full 400 steps
    run = dict(variant="RecurrentPPO", env_id="SonarCarUTrap-v0", maps=[1_000_000, 1_000_001, 1_000_002])
    runs = [
        {**run, "seed": 0, "success": 2 / 3, "paths": [home, lost, home]},
        {**run, "seed": 1, "success": 1 / 3, "paths": [lost, home, lost]},
        {**run, "seed": 2, "success": 1.0, "paths": [home, home, home]},
    ]
    path = tmp_path / "failures.png"
    assert bench_car.failures(runs, path) == 3  # seed 1's two, then seed 0's one; seed 2 solved all
    image = cv2.imread(str(path))
    assert image.shape == (240, 4 * 320, 3)  # one row of four tiles, the last one blank
    assert (image[:, 3 * 320 :] == 255).all() and not (image[:, :320] == 255).all()
    assert bench_car.failures(runs[2:], tmp_path / "none.png") == 0 and not (tmp_path / "none.png").exists()


def test_a_held_out_curve_leaves_the_training_as_it_was(scripts, tmp_path) -> None:
    bench_car, _ = scripts
    run = dict(variant="A2C", algo="a2c", algo_file="a2c.yml", env_id="SonarCarUTrap-v0", seed=3, frame_stack=None)
    run.update(map_seeds=[1_000_005, 1_000_006], hyper_overrides={"n_timesteps": 96, "n_envs": 2})
    plain = bench_car.train_and_evaluate(**run)
    measured = bench_car.train_and_evaluate(**run, curve_every=32)
    assert plain["held_out_curve"] == [] and [steps for steps, _ in measured["held_out_curve"]] == [32, 64, 96]
    assert all(success in (0.0, 0.5, 1.0) for _, success in measured["held_out_curve"])
    # Greedy evaluations between updates change nothing: the same final cars, step by step.
    assert measured["paths"] == plain["paths"] and measured["curve"] == plain["curve"]
    from matplotlib.figure import Figure

    runs = [measured, {**measured, "seed": 4, "held_out_curve": [(32, 1.0), (64, 1.0)]}]
    axis = Figure().subplots()
    assert bench_car.held_out_curves(runs, axis, "U")
    median = axis.lines[2]  # two runs, then their median over the steps both have
    first = [success for _, success in measured["held_out_curve"][:2]]
    assert list(median.get_xdata()) == [32, 64]
    assert list(median.get_ydata()) == pytest.approx([(first[0] + 1.0) / 2, (first[1] + 1.0) / 2])
    assert not bench_car.held_out_curves([plain], Figure().subplots(), "U")


def test_an_entry_with_a_bad_rate_or_keywords_is_refused_by_name() -> None:
    entry = {**zoo_entry(ZOO_CONFIGS / "ppo_lstm.yml", "SonarCarUTrap-v0"), "learning_rate": "3e-4"}
    with pytest.raises(ValueError, match=r"learning_rate='3e-4': expected a number, a callable or 'lin_"):
        build_model("ppo_lstm", entry, "SonarCarUTrap-v0", seed=0)
    entry = {**zoo_entry(ZOO_CONFIGS / "ppo_lstm.yml", "SonarCarUTrap-v0"), "policy_kwargs": "dict(x=__import__('os'))"}
    with pytest.raises(ValueError, match="is not a literal"):
        build_model("ppo_lstm", entry, "SonarCarUTrap-v0", seed=0)
    with pytest.raises(ValueError, match=r"a2c\.yml: no entry 'Nowhere-v0'"):
        zoo_entry(ZOO_CONFIGS / "a2c.yml", "Nowhere-v0")
    with pytest.raises(ValueError, match="is not one of rl-zoo3's algorithms"):
        build_model("nope", {}, "SonarCar-v0", seed=0)
