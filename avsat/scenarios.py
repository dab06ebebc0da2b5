"""The seed's named settings, the single source for the CLI, notebooks and tests.

All values follow the seed's Section 6.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .model import CarFollowingModel

if TYPE_CHECKING:
    from collections.abc import Callable

    import numpy.typing as npt

    from .platoon import Platoon

    #: ``(platoon, omega [rad/s], amplitude R [m])`` of a platoon scenario.
    PlatoonScenario = tuple[
        Platoon, npt.NDArray[np.float64], npt.NDArray[np.float64] | float
    ]

__all__ = [
    "ACCEL_BOUND",
    "ACCEL_RATIOS",
    "BOTH_RATIOS",
    "DF_CURVE_BOUNDS",
    "JUMP_AMPLITUDE",
    "JUMP_FREQUENCY_HZ",
    "MISJUDGED_ACCEL_AMPLITUDE",
    "MISJUDGED_FREQUENCY_HZ",
    "MISJUDGED_SIMULATION_FREQUENCY_HZ",
    "RESPONSE_FREQUENCY_HZ",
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


def default_model(
    *, accel: bool = False, velocity: bool = False, **kwargs: Any
) -> CarFollowingModel:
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


#: Frequency range [Hz] of the seed's frequency-response figures (Sections
#: 6.1, 6.3 and 6.5). The seed starts at 0; a forced response needs w > 0.
RESPONSE_FREQUENCY_HZ = (0.01, 0.5)


def frequency_grid_hz(
    start: float = RESPONSE_FREQUENCY_HZ[0],
    stop: float = RESPONSE_FREQUENCY_HZ[1],
    num: int = 50,
) -> npt.NDArray[np.float64]:
    """`num` frequencies [Hz] from `start` to `stop`, by default the seed's range.

    Examples
    --------
    >>> frequency_grid_hz(num=3)
    array([0.01 , 0.255, 0.5  ])
    """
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
#: Frequencies [Hz] where the misjudged example is simulated and its exact
#: orbits are sought: from the seed's 0.02 Hz up. Below it the truck is in
#: speed windup for most of the (long) period and a simulation is costly.
MISJUDGED_SIMULATION_FREQUENCY_HZ = (MISJUDGED_FREQUENCY_HZ, RESPONSE_FREQUENCY_HZ[1])


def misjudged_model(**kwargs: Any) -> CarFollowingModel:
    """The seed's linearly string-unstable truck (seed Section 6.5).

    tau = 0.4 s, kd = 1 s^-2, kv = 0.4 s^-1 (k3 = -0.8 s^-1), |a| <= 1 m/s^2,
    speeds in [0, 20] m/s around v_e = 10 m/s (v~ in [-10, 10] m/s).

    What `avsat.frequency_response` (``method='idf'``) and
    `avsat.oscillation_candidates` say at the seed's R = 189.98 m (checked
    in ``tests/test_response.py`` and below): linear ``|T| > 1`` from 0 to
    0.196 Hz, while the IDF value stays ``<= 1`` from about 0.0102 Hz to
    0.5 Hz (0.19 at 0.03 Hz, 0.92 at 0.011 Hz), with both limits reached.
    Below about 0.0102 Hz the verdict turns: ``|F| > 1``. From about 0.0101
    (0.01007) to 0.0102 Hz there is a single candidate, heavily saturated
    (both limits reached), with ``|F|`` up to 1.014. Several candidates
    exist only below about 0.0101 Hz: a mildly saturated one (B_a about
    1 to 1.5 m/s^2, ``|F| = 1.004 to 1.007``, about ``|T|``), which is the
    value shown, next to a stable, heavily saturated one with ``|F|`` from
    1.03 at 0.0099 Hz to 5.3 at 0.002 Hz (and an unstable one between
    them). So the DF itself calls the truck slightly string unstable below
    about 0.0102 Hz. Between 0.0102 and 0.03 Hz its single candidate has
    windup of the speed state; simulation (`avsat.simulate`) reports that it
    finds no periodic steady state there (at 0.02 Hz), so those DF values
    are not backed by a simulation.

    The same truck has a jump resonance: at 0.1 Hz and R = 1.8 m it has
    three candidates, B_a = 0.931 (linear, stable), 2.086 (unstable) and
    4.125 m/s^2 (stable), confirmed by simulation in
    ``tests/test_stability.py``.

    Examples
    --------
    >>> import numpy as np
    >>> misjudged_model().k3
    -0.8
    >>> from avsat import oscillation_candidates
    >>> truck, R = misjudged_model(), misjudged_amplitude()
    >>> def candidates(f):
    ...     return oscillation_candidates(truck, 2 * np.pi * f, R)
    >>> [len(candidates(f)) for f in (0.01006, 0.01007, 0.0102)]
    [3, 1, 1]
    >>> round(abs(candidates(0.01007)[0].response), 3)
    1.014
    >>> abs(candidates(0.0102)[0].response) < 1
    True
    """
    return CarFollowingModel(
        1.0, 0.4, 0.4, accel_limits=(-1.0, 1.0),
        velocity_limits=(-VELOCITY_BOUND, VELOCITY_BOUND), **kwargs)


def misjudged_amplitude() -> float:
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


def jump_resonance() -> tuple[CarFollowingModel, float, float]:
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


# --------------------------------------------------------------------------
# Platoons (`avsat.Platoon`, notebook 06, ``avsat platoon``)

__all__ += [
    "CAR_ACCEL_AMPLITUDE",
    "PLATOON_FREQUENCY_HZ",
    "UNSTABLE_AMPLITUDE",
    "UNSTABLE_FREQUENCY_HZ",
    "automated_truck",
    "mixed_platoon",
    "platoon_scenario",
    "string_unstable_platoon",
    "truck_behind_car",
]

#: Acceleration amplitude [m/s^2] of the passenger car that leads scenarios
#: (a) and (c): at frequency w its position amplitude is R = 3 / w^2.
CAR_ACCEL_AMPLITUDE = 3.0
#: Frequencies [Hz] of scenarios (a) and (c). They start at 0.05 Hz, where the
#: car's speed amplitude 3 / w = 9.5 m/s still fits the speed range [0, 20] m/s
#: around v_e = 10 m/s; below it the car itself could not oscillate so.
PLATOON_FREQUENCY_HZ = (0.05, 0.5)
#: Frequencies [Hz] and leader amplitude R [m] of scenario (b).
UNSTABLE_FREQUENCY_HZ = (0.02, 0.5)
UNSTABLE_AMPLITUDE = 1.0


def _speed_limits():
    return (-VELOCITY_BOUND, VELOCITY_BOUND)


def automated_truck(**kwargs: Any) -> CarFollowingModel:
    """The automated truck of the seed's introduction: |a| <= 1 m/s^2.

    It runs the seed's default, linearly string-stable controller (tau = 1 s,
    kd = 1 s^-2, kv = 2 s^-1, so ``|T| <= 1``), with speeds in [0, 20] m/s
    around v_e = 10 m/s. Behind the 3 m/s^2 car its linear command would be
    ``3 |T(jw)|``: 2.7 m/s^2 at 0.05 Hz, 2 m/s^2 at 0.2 Hz, 1.5 m/s^2 at
    0.5 Hz, all beyond its 1 m/s^2 (the seed: "an acceleration command
    ranging from -2 to 2 m/s^2 ... still surpasses the acceleration limits").

    Examples
    --------
    >>> automated_truck()  # doctest: +NORMALIZE_WHITESPACE
    CarFollowingModel(kd=1.0, kv=2.0, time_gap=1.0, accel_limits=(-1.0, 1.0),
                      velocity_limits=(-10.0, 10.0))
    """
    kwargs.setdefault("name", "truck")
    return CarFollowingModel(1.0, 2.0, 1.0, accel_limits=(-1.0, 1.0),
                             velocity_limits=_speed_limits(), **kwargs)


def _omega(band, num):
    if not (isinstance(num, (int, np.integer)) and num >= 1):
        raise ValueError(f"num must be an integer >= 1, got {num!r}")
    return 2 * np.pi * np.linspace(*band, num)


def truck_behind_car(num: int = 46) -> PlatoonScenario:
    """Scenario (a): ``(platoon, omega, amplitude)``, the truck behind the car.

    `automated_truck` follows a passenger car oscillating with 3 m/s^2 of
    acceleration amplitude, so R = 3 / w^2 [m] at each of `num` frequencies
    over `PLATOON_FREQUENCY_HZ`. Linearly string stable, and saturated at
    every frequency.

    Examples
    --------
    >>> import numpy as np
    >>> platoon, omega, amplitude = truck_behind_car(num=3)
    >>> platoon.n_vehicles, np.round(amplitude, 2)
    (1, array([30.4,  1. ,  0.3]))
    """
    from .platoon import Platoon

    omega = _omega(PLATOON_FREQUENCY_HZ, num)
    return (Platoon([automated_truck()], name="truck_behind_car"), omega,
            CAR_ACCEL_AMPLITUDE / omega**2)


def string_unstable_platoon(n_vehicles: int = 10, num: int = 49) -> PlatoonScenario:
    """Scenario (b): ``(platoon, omega, amplitude)``, ten misjudged trucks.

    `misjudged_model` (linearly string unstable below 0.196 Hz, ``max |T| =
    1.435`` at 0.13 Hz) `n_vehicles` times behind a leader of amplitude
    `UNSTABLE_AMPLITUDE` = 1 m at `num` frequencies over
    `UNSTABLE_FREQUENCY_HZ`. Linear theory multiplies the amplitude by
    ``|T|`` per vehicle (22 m at the tenth at 0.11 Hz); the limits bound it
    (2.65 m there, by the IDF cascade).

    Examples
    --------
    >>> platoon, omega, amplitude = string_unstable_platoon(num=2)
    >>> platoon.n_vehicles, amplitude
    (10, 1.0)
    """
    from .platoon import Platoon

    return (Platoon([misjudged_model()] * n_vehicles, name="string_unstable"),
            _omega(UNSTABLE_FREQUENCY_HZ, num), UNSTABLE_AMPLITUDE)


def mixed_platoon(num: int = 46) -> PlatoonScenario:
    """Scenario (c): ``(platoon, omega, amplitude)``, a mixed string.

    Behind the 3 m/s^2 car of scenario (a) (R = 3 / w^2 over
    `PLATOON_FREQUENCY_HZ`), with speeds in [0, 20] m/s around 10 m/s for all:

    1. a car AV, the seed's default gains, ``|a| <= 3`` m/s^2;
    2. a loaded truck, default gains with tau = 1.5 s, a in [-2, 1] m/s^2
       (brakes harder than it accelerates: asymmetric limits);
    3. a car AV with 0.2 s actuation delay, kd = 0.8, kv = 1.6, tau = 1 s,
       a in [-3, 2.5] m/s^2;
    4. a bus, kd = 0.6, kv = 1.2, tau = 1.2 s, ``|a| <= 1.5`` m/s^2;
    5. an aggressive car AV, kd = 1, kv = 0.6, tau = 0.6 s (linearly string
       unstable, ``max |T| = 1.105`` at 0.1 Hz), ``|a| <= 3`` m/s^2.

    The truck's asymmetric limits give its command a bias that the seed's DF
    ignores; the bias-aware ``'didf'`` cascade accounts for it.

    Examples
    --------
    >>> platoon, omega, amplitude = mixed_platoon(num=2)
    >>> [m.name for m in platoon.models]
    ['car', 'truck', 'car_delay', 'bus', 'car_aggressive']
    """
    from .platoon import Platoon

    limits = _speed_limits()
    models = [
        CarFollowingModel(1.0, 2.0, 1.0, accel_limits=(-3.0, 3.0),
                          velocity_limits=limits, name="car"),
        CarFollowingModel(1.0, 2.0, 1.5, accel_limits=(-2.0, 1.0),
                          velocity_limits=limits, name="truck"),
        CarFollowingModel(0.8, 1.6, 1.0, accel_limits=(-3.0, 2.5),
                          velocity_limits=limits, actuation_delay=0.2,
                          name="car_delay"),
        CarFollowingModel(0.6, 1.2, 1.2, accel_limits=(-1.5, 1.5),
                          velocity_limits=limits, name="bus"),
        CarFollowingModel(1.0, 0.6, 0.6, accel_limits=(-3.0, 3.0),
                          velocity_limits=limits, name="car_aggressive"),
    ]
    omega = _omega(PLATOON_FREQUENCY_HZ, num)
    return Platoon(models, name="mixed"), omega, CAR_ACCEL_AMPLITUDE / omega**2


#: The platoon scenarios by name (the CLI's and notebook 06's choices).
PLATOON_SCENARIOS: dict[str, Callable[..., PlatoonScenario]] = {
    "truck": truck_behind_car, "unstable": string_unstable_platoon,
    "mixed": mixed_platoon}


def platoon_scenario(name: str, num: int | None = None) -> PlatoonScenario:
    """``(platoon, omega, amplitude)`` of scenario 'truck', 'unstable' or 'mixed'.

    Examples
    --------
    >>> platoon_scenario('truck', num=2)[0].n_vehicles
    1
    """
    if name not in PLATOON_SCENARIOS:
        raise ValueError(f"scenario must be one of {sorted(PLATOON_SCENARIOS)}, "
                         f"got {name!r}")
    function = PLATOON_SCENARIOS[name]
    return function() if num is None else function(num=num)


# --------------------------------------------------------------------------
# Beyond the seed: actuator lag, feed-forward, jerk limits (`avsat reproduce`
# figure ``actuator_lag_and_jerk``, notebook 07)

__all__ += [
    "COEXISTING_AMPLITUDE",
    "COEXISTING_FREQUENCY_HZ",
    "LAG_MAP_AMPLITUDE",
    "LAG_MAP_FREQUENCY_HZ",
    "LAG_VALUES",
    "coexisting_orbits",
    "lagged_model",
]

#: Actuator lags tau_a [s] of the lag figure's rows.
LAG_VALUES = (0.0, 0.2, 0.5)
#: Frequencies [Hz] and leader amplitudes R [m] of the lag figure's maps:
#: the band where this controller's limits start to be reached.
LAG_MAP_FREQUENCY_HZ = (0.02, 0.12)
LAG_MAP_AMPLITUDE = (1.0, 40.0)
#: A point where a small and a large stable orbit coexist (|F| > 1 on the
#: large one), with and without the 0.5 s lag.
COEXISTING_FREQUENCY_HZ = 0.05
COEXISTING_AMPLITUDE = 28.0


def lagged_model(actuator_lag: float = 0.5, **kwargs: Any) -> CarFollowingModel:
    """A linearly string-stable controller with an actuator lag.

    The seed's controller with kd = 0.8 s^-2, kv = 1.0 s^-1, time gap 1.2 s
    and a in [-3, 2] m/s^2 (an asymmetric truck-like limit), with a
    first-order lag `actuator_lag` [s] from the saturated command to the
    realised acceleration. ``|T(jw)| < 1`` at every frequency for the lags
    of `LAG_VALUES` (it tends to 1 as omega -> 0), so linear theory calls it
    string stable.

    Parameters
    ----------
    actuator_lag : float
        tau_a [s], >= 0.
    **kwargs
        Passed to `CarFollowingModel` (e.g. ``jerk_limits``,
        ``feedforward_gain``, ``velocity_limits``).

    Examples
    --------
    >>> from avsat.scenarios import lagged_model
    >>> lagged_model()  # doctest: +NORMALIZE_WHITESPACE
    CarFollowingModel(kd=0.8, kv=1.0, time_gap=1.2, accel_limits=(-3.0, 2.0),
                      actuator_lag=0.5)
    """
    return CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3.0, 2.0),
                             actuator_lag=actuator_lag, **kwargs)


def coexisting_orbits(
    actuator_lag: float = 0.5,
) -> tuple[CarFollowingModel, float, float]:
    """``(model, omega, amplitude)`` where two stable orbits coexist.

    `lagged_model` at `COEXISTING_FREQUENCY_HZ` and R =
    `COEXISTING_AMPLITUDE`: a small orbit (|F| = 0.96), a saddle and a large
    orbit with |F| = 1.08, which the follower reaches from rest: the limits
    amplify the oscillation where the linear |T| = 0.93 calls it attenuated.
    Without the lag (``actuator_lag=0``) the two stable orbits coexist
    too, and rest goes to the small one.

    Examples
    --------
    >>> from avsat.scenarios import coexisting_orbits
    >>> model, omega, amplitude = coexisting_orbits()
    >>> round(omega, 4), amplitude
    (0.3142, 28.0)
    """
    return (lagged_model(actuator_lag), 2 * np.pi * COEXISTING_FREQUENCY_HZ,
            COEXISTING_AMPLITUDE)
