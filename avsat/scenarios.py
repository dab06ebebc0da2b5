"""The seed's named settings, the single source for the CLI, notebooks and tests.

All values follow the seed's Section 6 (see ``shared/NOTES.md`` section 7).
"""

import math

import numpy as np

from .model import CarFollowingModel

__all__ = [
    "ACCEL_BOUND",
    "VELOCITY_BOUND",
    "default_model",
    "frequency_grid_hz",
]

#: Symmetric acceleration bound of the seed's Section 6.1 [m/s^2].
ACCEL_BOUND = 5.0
#: Symmetric oscillatory-speed bound: v in [0, 20] m/s at v_e = 10 m/s [m/s].
VELOCITY_BOUND = 10.0


def default_model(*, accel=False, velocity=False, **kwargs):
    """The seed's default controller: tau = 1 s, kd = 1 s^-2, kv = 2 s^-1.

    Parameters
    ----------
    accel : bool
        Add the acceleration limits ``+-ACCEL_BOUND`` [m/s^2].
    velocity : bool
        Add the speed limits [0, 20] m/s around v_e = 10 m/s, i.e.
        ``+-VELOCITY_BOUND`` [m/s] of oscillatory speed.
    **kwargs
        Passed to `CarFollowingModel` (e.g. ``actuation_delay``).

    Examples
    --------
    >>> default_model(accel=True, velocity=True)  # doctest: +NORMALIZE_WHITESPACE
    CarFollowingModel(kd=1.0, kv=2.0, time_gap=1.0, accel_limits=(-5.0, 5.0),
                      velocity_limits=(-10.0, 10.0))
    """
    inf = math.inf
    return CarFollowingModel(
        1.0, 2.0, 1.0,
        accel_limits=(-ACCEL_BOUND, ACCEL_BOUND) if accel else (-inf, inf),
        velocity_limits=(-VELOCITY_BOUND, VELOCITY_BOUND) if velocity else (-inf, inf),
        **kwargs)


def frequency_grid_hz(start=0.01, stop=0.5, num=50):
    """Frequencies [Hz] of the seed's range; the seed starts at 0, we at `start` > 0."""
    if not 0 < start < stop:
        raise ValueError(f"need 0 < start < stop, got start={start}, stop={stop}")
    return np.linspace(start, stop, num)
