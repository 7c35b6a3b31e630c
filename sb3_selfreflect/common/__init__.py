"""
What the algorithm and the experiments share: episode records, step-size schedules, atomic files
and checkpoints, torch's thread count.
"""
