"""What the algorithm and the experiments share: the episode record, step-size schedules, atomic checkpoints."""
