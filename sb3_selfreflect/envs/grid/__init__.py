"""GridHoming-v0: a small grid version of the homing task, for fast tests and benchmarks."""
