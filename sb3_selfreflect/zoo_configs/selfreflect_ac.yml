# SelfReflectAC, rl-zoo3 format:
#   sb3-selfreflect train --algo selfreflect_ac --env GridHoming-v0 --conf-file zoo_configs/selfreflect_ac.yml
# An entry names only what differs from SelfReflectAC's constructor defaults (tests check it);
# the VisualHoming-v0 world is the registered one, the paper's (and the protocol's).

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
  env_kwargs:  # the registered world is the paper's (and the protocol's)
    terminate_on_success: false   # the agent decides it is home (the home test, fitted beside the features)
  env_wrapper:
    - sb3_selfreflect.vision.simulated.SimulatedVisualGoalWrapper:
        features: logs/visual_homing_features.npz
  callback:
    - sb3_selfreflect.SelfReflectionCallback:  # the protocol's reflection (REFLECTION_PRESET)
        replay_sweeps: 3
    - sb3_selfreflect.selfreflect_ac.monitoring.PaperFiguresCallback:
        every: 5
  n_timesteps: 15000
  policy: BlendedPolicy
  # The protocol's SelfReflectAC: the constructor's defaults on the paper's reward mix, ε 0.05 from
  # the first episode (sb3-selfreflect paper --paper-configuration runs the paper's).
  exploration_episodes: 30
  exploration_initial_eps: 0.05
  success_key: null               # success = ended by the visual goal, not the simulator's ground truth
