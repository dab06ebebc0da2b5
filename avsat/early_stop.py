"""Early verdicts for steady-state runs that cannot settle (``early_stop=True``).

A simulated steady state is recognised when the per-period harmonics stop
changing (`avsat.steady_state`). Some runs never get there: at low
frequency and large leader amplitude the seed's loop winds up against both
of its limits, and its exact periodic orbits are *neutral* (a Floquet
multiplier of modulus 1, see `avsat.orbits`). The run then drifts along the
family of orbits by metres per period, without contracting, until its
period budget (400 by default) is spent. Such points are a few per cent of a
map, but each batch that holds one pays for all of its periods.

`EarlyVerdicts` stops them early, and only on proof, never on a guess from a
slow contraction (a contraction estimate alone gives up on points that do
settle, slowly). Every `CHECK_EVERY` periods from `FIRST_CHECK` to
`LAST_CHECK`, a running case is examined when

1. *it is not contracting*: its relative change per period (the monitor's
   lag-1 change) is above `rtol` and has not halved over the last `WINDOW`
   periods, so it is
   contracting by a factor above ``0.5 ** (1 / WINDOW)`` per period, if at
   all; cheap, and only a filter: the verdict needs the next two points;
2. *an exact orbit holds it*: Newton's method on the exact period map
   (`avsat.piecewise`, `avsat.orbit_search`), started from the run's state at
   the end of the period (leader phase 0), converges to a period-1 orbit
   within `ORBIT_RADIUS` of that state (in `avsat.orbit_search.state_scale`
   units), and the largest modulus of its Floquet multipliers is within
   `NEUTRAL_TOLERANCE` (1e-3) of 1: no perturbation of the orbit decays;
   but no multiplier of that modulus may lie within `SUBHARMONIC_ANGLE` of
   a k-th root of unity, 2 <= k <= ``max_order`` (-1, ``exp(+-2 pi j /
   3)``, ``+-j``), where subharmonic orbits branch off, on which a run may
   still settle: the seed's map has period-3 points whose orbit has
   multipliers at 120.1 degrees and whose runs take 150-380 periods to
   lock on. What is left is windup (a multiplier at +1, a family of
   orbits along which the run drifts) and turning about the orbit (a
   complex pair elsewhere on the unit circle);
3. *it cannot settle in the budget*: near that orbit no perturbation decays
   faster than ``rho = max(|mu|_max, 1 - NEUTRAL_TOLERANCE)`` per period, so
   the change can at best fall to ``change * rho ** remaining`` by the end of
   the budget; the verdict needs that to stay above `rtol`, where the
   monitor would call the run settled.

A case passing all three is *neutral*: kind ``'neutral'`` (code
`avsat.steady_state.NEUTRAL`), no F (as for any run that did not settle),
the periods it ran, and the multiplier behind the verdict. A case
that fails 2 or 3 runs on as before. It is examined again at a later check
while it stays stuck, at most `MAX_EXAMINATIONS` times in all, and never
again once Newton has found it near an orbit that is not neutral (an
attracting one, on which the run settles or contracts too slowly to, or an
unstable one, as the windup orbits of a loop with actuator lag): the same
orbit would be found again. After
`LAST_CHECK` a case runs to its budget. These limits only bound the cost
(a Newton solve on a ten-vehicle string costs a tenth of a second): they
can withhold a verdict, never give one. A run
that does settle is never touched: a case's trajectory never depends on
the other cases of its batch, so every settled point gives the same value,
kind and periods under either setting (checked over a 200 x 200 map in
``benchmarks/bench_scale.py``, and in the tests).

Diverged runs (harmonics not finite, or above 1e8 R) are stopped by the
monitor itself, with or without early verdicts. A run that is stuck near an
unstable orbit (torus, subharmonic or chaotic motion) gets no early verdict:
none of those can be proved cheaply from one state, so it runs its budget
and ends ``'not settled'``.

The exact period map needs a loop without delays: on a loop with delays
(a delay-differential equation) no case is examined, and the runs go to
their budget as with ``early_stop=False``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from . import orbit_search
from . import steady_state as ss

if TYPE_CHECKING:
    import numpy.typing as npt

    from .loop import SaturatedLoop

__all__ = ["CHECK_EVERY", "FIRST_CHECK", "LAST_CHECK", "MAX_EXAMINATIONS",
           "NEUTRAL_TOLERANCE", "ORBIT_RADIUS", "SUBHARMONIC_ANGLE", "WINDOW",
           "EarlyVerdicts", "checked_flag", "first_check"]

#: Multipliers within this of modulus 1 make an orbit neutral.
NEUTRAL_TOLERANCE = 1e-3
#: Periods between two checks.
CHECK_EVERY = 25
#: The first check, where the budget allows (`first_check`). Most runs that
#: settle slowly have settled by then and are never examined: on the seed's
#: 200 x 200 map a first check at 75 rather than 25 halves the Newton solves
#: and gives the same verdicts, each at most 50 periods later.
FIRST_CHECK = 75
#: The last period at which a case is checked: every verdict comes by then.
LAST_CHECK = 100
#: Periods over which a case's change must not have halved to be examined.
WINDOW = 20
#: Largest distance from the run's state to the orbit behind a verdict.
ORBIT_RADIUS = 0.5
#: A multiplier within this angle [rad] of a k-th root of unity (2 <= k <=
#: max_order) may lead to a subharmonic lock: no verdict there.
SUBHARMONIC_ANGLE = 0.1
#: Newton's settings on the period map: the tolerance of
#: `avsat.periodic_orbits`, fewer iterations (from within `ORBIT_RADIUS` of a
#: neutral orbit of the seed's map Newton converges in at most 5; a run far
#: from any orbit should not cost 40).
_NEWTON = {"tol": 1e-11, "max_iterations": 10}
#: Newton solves per case at most.
MAX_EXAMINATIONS = 2
#: What `EarlyVerdicts._neutral_orbit` returns for an orbit found near the
#: run that is not neutral (the case is not examined again).
_NOT_NEUTRAL = "not neutral"


def checked_flag(early_stop: object) -> bool:
    """The ``early_stop`` argument of the simulators, checked.

    Raises
    ------
    TypeError
        For anything but True or False.

    Examples
    --------
    >>> checked_flag(False)
    False
    """
    if not isinstance(early_stop, (bool, np.bool_)):
        raise TypeError(f"early_stop must be True or False, got {early_stop!r}")
    return bool(early_stop)


def first_check(max_periods: int) -> int:
    """The first period at which cases are examined, for a budget of periods.

    `FIRST_CHECK`, or earlier (a multiple of `CHECK_EVERY`, at least one)
    where the budget is short: at most half of it, so that a verdict still
    saves periods.
    """
    half = (int(max_periods) // 2) // CHECK_EVERY * CHECK_EVERY
    return max(CHECK_EVERY, min(FIRST_CHECK, half))


class EarlyVerdicts:
    """Neutral verdicts for a batch of steady-state runs (see the module).

    Parameters
    ----------
    loop : SaturatedLoop
        The loop every case runs.
    size : int
        Cases in the batch.
    rtol : float
        The monitor's relative tolerance.
    max_periods : int
        The period budget per case.
    max_order : int, optional
        The largest subharmonic order the monitor recognises (default 4).

    Attributes
    ----------
    active : bool
        False for a loop with delays: nothing is ever examined.
    multiplier : ndarray of complex
        Per case, the Floquet multiplier of largest modulus of the orbit
        behind its neutral verdict (+1 for windup; a complex pair on the
        unit circle where the run turns about the orbit); NaN for the
        others.
    examined : int
        Cases examined with Newton's method so far (a case checked twice
        counts twice).

    Examples
    --------
    >>> import numpy as np
    >>> from avsat.scenarios import default_model
    >>> from avsat.simulate import simulated_frequency_response
    >>> model = default_model(accel=True, velocity=True)
    >>> resp = simulated_frequency_response(model, 2 * np.pi * 0.1, 20.0)
    >>> resp.kind.tolist(), bool(resp.periods.max() <= LAST_CHECK)
    (['neutral'], True)
    >>> bool(np.all(abs(abs(resp.verdict_multiplier) - 1) <= NEUTRAL_TOLERANCE))
    True
    """

    def __init__(self, loop: SaturatedLoop, size: int, *, rtol: float,
                 max_periods: int, max_order: int = 4) -> None:
        self.loop = loop
        self.active = loop.view.q == 0
        self.rtol = float(rtol)
        self.max_periods = int(max_periods)
        self.reference = np.full(size, np.nan)
        # Examinations left per case (0 once found near an orbit not neutral).
        self.left = np.full(size, MAX_EXAMINATIONS)
        self.multiplier = np.full(size, np.nan, dtype=complex)
        self.examined = 0
        self._subharmonic_angles = np.array(sorted(
            {2 * np.pi * j / k for k in range(2, int(max_order) + 1)
             for j in range(1, k // 2 + 1)}))
        self._maps: dict[float, Any] = {}

    def select(self, keep: npt.NDArray[np.bool_] | npt.NDArray[np.intp]) -> None:
        """Keep only the cases in `keep` (index array or mask)."""
        self.reference = self.reference[keep]
        self.left = self.left[keep]
        self.multiplier = self.multiplier[keep]

    def update(self, periods: int, running: npt.NDArray[np.bool_],
               change: npt.NDArray[np.float64], omega: npt.NDArray[np.float64],
               amplitude: npt.NDArray[np.float64],
               state: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        """After a period's monitor update: the mask of the neutral cases.

        Parameters
        ----------
        periods : int
            Periods completed.
        running : ndarray of bool
            Cases still running.
        change : ndarray
            Their lag-1 relative change (`SteadyStateMonitor.last_change`;
            for a string, the largest over its running vehicles).
        omega, amplitude : ndarray
            Per case [rad/s] and [m].
        state : ndarray, shape (n_states, n_cases)
            The loop's states at the end of the period (leader phase 0).
        """
        neutral = np.zeros(running.shape, dtype=bool)
        if not self.active or periods > LAST_CHECK:
            return neutral
        if (periods + WINDOW) % CHECK_EVERY == 0:
            self.reference = np.array(change, dtype=float)
        remaining = self.max_periods - periods
        if (periods % CHECK_EVERY or remaining <= 0
                or periods < first_check(self.max_periods)):
            return neutral
        with np.errstate(invalid="ignore"):
            stuck = (running & (self.left > 0) & np.isfinite(change)
                     & (change > self.rtol) & (change > 0.5 * self.reference))
        for case in np.flatnonzero(stuck):
            self.left[case] -= 1
            multiplier = self._neutral_orbit(float(omega[case]),
                                             float(amplitude[case]), state[:, case],
                                             float(change[case]), remaining)
            if multiplier is _NOT_NEUTRAL:
                self.left[case] = 0
            elif multiplier is not None:
                neutral[case] = True
                self.multiplier[case] = multiplier
        return neutral

    def mark(self, monitor: ss.SteadyStateMonitor, omega: npt.NDArray[np.float64],
             amplitude: npt.NDArray[np.float64],
             state: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        """`update` for one loop's monitor, whose neutral cases it marks."""
        neutral = self.update(monitor.periods, monitor.status == ss.RUNNING,
                              monitor.last_change, omega, amplitude, state)
        monitor.status[neutral] = ss.NEUTRAL
        return neutral

    def _period_map(self, omega):
        from .piecewise import PiecewiseLinearLoop

        found = self._maps.get(omega)
        if found is None:
            found = self._maps[omega] = PiecewiseLinearLoop(self.loop, omega)
        return found

    def _neutral_orbit(self, omega, amplitude, x, change, remaining):
        """The largest multiplier of the neutral orbit that holds x.

        None where there is none; `_NOT_NEUTRAL` where Newton found an orbit
        near x that is not neutral (attracting or unstable).
        """
        if not np.all(np.isfinite(x)):
            return None
        self.examined += 1
        period_map = self._period_map(omega)
        shot = orbit_search._newton(period_map, x, amplitude, **_NEWTON)
        if not shot.converged:
            return None
        scale = orbit_search.state_scale(period_map, amplitude)
        if np.linalg.norm((shot.state - x) / scale) > ORBIT_RADIUS:
            return None
        multipliers = np.array(orbit_search._multipliers(
            orbit_search.monodromy(period_map, shot.run)))
        modulus = abs(multipliers[0])
        if abs(modulus - 1.0) > NEUTRAL_TOLERANCE:
            return _NOT_NEUTRAL
        # Where a multiplier on the unit circle is a k-th root of unity
        # (2 <= k <= max_order: -1, exp(+-2 pi j / 3), +-j) a subharmonic
        # orbit branches off, on which the run may still settle, slowly.
        critical = multipliers[np.abs(multipliers) >= 1.0 - NEUTRAL_TOLERANCE]
        angles = np.abs(np.angle(critical))[:, None]
        if np.any(np.abs(angles - self._subharmonic_angles) <= SUBHARMONIC_ANGLE):
            return None
        rho = max(modulus, 1.0 - NEUTRAL_TOLERANCE)
        if change * rho ** remaining <= self.rtol:
            return None
        return complex(multipliers[0])
