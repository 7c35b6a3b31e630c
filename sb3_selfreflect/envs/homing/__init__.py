"""
VisualHoming-v0: the wheeled robot with a camera that must find home (the paper's world), its
arena, its oracle and its reflex.
"""
