"""
The real LEGO NXT robot: its link (nxt-python), its VecEnv, the camera reader, the transition log,
and the digital twin that stands in for it.

Nothing in the worlds imports this package: the hardware link loads only when asked for.
"""
