"""The car's zoo entries as models (``experiments.zoo``), and scripts/bench_car.py and tune_car.py around them."""

from pathlib import Path

import optuna
import pytest
import torch as th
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


def hidden_widths(module) -> list[int]:
    return [layer.out_features for layer in module if isinstance(layer, th.nn.Linear)]


# Each space's values (none of them its YAML entry's) and how to read each back from the built
# model and its envs: what a trial draws must be what the model runs with.
SPACE_CHECKS = {
    "a2c": (
        "SonarCar-v0",
        dict(n_steps=16, one_minus_gamma=0.02, gae_lambda=0.85, learning_rate=1.5e-3, ent_coef=3e-4,
             vf_coef=0.3, max_grad_norm=1.7, width=128),
        {
            "n_steps": lambda m, v: m.n_steps,
            "one_minus_gamma": lambda m, v: 1 - m.gamma,
            "gae_lambda": lambda m, v: m.gae_lambda,
            "learning_rate": lambda m, v: m.lr_schedule(0.3),
            "ent_coef": lambda m, v: m.ent_coef,
            "vf_coef": lambda m, v: m.vf_coef,
            "max_grad_norm": lambda m, v: m.max_grad_norm,
            "width": lambda m, v: max(set(hidden_widths(m.policy.mlp_extractor.policy_net))),
        },
    ),
    "ppo_lstm": (
        "SonarCarUTrap-v0",
        dict(n_envs=16, n_steps=32, learning_rate=1e-3, lr_schedule="linear", shaping=0.05, n_minibatches=2,
             n_epochs=2, one_minus_gamma=0.02, gae_lambda=0.9, ent_coef=2e-3, lstm_hidden_size=32, n_lstm_layers=2),
        {
            "n_envs": lambda m, v: v.num_envs,
            "n_steps": lambda m, v: m.n_steps,
            "learning_rate": lambda m, v: m.lr_schedule(1.0),
            "lr_schedule": lambda m, v: "linear" if m.lr_schedule(0.5) < m.lr_schedule(1.0) else "constant",
            "shaping": lambda m, v: v.get_attr("approach_reward")[0],
            "n_minibatches": lambda m, v: m.n_steps * v.num_envs // m.batch_size,
            "n_epochs": lambda m, v: m.n_epochs,
            "one_minus_gamma": lambda m, v: 1 - m.gamma,
            "gae_lambda": lambda m, v: m.gae_lambda,
            "ent_coef": lambda m, v: m.ent_coef,
            "lstm_hidden_size": lambda m, v: m.policy.lstm_actor.hidden_size,
            "n_lstm_layers": lambda m, v: m.policy.lstm_actor.num_layers,
        },
    ),
}  # fmt: skip


@pytest.mark.parametrize("algo", sorted(SPACE_CHECKS))
def test_every_value_a_car_space_draws_reaches_the_model(scripts, algo: str) -> None:
    _, tune_car = scripts
    env_id, params, read_back = SPACE_CHECKS[algo]
    entry = zoo_entry(ZOO_CONFIGS / f"{algo}.yml", env_id)
    assert all(entry.get(name) != value for name, value in params.items()), "a check value equals the YAML's"
    trial = optuna.trial.FixedTrial(params)
    entry = tune_car.sample(trial, algo, 1000, {"observe_turning": True})
    assert set(trial.params) == set(read_back), "a drawn value no check reads"
    model, venv = build_model(algo, entry, env_id, seed=0)
    for name, value in trial.params.items():
        assert read_back[name](model, venv) == (pytest.approx(value) if isinstance(value, float) else value), name
    assert entry["n_timesteps"] == 1000 and venv.get_attr("observe_turning") == [True] * venv.num_envs


def test_the_recurrent_ppo_space_writes_rl_zoos_schedule_and_the_articles_shaping(scripts) -> None:
    _, tune_car = scripts
    _, params, _ = SPACE_CHECKS["ppo_lstm"]
    entry = tune_car.sample(optuna.trial.FixedTrial(params), "ppo_lstm", 1000, {"observe_turning": True})
    assert entry["env_kwargs"] == {"approach_reward": 0.05, "life_penalty": -0.1, "observe_turning": True}
    assert entry["learning_rate"] == "lin_0.001"
    model, venv = build_model("ppo_lstm", entry, "SonarCarUTrap-v0", seed=0)
    assert venv.observation_space.shape == (5,) and venv.get_attr("life_penalty") == [-0.1] * venv.num_envs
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
