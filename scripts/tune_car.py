"""
Optuna studies of the car's learners for reliability across seeds: each trial trains
``--seeds-per-trial`` seeds and scores the *worst* seed's deterministic success on 20 validation
maps of its world (seeds 900 000–900 019, apart from the held-out 1 000 000 up). Two spaces:

- ``--algo a2c``: stock A2C on ``SonarCar-v0`` (random maps), around the shipped ``a2c.yml``
  (short rollouts, ``n_steps`` 4–16), which rl-zoo3's own A2C space (``n_steps`` ≥ 32) leaves out;
  docs/history/BENCHMARKS.md has the study rl-zoo3 ran.
- ``--algo ppo_lstm``: RecurrentPPO on ``SonarCarUTrap-v0`` (a new U-trap each episode), around
  the shipped ``ppo_lstm.yml``: the LSTM's size and layers, ``n_steps``, ``n_envs``, minibatches,
  epochs, the learning rate and its schedule, γ, GAE λ, entropy, and the strength of the approach
  shaping (``approach_reward`` = s, ``life_penalty`` = −2 s, the article's ratio).

    python scripts/tune_car.py --trials 30 --workers 2 --storage sqlite:///runs/tune_car.db
    python scripts/tune_car.py --algo ppo_lstm --steps 300000 --trials 20 --storage postgresql+psycopg2://user@db-host/study

Every worker (here or on other machines) that names the same ``--storage`` and ``--study-name``
adds trials to one study; running the command again resumes it. A trial whose worst seed so far
falls below the median of the others' at the same seed is pruned (Optuna's median pruner, after 5
trials), so a hopeless configuration costs one seed, not all of them.
"""

import argparse
import sys
from collections.abc import Callable
from multiprocessing import Process
from typing import Any, NamedTuple

import numpy as np
import optuna

# Heartbeats: a killed worker's trial is failed and run again (docs/SCALING.md).
from sb3_selfreflect.experiments.keywords import key_values
from sb3_selfreflect.experiments.studies import fail_stale_trials, study_storage
from sb3_selfreflect.experiments.sweep import positive_int
from sb3_selfreflect.experiments.zoo import ZOO_CONFIGS, build_model, evaluate_on_maps, zoo_entry

VALIDATION = [900_000 + i for i in range(20)]


def sample_a2c(trial: optuna.Trial) -> dict[str, Any]:
    """An a2c.yml ``SonarCar-v0`` entry with the sampled hyperparameters."""
    entry = zoo_entry(ZOO_CONFIGS / "a2c.yml", "SonarCar-v0")
    entry.update(
        n_steps=trial.suggest_categorical("n_steps", [4, 5, 8, 16]),
        gamma=1 - trial.suggest_float("one_minus_gamma", 0.005, 0.1, log=True),
        gae_lambda=trial.suggest_float("gae_lambda", 0.8, 1.0),
        learning_rate=trial.suggest_float("learning_rate", 2e-4, 4e-3, log=True),
        ent_coef=trial.suggest_float("ent_coef", 1e-6, 1e-2, log=True),
        vf_coef=trial.suggest_float("vf_coef", 0.25, 1.0),
        max_grad_norm=trial.suggest_float("max_grad_norm", 0.3, 2.0),
    )
    width = trial.suggest_categorical("width", [64, 128])
    entry["policy_kwargs"] = f"dict(net_arch=[{width}, {width}])"
    return entry


def sample_ppo_lstm(trial: optuna.Trial) -> dict[str, Any]:
    """A ppo_lstm.yml ``SonarCarUTrap-v0`` entry with the sampled hyperparameters and shaping."""
    entry = zoo_entry(ZOO_CONFIGS / "ppo_lstm.yml", "SonarCarUTrap-v0")
    n_envs = trial.suggest_categorical("n_envs", [8, 16])
    n_steps = trial.suggest_categorical("n_steps", [32, 64, 128, 256])
    learning_rate = trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True)
    linear = trial.suggest_categorical("lr_schedule", ["constant", "linear"]) == "linear"
    shaping = trial.suggest_float("shaping", 0.01, 1.0, log=True)
    entry.update(
        n_envs=n_envs,
        n_steps=n_steps,
        batch_size=n_envs * n_steps // trial.suggest_categorical("n_minibatches", [1, 2, 4]),
        n_epochs=trial.suggest_categorical("n_epochs", [2, 4, 8]),
        gamma=1 - trial.suggest_float("one_minus_gamma", 0.005, 0.05, log=True),
        gae_lambda=trial.suggest_float("gae_lambda", 0.8, 1.0),
        # 1e-3 stopped exploring before the U was learnt, 3e-2 learnt it (docs/history/BENCHMARKS.md).
        ent_coef=trial.suggest_float("ent_coef", 1e-3, 1e-1, log=True),
        learning_rate=f"lin_{learning_rate:.3g}" if linear else learning_rate,
    )
    entry["env_kwargs"] = {**entry["env_kwargs"], "approach_reward": shaping, "life_penalty": -2 * shaping}
    hidden = trial.suggest_categorical("lstm_hidden_size", [32, 64, 128])
    layers = trial.suggest_categorical("n_lstm_layers", [1, 2])
    entry["policy_kwargs"] = f"dict(lstm_hidden_size={hidden}, n_lstm_layers={layers})"
    return entry


class Space(NamedTuple):
    """A learner's search: its zoo file, its world, its sampler and the default study name."""

    algo_file: str
    env_id: str
    sampler: Callable[[optuna.Trial], dict[str, Any]]
    study_name: str


SPACES = {
    "a2c": Space("a2c.yml", "SonarCar-v0", sample_a2c, "a2c_sonar_car_reliable"),
    "ppo_lstm": Space("ppo_lstm.yml", "SonarCarUTrap-v0", sample_ppo_lstm, "ppo_lstm_u_trap"),
}


def sample(trial: optuna.Trial, algo: str, steps: int | None, env_overrides: dict[str, Any]) -> dict[str, Any]:
    """The trial's entry, with the command line's budget and world keywords."""
    entry = SPACES[algo].sampler(trial)
    entry["env_kwargs"] = {**entry["env_kwargs"], **env_overrides}
    if steps is not None:
        entry["n_timesteps"] = steps
    return entry


def objective(trial: optuna.Trial, algo: str, seeds: int, steps: int | None, env_overrides: dict[str, Any]) -> float:
    import torch as th

    import sb3_selfreflect.envs  # noqa: F401  (registers the ids)

    th.set_num_threads(1)  # a worker a core: the workers train side by side
    env_id = SPACES[algo].env_id
    entry = sample(trial, algo, steps, env_overrides)
    successes = []
    for seed in range(seeds):
        model, venv = build_model(algo, entry, env_id, seed)
        model.learn(int(entry["n_timesteps"]))
        success, _ = evaluate_on_maps(model, venv, env_id, entry["env_kwargs"], VALIDATION)
        successes.append(success)
        trial.set_user_attr("successes", successes)
        trial.report(min(successes), seed)
        if seed < seeds - 1 and trial.should_prune():
            raise optuna.TrialPruned()
    return float(min(successes))


def work(args: argparse.Namespace, trials: int, worker: int, env_overrides: dict[str, Any]) -> None:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=worker, n_startup_trials=8, multivariate=True)
    pruner = optuna.pruners.MedianPruner(n_startup_trials=5)
    storage = study_storage(args.storage)
    study = optuna.load_study(study_name=args.study_name, storage=storage, sampler=sampler, pruner=pruner)
    fail_stale_trials(study)
    study.optimize(
        lambda trial: objective(trial, args.algo, args.seeds_per_trial, args.steps, env_overrides), n_trials=trials
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=list(SPACES), default="a2c", help="the learner and its world")
    parser.add_argument(
        "--trials", type=positive_int, default=30, help="trials per run of this command, over its workers"
    )
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--seeds-per-trial", type=positive_int, default=3)
    parser.add_argument(
        "--steps", type=positive_int, default=None, help="training steps per seed (default: the entry's)"
    )
    parser.add_argument("--env", nargs="*", default=[], help="fixed world KEY=VALUE keywords: observe_turning=true")
    parser.add_argument(
        "--enqueue", nargs="*", default=[], help="a trial's parameters to try first, KEY=VALUE: n_envs=8 shaping=0.1"
    )
    parser.add_argument("--storage", default="sqlite:///runs/tune_car.db")
    parser.add_argument("--study-name", default=None, help="default: a2c_sonar_car_reliable or ppo_lstm_u_trap")
    args = parser.parse_args()
    args.study_name = args.study_name or SPACES[args.algo].study_name
    env_overrides = key_values(args.env)
    print(f"command: python {' '.join(sys.argv)}", flush=True)
    study = optuna.create_study(
        storage=study_storage(args.storage), study_name=args.study_name, direction="maximize", load_if_exists=True
    )
    if args.enqueue:
        study.enqueue_trial(key_values(args.enqueue))
    share = np.array_split(np.arange(args.trials), args.workers)
    workers = [Process(target=work, args=(args, len(part), index, env_overrides)) for index, part in enumerate(share)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    pruned = sum(t.state == optuna.trial.TrialState.PRUNED for t in study.trials)
    print(f"{len(done)} trials complete, {pruned} pruned")
    for trial in sorted(done, key=lambda t: -t.value)[:5]:
        seeds = trial.user_attrs["successes"]
        print(f"trial {trial.number}: worst seed {trial.value:.2f}, seeds {seeds}, {trial.params}")
    best = study.best_trial
    print(f"best: trial {best.number}, as a {SPACES[args.algo].algo_file} entry:")
    entry = sample(optuna.trial.FixedTrial(best.params), args.algo, args.steps, env_overrides)
    print("\n".join(f"  {key}: {value}" for key, value in entry.items()))


if __name__ == "__main__":
    main()
