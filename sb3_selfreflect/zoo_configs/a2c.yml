# Stock SB3 A2C, rl-zoo3 format. `sb3-selfreflect train --algo a2c --env SonarCar-v0 --conf-file zoo_configs/a2c.yml`
# SonarCar-v0: trained on a new random map every episode; walls block the car (no crossing).
SonarCar-v0:
  env_kwargs:
    map: random
    wall_mode: block
    # Seven sonars every 30 degrees over the front half instead of the article's three at 0 and
    # +-45: the car sees the wall beside it. Held-out maps, 100K steps, seeds 0-19 at >= 90 %:
    # 20/20 against 16/20 with three (19/20 with five; seeds 20-39: 18/20). docs/history/BENCHMARKS.md.
    sonar_angles: [0, 30, -30, 60, -60, 90, -90]
  # The last 4 observations: a car pressed against a wall sees the same one again and again, which
  # one observation cannot tell (held-out maps, 10 seeds: 9 at >= 90 % against 7; docs/history/BENCHMARKS.md).
  frame_stack: 4
  n_envs: 8
  n_timesteps: 100000
  policy: 'MlpPolicy'
  normalize: true
  n_steps: 8
  gamma: 0.97
  gae_lambda: 0.95
  learning_rate: !!float 1e-3

# SonarCarUTrap-v0: a new random U-trap every episode (the id blocks at walls); scripts/bench_car.py
# compares this entry with the same on 4 stacked frames (`frame_stack: 4`) and RecurrentPPO.
SonarCarUTrap-v0:
  n_envs: 8
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  normalize: true
  n_steps: 8
  gamma: 0.97
  gae_lambda: 0.95
  learning_rate: !!float 1e-3

# A2C on the paper's task, the same DeepNRB features and reward as SelfReflectAC.
VisualHoming-v0:
  env_kwargs:  # the registered world is the paper's (and the protocol's)
    terminate_on_success: false
  env_wrapper:
    - sb3_selfreflect.vision.simulated.SimulatedVisualGoalWrapper:
        features: logs/visual_homing_features.npz
  n_envs: 1
  n_timesteps: 15000
  policy: 'MlpPolicy'
  gamma: 0.9
