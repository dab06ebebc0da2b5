"""Early verdicts for steady-state runs that cannot settle (``early_stop=True``).

A simulated steady state is recognised when the per-period harmonics stop
changing (`avsat.steady_state`). Some runs never get there within their
period budget (400 by default): at low frequency and large leader amplitude
the seed's loop winds up against both of its limits, and its exact periodic
orbits are *neutral* (Floquet multipliers of modulus 1, see `avsat.orbits`);
a loop with actuator lag turns about an *unstable* orbit there; and near
either, some runs contract onto an attracting orbit too slowly to settle in
the budget. Such points are a few per cent of a map, but each batch that
holds one pays for all of its periods.

`EarlyVerdicts` stops them early, and only on the exact orbit that holds the
run, never on a guess from a slow contraction (a contraction estimate alone
gives up on points that do settle, slowly). Every `CHECK_EVERY` periods
from `FIRST_CHECK` to `LAST_CHECK`, a running case is examined when

1. *it is stuck*: its relative change per period (the monitor's lag-1
   change) is above `rtol`, has not halved over the last `WINDOW` periods,
   and would not fall to `rtol` within the budget at the rate it fell over
   them; cheap, and only a filter (it can withhold a verdict, never give
   one);
2. *an exact orbit holds it*: Newton's method on the exact period map P
   (`avsat.piecewise`, `avsat.orbit_search`), started from the run's state
   x at the end of the period (leader phase 0), converges to a period-1
   orbit within `ORBIT_RADIUS` of x (in `avsat.orbit_search.state_scale`
   units). Its Floquet multipliers mu (largest modulus first) decide:

   - ``| |mu|_max - 1 | <= NEUTRAL_TOLERANCE`` (1e-3): no perturbation of
     the orbit decays; the change can at best fall to ``change * rho **
     remaining`` by the end of the budget, ``rho = max(|mu|_max, 1 -
     NEUTRAL_TOLERANCE)``, and where that stays above `rtol` the run is
     **neutral**: windup (a multiplier at +1, a family of orbits along
     which the run drifts) or turning about the orbit (a complex pair on
     the unit circle: the seed's period map preserves area where a limit
     holds the loop all period, since every saturated mode of its loop has
     zero divergence; there no orbit attracts);
   - ``|mu|_max > 1 + NEUTRAL_TOLERANCE`` with a complex pair: the run turns
     about an unstable orbit and cannot settle on it: **quasi-periodic**
     (an invariant circle of the period map, or a lock of an order above
     ``max_order``, which the monitor cannot call settled either). A real
     unstable multiplier gets no verdict: along it the run leaves the orbit
     and may settle elsewhere;
   - ``|mu|_max < 1 - NEUTRAL_TOLERANCE``: the orbit attracts, and the run
     is **slow** where even the fastest decay the linearised map allows
     (`EarlyVerdicts._too_slow`) leaves its change above `rtol` at the end
     of the budget;
3. *no subharmonic orbit can catch it*: where a multiplier of modulus near
   or above 1 lies within `SUBHARMONIC_ANGLE` of a k-th root of unity, 2 <=
   k <= ``max_order`` (-1, ``exp(+-2 pi j / 3)``, ``+-j``), an orbit of
   period k branches off, on which the run may still lock (the seed's map
   has period-3 orbits beside a period-1 orbit turning by 120.1 degrees,
   whose runs take 150-380 periods to lock on). Newton's method on the
   period-k map P^k from x then looks for it; where it finds an orbit
   within `ORBIT_RADIUS` that is not a period-1 orbit and attracts, the
   run gets no verdict. On the seed's and the lagged loop's 200 x 200 maps
   every run that locks on after period 100 (21 of them) is found so: at
   period 100 each is within 2.3e-3 of its attracting period-3 orbit.

A case passing all three gets its kind (codes `avsat.steady_state.NEUTRAL`,
`~avsat.steady_state.QUASI_PERIODIC`, `~avsat.steady_state.SLOW`), no F (as
for any run that did not settle), the periods it ran, and the multiplier
of largest modulus of the orbit behind the verdict. A case that fails runs
on as before. It is examined again at a later check while it stays stuck,
at most `MAX_EXAMINATIONS` times in all, and never again once Newton has
found it near an orbit that gives no verdict (an attracting one on which it
can still settle, an unstable one with a real multiplier, a subharmonic
lock): the same orbit would be found again. After `LAST_CHECK` a case runs
to its budget. These limits only bound the cost (a Newton solve on a
ten-vehicle string costs a tenth of a second): they can withhold a
verdict, never give one. A run that does settle is never touched: a case's
trajectory never depends on the other cases of its batch, so every settled
point gives the same value, kind and periods under either setting (checked
over 200 x 200 maps of both loops in ``benchmarks/bench_scale.py``, and in
the tests).

Soundness is that of the orbits: each verdict rests on an exact orbit near
the run and its multipliers, and on the linearised map about it, not on how
fast the run itself happened to change. It does not exclude an attractor
far from the run, which no local computation can.

Diverged runs (harmonics not finite, or above 1e8 R) are stopped by the
monitor itself, with or without early verdicts. A run far from every
period-1 orbit (chaotic motion, or a torus about no orbit Newton reaches)
gets no early verdict: it runs its budget and ends ``'not settled'``.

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
#: max_order) may lead to a subharmonic lock: the period-k map is searched
#: for an attracting orbit near the run before a verdict there.
SUBHARMONIC_ANGLE = 0.1
#: Newton's settings on the period map: the tolerance of
#: `avsat.periodic_orbits`, fewer iterations (from within `ORBIT_RADIUS` of a
#: neutral orbit of the seed's map Newton converges in at most 5; a run far
#: from any orbit should not cost 40).
_NEWTON = {"tol": 1e-11, "max_iterations": 10}
#: Examinations per case at most (each one Newton solve on the period map,
#: and at a resonance one on each resonant period-k map).
MAX_EXAMINATIONS = 2
#: A period-k orbit whose one-period step moves it farther than this (in
#: `avsat.orbit_search.state_scale` units) is not a period-1 orbit.
_DISTINCT = 1e-6
#: What `EarlyVerdicts._examine` returns for a run that will get no verdict
#: (the case is not examined again).
_GIVE_UP = "give up"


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
    """Early verdicts for a batch of steady-state runs (see the module).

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
    code : ndarray of int
        Per case, the `avsat.steady_state` code of its verdict (NEUTRAL,
        QUASI_PERIODIC or SLOW); RUNNING for the others.
    multiplier : ndarray of complex
        Per case, the Floquet multiplier of largest modulus of the period-1
        orbit behind its verdict (+1 for windup; one of a complex pair on
        the unit circle where the run turns about a neutral orbit, outside
        it for quasi-periodic, inside for slow); NaN for the others.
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
        # Examinations left per case (0 once found near an orbit that gives
        # no verdict).
        self.left = np.full(size, MAX_EXAMINATIONS)
        self.multiplier = np.full(size, np.nan, dtype=complex)
        self.code = np.full(size, ss.RUNNING)
        self.examined = 0
        # (k, angle) of the k-th roots of unity but 1, angles in [0, pi]
        self._subharmonic_angles = sorted(
            {(k, 2 * np.pi * j / k) for k in range(2, int(max_order) + 1)
             for j in range(1, k // 2 + 1)})
        self._maps: dict[tuple[float, int], Any] = {}

    def select(self, keep: npt.NDArray[np.bool_] | npt.NDArray[np.intp]) -> None:
        """Keep only the cases in `keep` (index array or mask)."""
        self.reference = self.reference[keep]
        self.left = self.left[keep]
        self.multiplier = self.multiplier[keep]
        self.code = self.code[keep]

    def admit(self, other: EarlyVerdicts) -> None:
        """Append the cases of `other`, new verdicts of the same loop."""
        for name in ("reference", "left", "multiplier", "code"):
            setattr(self, name, np.concatenate([getattr(self, name),
                                                getattr(other, name)]))

    def update(self, periods: int | npt.NDArray[np.int64],
               running: npt.NDArray[np.bool_],
               change: npt.NDArray[np.float64], omega: npt.NDArray[np.float64],
               amplitude: npt.NDArray[np.float64],
               state: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        """After a period's monitor update: the mask of the cases given a verdict.

        Their kinds (`avsat.steady_state` codes) are in `code`.

        Parameters
        ----------
        periods : int or ndarray of int
            Periods completed, for the batch or per case
            (`SteadyStateMonitor.age`).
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
        decided = np.zeros(running.shape, dtype=bool)
        periods = np.broadcast_to(np.asarray(periods, dtype=np.int64), running.shape)
        if not self.active or periods.min(initial=LAST_CHECK + 1) > LAST_CHECK:
            return decided
        at_reference = (periods + WINDOW) % CHECK_EVERY == 0
        if at_reference.any():
            self.reference = np.where(at_reference, np.asarray(change, dtype=float),
                                      self.reference)
        remaining = self.max_periods - periods
        due = ((periods % CHECK_EVERY == 0) & (remaining > 0) & (periods <= LAST_CHECK)
               & (periods >= first_check(self.max_periods)))
        if not due.any():
            return decided
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            # not halved over the window, nor on course to settle at its rate
            stuck = (due & running & (self.left > 0) & np.isfinite(change)
                     & (change > self.rtol) & (change > 0.5 * self.reference)
                     & (change * (change / self.reference) ** (remaining / WINDOW)
                        > self.rtol))
        for case in np.flatnonzero(stuck):
            self.left[case] -= 1
            found = self._examine(float(omega[case]), float(amplitude[case]),
                                  state[:, case], float(change[case]),
                                  int(remaining[case]))
            if found is _GIVE_UP:
                self.left[case] = 0
            elif found is not None:
                decided[case] = True
                self.code[case], self.multiplier[case] = found
        return decided

    def mark(self, monitor: ss.SteadyStateMonitor, omega: npt.NDArray[np.float64],
             amplitude: npt.NDArray[np.float64],
             state: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        """`update` for one loop's monitor, whose decided cases it marks."""
        decided = self.update(monitor.age, monitor.status == ss.RUNNING,
                              monitor.last_change, omega, amplitude, state)
        monitor.status[decided] = self.code[decided]
        return decided

    def _period_map(self, omega, periods=1):
        from .piecewise import PiecewiseLinearLoop

        key = (omega, periods)
        found = self._maps.get(key)
        if found is None:
            found = self._maps[key] = PiecewiseLinearLoop(self.loop, omega,
                                                          periods=periods)
        return found

    def _orbit_near(self, omega, amplitude, x, periods=1):
        """(orbit state, its multipliers, largest first) of the period-`periods`
        map, by Newton from x; None unless it converges within `ORBIT_RADIUS`."""
        period_map = self._period_map(omega, periods)
        shot = orbit_search._newton(period_map, x, amplitude, **_NEWTON)
        if not shot.converged:
            return None
        scale = orbit_search.state_scale(period_map, amplitude)
        if np.linalg.norm((shot.state - x) / scale) > ORBIT_RADIUS:
            return None
        monodromy = orbit_search.monodromy(period_map, shot.run)
        return shot.state, monodromy, np.array(orbit_search._multipliers(monodromy))

    def _examine(self, omega, amplitude, x, change, remaining):
        """(kind code, multiplier) of the verdict on a stuck run at x.

        None where there is none yet; `_GIVE_UP` where there will be none.
        """
        if not np.all(np.isfinite(x)):
            return None
        self.examined += 1
        near = self._orbit_near(omega, amplitude, x)
        if near is None:
            return None
        orbit, monodromy, multipliers = near
        modulus = abs(multipliers[0])
        if modulus < 1.0 - NEUTRAL_TOLERANCE:
            return self._too_slow(x, orbit, monodromy, multipliers, change, remaining)
        unstable = modulus > 1.0 + NEUTRAL_TOLERANCE
        # Only a run turning about an unstable orbit (a complex pair) stays
        # near it; along a real unstable direction it leaves, and may settle.
        if unstable and multipliers[0].imag == 0.0:
            return _GIVE_UP
        # Where a multiplier on or outside the unit circle is near a k-th
        # root of unity a subharmonic orbit of order k branches off, on
        # which the run may still lock: the verdict needs none near the run
        # to attract.
        rho = max(modulus, 1.0 - NEUTRAL_TOLERANCE)
        if not unstable and change * rho ** remaining <= self.rtol:
            return None
        if self._lock(omega, amplitude, x, self._resonances(multipliers)):
            return _GIVE_UP
        if unstable:
            return ss.QUASI_PERIODIC, complex(multipliers[0])
        return ss.NEUTRAL, complex(multipliers[0])

    def _too_slow(self, x, orbit, monodromy, multipliers, change, remaining):
        """The verdict 'slow' on a run at x near an attracting orbit, or `_GIVE_UP`.

        In the linearised map ``dx -> M dx`` the run's deviation
        ``x - orbit = sum_i c_i v_i`` (M's eigenvectors) changes by
        ``sum_i c_i (mu_i - 1) mu_i ** n v_i`` in period n; with ``w_i = |c_i
        (mu_i - 1)|`` that change cannot shrink below ``max_i w_i |mu_i| **
        remaining / (kappa ||w||)`` of its size now within the budget, kappa
        the condition number of the eigenvectors. Settling at any lag needs
        the deviation itself to fall to about `rtol`: a lag-m test
        extrapolates its change ``|mu^m - 1| |dx|`` by ``1 / (1 - rho)``,
        rho the contraction it sees, about ``|mu|^m``, and ``|mu^m - 1| >=
        1 - |mu|^m``; the change now is ``|mu - 1| |dx| <= 2 |dx|``. So the
        run cannot settle in the budget where ``change`` times that bound,
        halved, stays above `rtol`.
        """
        values, vectors = np.linalg.eig(monodromy)
        kappa = np.linalg.cond(vectors)
        weights = np.abs(np.linalg.solve(vectors, x - orbit) * (values - 1.0))
        size = np.linalg.norm(weights)
        if not (np.isfinite(kappa) and np.isfinite(change) and size > 0):
            return _GIVE_UP
        bound = np.max(weights * np.abs(values) ** remaining) / (kappa * size)
        if change * bound / 2 <= self.rtol:
            return _GIVE_UP
        return ss.SLOW, complex(multipliers[0])

    def _resonances(self, multipliers):
        """The orders k (2 <= k <= max_order) with a multiplier of modulus
        near or above 1 within `SUBHARMONIC_ANGLE` of a k-th root of unity."""
        critical = multipliers[np.abs(multipliers) >= 1.0 - NEUTRAL_TOLERANCE]
        angles = np.abs(np.angle(critical))
        return sorted({k for k, root in self._subharmonic_angles
                       for angle in angles if abs(angle - root) <= SUBHARMONIC_ANGLE})

    def _lock(self, omega, amplitude, x, orders):
        """Whether an attracting orbit of period k, for a k in `orders`, lies
        near x and is not a period-1 orbit."""
        for k in orders:
            near = self._orbit_near(omega, amplitude, x, periods=k)
            if near is None:
                continue
            orbit, _, multipliers = near
            if abs(multipliers[0]) >= 1.0 - NEUTRAL_TOLERANCE:
                continue
            one = self._period_map(omega)
            step = one.propagate(orbit, amplitude).final_state[:one.n_states] - orbit
            scale = orbit_search.state_scale(one, amplitude)
            if np.linalg.norm(step / scale) > _DISTINCT:
                return True
        return False
