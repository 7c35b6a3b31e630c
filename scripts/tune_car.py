"""
An Optuna study of stock A2C's hyperparameters on SonarCar-v0 for reliability across seeds: each
trial trains ``--seeds-per-trial`` seeds for 50K steps and scores the *worst* seed's deterministic
success on 20 validation maps (seeds 900 000–900 019, apart from the held-out 1 000 000 up). The
space is around ``zoo_configs/a2c.yml`` (short rollouts, ``n_steps`` 4–16), which rl-zoo3's own
A2C space (``n_steps`` ≥ 32) leaves out; docs/history/BENCHMARKS.md has the study rl-zoo3 ran.

    python scripts/tune_car.py --trials 30 --workers 2 --storage sqlite:///runs/tune_car.db
    python scripts/tune_car.py --trials 30 --storage postgresql+psycopg2://user@db-host/study   # several machines

Every worker (here or on other machines) that names the same ``--storage`` and ``--study-name``
adds trials to one study; running the command again resumes it.
"""

import argparse
import sys
from multiprocessing import Process
from typing import Any

import bench_car
import numpy as np
import optuna

VALIDATION = [900_000 + i for i in range(20)]


def sample(trial: optuna.Trial) -> dict[str, Any]:
    """An a2c.yml ``SonarCar-v0`` entry with the sampled hyperparameters."""
    entry = bench_car.zoo_entry("a2c.yml", "SonarCar-v0")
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


def objective(trial: optuna.Trial, seeds: int) -> float:
    import envs  # noqa: F401  (registers SonarCar-v0)

    entry = sample(trial)
    successes = []
    for seed in range(seeds):
        model, venv = bench_car.build("a2c", entry, "SonarCar-v0", seed)
        model.learn(int(entry["n_timesteps"]))
        success, _ = bench_car.evaluate(model, venv, "SonarCar-v0", entry["env_kwargs"], VALIDATION)
        successes.append(success)
        trial.report(min(successes), seed)
    trial.set_user_attr("successes", successes)
    return float(min(successes))


def work(storage: str, name: str, trials: int, seeds: int, worker: int) -> None:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=worker, n_startup_trials=8, multivariate=True)
    study = optuna.load_study(study_name=name, storage=storage, sampler=sampler)
    study.optimize(lambda trial: objective(trial, seeds), n_trials=trials)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=30, help="trials per run of this command, over its workers")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seeds-per-trial", type=int, default=3)
    parser.add_argument("--storage", default="sqlite:///runs/tune_car.db")
    parser.add_argument("--study-name", default="a2c_sonar_car_reliable")
    args = parser.parse_args()
    print(f"command: python {' '.join(sys.argv)}", flush=True)
    study = optuna.create_study(
        storage=args.storage, study_name=args.study_name, direction="maximize", load_if_exists=True
    )
    share = np.array_split(np.arange(args.trials), args.workers)
    workers = [
        Process(target=work, args=(args.storage, args.study_name, len(part), args.seeds_per_trial, index))
        for index, part in enumerate(share)
    ]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    for trial in sorted(done, key=lambda t: -t.value)[:5]:
        seeds = trial.user_attrs["successes"]
        print(f"trial {trial.number}: worst seed {trial.value:.2f}, seeds {seeds}, {trial.params}")
    best = study.best_trial
    print(f"best: trial {best.number}, as an a2c.yml entry:")
    entry = sample(optuna.trial.FixedTrial(best.params))
    print("\n".join(f"  {key}: {value}" for key, value in entry.items()))


if __name__ == "__main__":
    main()
