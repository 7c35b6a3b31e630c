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
  n_timesteps: !!float 1e5
  policy: 'MlpLstmPolicy'
  normalize: true
  n_steps: 64
  n_epochs: 4
  gamma: 0.97
  ent_coef: 0.01
