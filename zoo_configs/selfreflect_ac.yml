# SelfReflectAC, rl-zoo3 format:
#   sb3-selfreflect train --algo selfreflect_ac --env GridHoming-v0 --conf-file zoo_configs/selfreflect_ac.yml

# A vector-observation world: one-hot cell and heading.
GridHoming-v0:
  env_kwargs:
    step_reward: 0.07          # returns in (0, 1) for the sigmoid critic (docs/ALGORITHM.md)
  n_timesteps: 5000
  policy: BlendedPolicy
  callback:
    - sb3_selfreflect.SelfReflectionCallback
    - sb3_selfreflect.monitoring.PaperFiguresCallback:
        every: 25
  learning_rate: 0.5
  actor_learning_rate: 50.0
  gamma: 0.9

# The paper's task: the camera world seen through DeepNRB features; the feature model is fitted
# (goal views + an exploratory run) into the file below the first time, then reused.
VisualHoming-v0:
  env_kwargs:
    layout: open
    forward_step: 0.12
    goal_radius: 0.4
    goal_heading_tolerance: 30.0
    terminate_on_success: false   # the agent decides it is home (DeepNRB >= 0.97)
  env_wrapper:
    - sb3_selfreflect.protocol.SimulatedVisualGoalWrapper:
        features: logs/visual_homing_features.npz
  callback:
    - sb3_selfreflect.SelfReflectionCallback
    - sb3_selfreflect.monitoring.PaperFiguresCallback:
        every: 5
  n_timesteps: 15000
  policy: BlendedPolicy
  learning_rate: 0.5
  actor_learning_rate: 0.04       # 50 / mean |F|^2 of the exploration images (~1200)
  gamma: 0.9
  exploration_initial_eps: 0.3
  exploration_fraction: 0.5
  success_key: null               # success = ended by the visual goal, not the simulator's ground truth
