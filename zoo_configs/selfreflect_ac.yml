# SelfReflectAC, rl-zoo3 format:
#   sb3-selfreflect train --algo selfreflect_ac --env GridHoming-v0 --conf-file zoo_configs/selfreflect_ac.yml
# An entry names only what differs from SelfReflectAC's constructor defaults (tests check it);
# the VisualHoming-v0 world is the protocol's (sb3_selfreflect.experiments.protocol.PROTOCOL_WORLD).

# A vector-observation world: one-hot cell and heading, the world's own sparse 0/1 reward.
GridHoming-v0:
  n_timesteps: 10000
  policy: BlendedPolicy
  callback:
    - sb3_selfreflect.SelfReflectionCallback
    - sb3_selfreflect.selfreflect_ac.monitoring.PaperFiguresCallback:
        every: 25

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
    - sb3_selfreflect.vision.simulated.SimulatedVisualGoalWrapper:
        features: logs/visual_homing_features.npz
  callback:
    - sb3_selfreflect.SelfReflectionCallback
    - sb3_selfreflect.selfreflect_ac.monitoring.PaperFiguresCallback:
        every: 5
  n_timesteps: 15000
  policy: BlendedPolicy
  # The paper's configuration (sb3_selfreflect.paper_hyperparameters), as the protocol runs it.
  learning_rate: 0.5
  actor_learning_rate: 0.04       # 50 / mean |F|^2 of the exploration images (~1200)
  gamma: 0.9
  trace_lambda: 0.9
  trace_mode: conjugate
  cut_traces_on_exploration: false
  scale_rewards: false
  kappa: null
  overshoot_bound: obgd
  exploration_initial_eps: 0.3
  policy_kwargs: "dict(net_arch=[], with_bias=False, normalize_features=False, actor_activation='sigmoid',
    critic_activation='sigmoid', critic_head='weighted')"
  success_key: null               # success = ended by the visual goal, not the simulator's ground truth
