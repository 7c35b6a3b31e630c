"""Experiments and the command line: the paper's protocol, the robot's commands, rl-zoo3 glue, ``sb3-selfreflect``."""
