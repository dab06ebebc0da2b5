"""The seed's named settings, the single source for the CLI, notebooks and tests.

All values follow the seed's Section 6 (see ``shared/NOTES.md`` section 7).
"""

import math

import numpy as np

from .model import CarFollowingModel

__all__ = [
    "ACCEL_BOUND",
    "ACCEL_RATIOS",
    "BOTH_RATIOS",
    "DF_CURVE_BOUNDS",
    "JUMP_AMPLITUDE",
    "JUMP_FREQUENCY_HZ",
    "MISJUDGED_ACCEL_AMPLITUDE",
    "MISJUDGED_FREQUENCY_HZ",
    "SENSITIVITY_FREQUENCY_HZ",
    "SENSITIVITY_RATIO",
    "VELOCITY_BOUND",
    "VELOCITY_RATIOS",
    "default_model",
    "frequency_grid_hz",
    "jump_resonance",
    "misjudged_amplitude",
    "misjudged_model",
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


#: R / a_bound of the four panels of the control-saturation figure (seed 6.1).
ACCEL_RATIOS = (0.1, 1.4, 2.7, 4.0)
#: R / v~_bound of the four panels of the state-saturation figure (seed 6.1).
VELOCITY_RATIOS = (0.1, 1.4, 2.7, 4.0)
#: (R / a_bound, R / v~_bound) of the both-saturations figure (seed 6.3).
#: With a_bound = 5 and v~_bound = 10 both ratios give the same R.
BOTH_RATIOS = ((0.1, 0.05), (1.4, 0.7), (2.7, 1.35), (4.0, 2.0))

#: Frequency range [Hz] and R / a_bound range of the sensitivity maps (seed 6.4).
SENSITIVITY_FREQUENCY_HZ = (0.1, 0.5)
SENSITIVITY_RATIO = (0.0, 8.0)

#: a_max values [m/s^2] of the DF-curve figure (symmetric limits, seed 3.2).
DF_CURVE_BOUNDS = (1.0, 2.0, 3.0, 5.0)

#: The misjudged-string-stability example (seed 6.5): the leader oscillates
#: with this acceleration amplitude [m/s^2] at this frequency [Hz].
MISJUDGED_ACCEL_AMPLITUDE = 3.0
MISJUDGED_FREQUENCY_HZ = 0.02


def misjudged_model(**kwargs):
    """The seed's linearly string-unstable truck (seed Section 6.5).

    tau = 0.4 s, kd = 1 s^-2, kv = 0.4 s^-1 (k3 = -0.8 s^-1), |a| <= 1 m/s^2,
    speeds in [0, 20] m/s around v_e = 10 m/s (v~ in [-10, 10] m/s).

    What `avsat.frequency_response` (``method='idf'``) says at the seed's
    R = 189.98 m (checked in ``tests/test_response.py``): linear
    ``|T| > 1`` from 0 to 0.196 Hz, while the IDF value stays
    ``<= 1`` from about 0.0102 Hz to 0.5 Hz (0.19 at 0.03 Hz, 0.92 at
    0.011 Hz), with both limits reached. At lower frequencies the verdict
    turns: below about 0.0102 Hz a (nearly) linear candidate comes back,
    with ``|F| = 1.0001 to 1.005`` (about ``|T|``) and is the value shown,
    next to a stable, heavily saturated candidate with ``|F|`` between
    about 1.2 and 5.3 (and an unstable one between them). So the DF itself
    calls the truck slightly string unstable below about 0.01 Hz. Between
    0.0102 and 0.03 Hz its single candidate has windup of the speed state;
    NOTES.md section 6 reports that simulation finds no periodic steady state
    there (at 0.02 Hz), so those DF values are not backed by a simulation.

    The same truck has a jump resonance: at 0.1 Hz and R = 1.8 m it has
    three candidates, B_a = 0.931 (linear, stable), 2.086 (unstable) and
    4.125 m/s^2 (stable), confirmed by simulation in
    ``tests/test_stability.py``.

    Examples
    --------
    >>> misjudged_model().k3
    -0.8
    """
    return CarFollowingModel(
        1.0, 0.4, 0.4, accel_limits=(-1.0, 1.0),
        velocity_limits=(-VELOCITY_BOUND, VELOCITY_BOUND), **kwargs)


def misjudged_amplitude():
    """Leader amplitude R = a_p / w^2 [m] of the misjudged example, 189.98 m.

    The seed holds this R over the whole frequency range.

    Examples
    --------
    >>> round(misjudged_amplitude(), 2)
    189.98
    """
    omega = 2 * np.pi * MISJUDGED_FREQUENCY_HZ
    return MISJUDGED_ACCEL_AMPLITUDE / omega**2


#: A jump-resonance point of the misjudged truck: three DF candidates
#: (stable, unstable, stable) at this frequency [Hz] and leader amplitude [m].
JUMP_FREQUENCY_HZ = 0.1
JUMP_AMPLITUDE = 1.8


def jump_resonance():
    """``(model, omega, amplitude)`` of the three-candidate case.

    The misjudged truck (`misjudged_model`) at 0.1 Hz and R = 1.8 m: a small
    linear candidate and a large saturated one, both stable, around an
    unstable middle one. Used by the locus figure, the candidates-vs-orbits
    figure and the coexistence tests.

    Examples
    --------
    >>> model, omega, amplitude = jump_resonance()
    >>> round(omega, 4), amplitude
    (0.6283, 1.8)
    """
    return misjudged_model(), 2 * np.pi * JUMP_FREQUENCY_HZ, JUMP_AMPLITUDE
