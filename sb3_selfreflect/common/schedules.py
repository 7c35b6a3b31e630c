"""Step sizes given as a number, a callable of the progress remaining, or an rl-zoo3 string."""

import math

from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import FloatSchedule, LinearSchedule


def as_schedule(value: float | str | Schedule, name: str) -> FloatSchedule:
    """
    Turn a hyperparameter into a schedule of the progress remaining (1 at the start, 0 at the end).

    rl-zoo3 converts ``lin_<x>`` only for the hyperparameters it knows (``learning_rate`` ...),
    so SelfReflectAC parses the strings itself for the others (``actor_learning_rate``).

    :param value: a non-negative number, a callable, or ``"lin_<initial>"`` (linear decay to 0)
    :param name: the hyperparameter's name, for the error message
    :return: the schedule
    """
    if isinstance(value, str):
        kind, _, number = value.partition("_")
        try:
            initial = float(number)
        except ValueError:
            initial = None
        if kind != "lin" or initial is None:
            raise ValueError(f"{name}={value!r}: expected a number, a callable or 'lin_<initial value>'")
        if not 0 <= initial < math.inf:
            raise ValueError(f"{name}={value!r}: a step size must be a finite number >= 0")
        value = LinearSchedule(initial, 0.0, 1.0)
    if isinstance(value, bool) or not (isinstance(value, int | float) or callable(value)):
        raise ValueError(f"{name}={value!r}: expected a number, a callable or 'lin_<initial value>'")
    if isinstance(value, int | float) and not 0 <= value < math.inf:
        raise ValueError(f"{name}={value!r}: a step size must be a finite number >= 0")
    return FloatSchedule(value)
