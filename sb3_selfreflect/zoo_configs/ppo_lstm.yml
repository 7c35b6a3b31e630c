# RecurrentPPO (sb3-contrib), rl-zoo3 format: the article's proposed fix for the U trap, a memory.
SonarCar-v0:
  env_kwargs:
    map: random
    wall_mode: block
  n_envs: 8
  n_timesteps: !!float 5e4
  policy: 'MlpLstmPolicy'
  normalize: true
  n_steps: 64
  n_epochs: 4
  gamma: 0.97
  ent_coef: 0.01

# A new random U-trap every episode (SonarCarUTrap-v0 blocks at walls): where a memory should pay.
# The article's approach shaping divided by 10 (+0.1 closer, -0.2 otherwise; walls -5, target +10):
# held-out U-trap success median 0.75 over 5 seeds against 0.25 with the article's (docs/history/BENCHMARKS.md).
SonarCarUTrap-v0:
  env_kwargs:
    approach_reward: 0.1
    life_penalty: -0.2
  n_envs: 8
  # 1M steps with a 64-unit LSTM on one minibatch of each 512-step rollout: ~1300 steps/s here, 13 min
  # (the default 256 units and minibatches of 128: 470/s). An entropy bonus of 0.05 keeps it exploring
  # until it has found the way round the U, and its greedy car off the border laps. Held-out U-traps,
  # seeds 0-9: 1.00, 0.95, 0.95, 1.00, 0.95, 1.00, 0.95, 1.00, 1.00, 1.00
  # (0.03: 0.95, 1.00, 1.00, 1.00, 1.00, 0.90, 0.75, 0.95, 0.95, 1.00; 0.01, seeds 0-5: 0.85, 1.00,
  # 0.90, 0.70, 0.90, 0.95; 0.001 collapsed seed 0 to 0.00). docs/history/BENCHMARKS.md, issue 24.
  n_timesteps: 1000000
  policy: 'MlpLstmPolicy'
  policy_kwargs: "dict(lstm_hidden_size=64)"
  normalize: true
  n_steps: 64
  batch_size: 512
  n_epochs: 4
  gamma: 0.97
  ent_coef: 0.05
