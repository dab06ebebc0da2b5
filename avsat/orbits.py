"""Exact periodic steady states of the saturated loop, with Floquet stability.

The describing-function candidates of `avsat.oscillation_candidates` are
first-harmonic approximations, and their stability verdicts come from the
incremental-input DF, a heuristic. This module computes the ground truth: the
periodic orbits of the loop itself under ``p_lead = R sin(wt)``,
``v_lead = R w cos(wt)``, ``a_lead = -R w^2 sin(wt)``, for any
`avsat.SaturatedLoop` without delays, with its states in
``loop.view.state_labels`` order (``(v_tilde, p)`` for the seed's model, the
order of `CarFollowingModel.nonlinear_system`; ``(v_tilde, p, a)`` with an
actuator lag).

Method
------
Shooting: Newton's method on ``P(x0) - x0 = 0``, where P is the period map
over ``periods`` forcing periods ``2 pi / w``. P is evaluated exactly by
`avsat.piecewise.PiecewiseLinearLoop` (the loop is affine in each of its
saturation modes, up to 3^m of them for m saturations, built as reached;
the flow between switching instants is a matrix exponential, and the
switching instants are roots of polynomials located to rounding). The
vector field is continuous across every switching surface (saturations are
continuous), so the saltation matrices are the identity and the Jacobian
of P, the monodromy matrix, is the product of the mode-wise state-transition
matrices. It is exact, and Newton converges quadratically (tested).

The Newton step is a least-squares step (``numpy.linalg.lstsq`` with a
relative cut-off of 1e-12 on the singular values of ``dP - I``) inside a
trust region (`avsat.orbit_search`; steps are measured per state in units
of its size on the linear loop relative to p, `orbit_search.state_scale`).
``dP - I`` is singular (rank one) when a state
keeps one saturation active over a whole period: with the speed held at a
limit v~ feeds nothing back, with the acceleration held v~ only drifts. Such
states are never on an orbit (p or v~ drifts by the limit times the period),
but poor seeds land there; the least-squares step still moves in the
directions that matter, and if Newton stalls the seed is advanced a few
periods in time and Newton restarts. Orbits with multipliers on the unit
circle (neutral windup orbits, below) have complex multipliers, so
``dP - I`` stays regular and Newton converges quadratically there too.

Seeds
-----
``'rest'``: the state after `transient_periods` periods from rest
(``x = 0`` at ``t = 0``), refined by Newton. If that orbit is not stable the
transient is continued up to `max_transient_periods` and refined again, so
the orbit labelled ``'rest'`` is, as far as a run of that length can tell,
the one a simulation from rest settles on. The continuation hands over to
Newton early once the run has stopped settling: when its largest change
over a period moves too slowly, between two stretches of the run, to move
100-fold over the periods left (`orbit_search._transient_shot`). Such a
run circles an unstable orbit on an invariant torus (with a 0.3 s lag the
seed's windup orbit at 0.1 Hz, R = 40 m has ``|mu| = 1.0054``), or has
settled on a subharmonic orbit or a less regular set (where a jerk limit
period-doubles the harmonic orbit), and Newton from anywhere on it
reaches the same orbit; a run that settles is continued as before
(tested).
``'linear'``: the linear steady state ``x = Im(X(jw) R e^{jwt})`` (every
state's phasor on the loop with unit saturations; ``p = Im(T(jw) R
e^{jwt})``).
If Newton fails from a seed other than rest, the seed is advanced by
`transient_periods` periods and Newton runs once more.
``'candidates'`` (the default): rest and, for each DF candidate of
`avsat.oscillation_candidates`, its predicted state at ``t = 0``
(``OscillationCandidate.initial_state``), labelled ``'candidate i'``. A
candidate whose ``initial_state`` does not have one entry per state (a
candidate of the seed's two-state balance on a loop with more states), and
a point where the candidates cannot be computed at all (a loop the balance
does not handle yet: any exception of `avsat.oscillation_candidates` is
caught), add the ``'linear'`` seed instead, so such loops are seeded from
rest and from the linear response. With
asymmetric limits (``lower != -upper`` on any saturation) also each
bias-aware candidate (``describing='bias_aware'``, `avsat.didf`), whose
state includes the biases, labelled ``'didf candidate i'``: these are often
much nearer the orbit, and at some points reach orbits that no plain-DF seed
reaches (tested). Symmetric limits seed from the plain DF only (the two
agree there). On a loop whose biases are coupled through its DC balance
(`avsat.dcbalance`, e.g. a jerk limit) the ``'linear'`` seed stands in for
the bias-aware candidates, as before that balance existed
(`_describing_rules`). Orbits reached from several seeds are merged; each
orbit lists the seeds that reached it.

Stability
---------
An orbit is ``stable`` when all Floquet multipliers (eigenvalues of the
monodromy matrix) have ``|mu| < 1`` and none is within `marginal_tolerance`
(default `MARGINAL_TOLERANCE` = 1e-6) of the unit circle; ``marginal`` when some
``||mu| - 1| <= marginal_tolerance``. The two flags exclude each other; an
orbit that is neither is unstable.

IDF verdicts against Floquet multipliers
----------------------------------------
Tested in ``tests/test_orbits.py`` on three-candidate (jump-resonance) cases,
letters for the small, middle and large candidate (S stable, U unstable, M
marginal):

=====================================  =========  ======  ====  =======
case (gains kd, kv, tau; limits)       f [Hz]     R [m]   IDF   Floquet
=====================================  =========  ======  ====  =======
2, 0.5, 0.1; a in +-5                  0.14       3.95    SUS   SUS
0.5, 0.3, 0.5; a in +-5                0.06       20.6    SUS   SUS
1, 0.4, 0.4; a in +-5                  0.06       31.2    SUS   SUS
1, 0.5, 0.2; a in +-1, v~ in +-10      0.04       16.8    SUS   SUS
seed's truck; a in +-1, v~ in +-10     0.1        1.8     SUS   SUS
2, 0.5, 0.1; a in +-5, v~ in +-10      0.1        3.95    SUS   SUM
seed's truck; a in +-1, v~ in +-10     0.02       20.6    SUS   SUM
=====================================  =========  ======  ====  =======

They agree on every case whose large orbit visits the fully linear mode
(both signals inside their limits). They disagree on large orbits where the
speed is saturated whenever the acceleration is linear. For the seed's
model the trace
of the Jacobian of ``(v_tilde, p)`` is k3 in the fully linear mode and 0 in the
eight others, so ``det(monodromy) = exp(k3 * time in the fully linear mode)``
(Liouville; tested); an orbit that never visits that mode has ``det = 1``,
its complex multipliers lie on the unit circle, and nearby motions neither
decay nor grow: a simulation from rest circles the orbit without settling.
The IDF calls these orbits stable; they are ``marginal`` here. The seed's
misjudged truck at 0.02 Hz, R = 189.98 m, is such a case (the seed's
example without a periodic steady state), and so are 42 of the 1681 points
of the seed's both-saturations sensitivity map (0.1-0.11 Hz, R >= 20 m). The DF can
also miss orbits: at 0.1 Hz, R = 19 m on that map it has one candidate,
while the loop has two stable orbits and a saddle between them. And it can
misplace folds: with the seed's default gains, a in +-5 m/s^2, at 0.02 Hz,
the large candidate pair (stable and unstable) appears at R = 147.4 m, the
exact pair of orbits only at R = 181.1 m; in between (e.g. R = 162.7 m,
three candidates) Newton from the candidates and from a 17 x 17 grid of
seeds finds only the small orbit.

Other loops
-----------
Every function here takes any `avsat.SaturatedLoop` without delays: an
actuator lag, a jerk limit, feed-forward, a composed controller. The
records keep the seed's fields (``accel_*`` and ``velocity_*`` are the
saturations with those roles, `avsat.loopview.LoopView.roles`, NaN or
``'linear'`` without one) and carry the general ones: ``state_labels``,
``mean_state``, ``state_phasors``, and per bounded saturation (keyed by
``view.saturation_names``) ``regimes``, ``input_amplitudes``,
``input_phases``, ``input_biases`` and ``switch_events``. The verdicts are
checked against simulations started near each orbit (``tests/test_orbits.py``:
lagged, jerk-limited and composed loops).

Coexisting orbits with |F| > 1: the seed's controller with kd = 0.8, kv =
1, tau = 1.2 s, a in [-3, 2] m/s^2 at 0.05 Hz (linearly ``|T| = 0.921``
without a lag, 0.931 with a 0.5 s lag). Without the lag, for R from 28 to
30.5 m (scanned in steps of 0.5 m), a small stable orbit (reached from rest,
``|F| = 0.94``), a saddle and a large stable orbit with ``|F| > 1`` (1.09 at
28 m, 1.022 at 30 m) coexist; at 28-30 m the DF's three candidates
predict them. With
the lag the window moves to 27.5-29 m, where the follower settles from rest
on the large orbit (``|F| = 1.08`` at 28 m; the small one is reached from the
linear seed, the saddle, a three-state one, by edge tracking), and at R =
30 m the follower settles from rest on the only orbit, ``|F| = 1.010``
(tested, with simulations started near each orbit).

Actuation delay
---------------
Not supported: a delay makes the loop a delay-differential equation whose
period map acts on a function space. `periodic_orbits` raises
`NotImplementedError` naming ``actuation_delay``; use the simulation of
`avsat.simulate` for delayed models.
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from .budget import check_grid
from .orbit_record import PeriodicOrbit, _build_orbit, _harmonic_size, _loop
from .orbit_search import (
    MARGINAL_TOLERANCE,
    _edge_shot,
    _fate,  # noqa: F401  (re-exported: the tests reach edge tracking here)
    _iterate,
    _multipliers,
    _newton,
    _transient_shot,
    _verdict,
    monodromy,
)
from .parallel import map_chunks
from .progress import CountingExecutor, ProgressBar
from .response import NonlinearFrequencyResponse

if TYPE_CHECKING:
    from collections.abc import Sequence
    from concurrent.futures import Executor

    import numpy.typing as npt

    from .balance import OscillationCandidate
    from .loop import SaturatedLoop

__all__ = [
    "MARGINAL_TOLERANCE",
    "PeriodicOrbit",
    "match_candidates",
    "periodic_orbit_response",
    "periodic_orbits",
    "primary_orbit",
]

_SEED_NAMES = ("rest", "linear", "candidates")
# Orbits whose initial states differ by less than this (relative to the size
# of the states) are one orbit.
_SAME_ORBIT = 1e-7
# The run from rest counts as settled once a period changes the state by
# less than this fraction of the first period's change.
_REST_SETTLE = 1e-2


# --------------------------------------------------------------------------
# seeds


def _linear_seed(loop, amplitude):
    """The linear steady state at t = 0: ``Im(X R)`` for every state."""
    X, _ = loop.linear_phasors()
    return np.imag(X * amplitude)


def _asymmetric(model):
    """Whether a limit pair is not symmetric about 0 (then a DC bias appears)."""
    return any(not sat.is_symmetric for sat in model.view.saturation_objects)


def _describing_rules(model):
    """The DF rules to seed from: the plain DF, and for asymmetric limits the
    bias-aware one (`avsat.didf`), whose states include the biases."""
    return ("df", "bias_aware") if _asymmetric(model) else ("df",)


def _coupled(model):
    """Whether the loop's biases are coupled through its DC balance
    (`avsat.dcbalance`, e.g. a jerk limit with asymmetric limits).

    There the linear seed is kept beside the bias-aware candidates: before
    the coupled balance existed it stood in for them, and seeds only add
    orbits, so every orbit found then is still sought (on the jerk row of
    ``actuator_lag_and_jerk`` the candidates add coexisting orbits at 14
    points).
    """
    from .dcbalance import forced_zero_means

    return _asymmetric(model) and not forced_zero_means(model.view)


# Seed labels by the candidate's describing rule.
_CANDIDATE_LABELS = {"df": "candidate", "bias_aware": "didf candidate"}


def _no_bounded_candidate(error):
    """The balance's own "no bounded oscillation here" (no seed, as before)."""
    return isinstance(error, ValueError) and str(error).startswith(
        "no bounded oscillation")


def _balance_fits(model):
    """Whether the balance's candidates can seed this loop: always once its
    records carry the general ``state_phasors`` (n states), else (the seed's
    two-state records) only for a loop with two states."""
    import dataclasses

    from .balance import OscillationCandidate

    general = "state_phasors" in {f.name for f in dataclasses.fields(
        OscillationCandidate)}
    return general or model.view.n_states == 2


def _compute_candidates(model, omega, amplitude):
    """``(candidates, failed)``: the DF candidates of a point, and whether the
    balance could not be solved on this loop (then seed linearly).

    Any exception but the balance's "no bounded oscillation" counts as a
    failure: on loops the balance does not handle (yet) the orbits are
    still sought, from rest and from the linear response. So does a
    balance whose records carry only the seed's two states
    (`_balance_fits`), which is not run on a loop with other states.
    """
    from .balance import oscillation_candidates

    if not _balance_fits(model):
        return [], True
    candidates, failed = [], _coupled(model)
    for rule in _describing_rules(model):
        try:
            candidates += oscillation_candidates(model, omega, amplitude,
                                                 describing=rule)
        except Exception as error:  # see the docstring
            if not _no_bounded_candidate(error):
                failed = True
    return candidates, failed


def _candidate_seeds(loop, amplitude, candidates):
    """``(seeds, fallback)``: labelled candidate states, and whether the linear
    seed must stand in for some (candidates not computed, or with a state
    of another length than the loop's)."""
    failed = False
    if candidates is None:
        candidates, failed = _compute_candidates(loop.model, loop.omega, amplitude)
    out, counts = [], {}
    for c in candidates:
        label = _CANDIDATE_LABELS.get(c.describing, f"{c.describing} candidate")
        index = counts[label] = counts.get(label, -1) + 1
        try:
            state = np.array(getattr(c, "initial_state", ()), dtype=float).ravel()
        except (TypeError, ValueError):
            state = np.zeros(0)
        if state.size != loop.n_states or not np.all(np.isfinite(state)):
            failed = True
            continue
        out.append((f"{label} {index}", state))
    return out, failed


def _seed_list(loop, amplitude, seeds, candidates):
    """``[(label, state or 'rest')]`` from the `seeds` argument."""
    if isinstance(seeds, str):
        seeds = [seeds]
    seeds = list(seeds)
    if seeds and all(isinstance(s, str) for s in seeds):
        unknown = sorted(set(seeds) - set(_SEED_NAMES))
        if unknown:
            raise ValueError(f"seeds must be among {list(_SEED_NAMES)} or an array "
                             f"of initial states, got {unknown}")
        out = []
        if "rest" in seeds or "candidates" in seeds:
            out.append(("rest", "rest"))
        from_candidates, fallback = ([], False)
        if "candidates" in seeds:
            from_candidates, fallback = _candidate_seeds(loop, amplitude, candidates)
        if "linear" in seeds or fallback:
            out.append(("linear", _linear_seed(loop, amplitude)))
        out.extend(from_candidates)
        return out
    n = loop.n_states
    states = np.asarray(seeds, dtype=float)
    if states.ndim == 1:
        states = states[None, :]
    if states.ndim != 2 or states.shape[1] != n or not np.all(np.isfinite(states)):
        raise ValueError(
            f"seeds given as states must be finite and shaped (n, {n}): "
            f"({', '.join(loop.state_labels)}) per row, got shape {states.shape}")
    return [(f"state {i}", row) for i, row in enumerate(states)]


# --------------------------------------------------------------------------
# public


def _check_positive_int(name, value, minimum):
    if not (isinstance(value, (int, np.integer)) and value >= minimum):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_scalars(omega, amplitude):
    try:
        w, r = float(omega), float(amplitude)
    except (TypeError, ValueError):
        raise ValueError("omega and amplitude must be real scalars; use "
                         "periodic_orbit_response for grids") from None
    if not (math.isfinite(w) and w > 0):
        raise ValueError(f"omega must be finite and > 0 [rad/s], got {omega!r}")
    if not (math.isfinite(r) and r >= 0):
        raise ValueError(f"amplitude must be finite and >= 0 [m], got {amplitude!r}")
    return w, r


def periodic_orbits(
    model: SaturatedLoop,
    omega: float,
    amplitude: float,
    *,
    seeds: str | Sequence[str] | npt.ArrayLike = "candidates",
    candidates: Sequence[OscillationCandidate] | None = None,
    periods: int = 1,
    saddles: bool = True,
    tol: float = 1e-11,
    max_iterations: int = 40,
    transient_periods: int = 8,
    max_transient_periods: int = 200,
    marginal_tolerance: float = MARGINAL_TOLERANCE,
) -> list[PeriodicOrbit]:
    """Exact periodic steady states under the leader ``p_lead = R sin(wt)``.

    Shooting with Newton's method on the exact period map, from several
    seeds; see the module docstring for the method, the seeds and the
    stability verdict.

    Parameters
    ----------
    model : SaturatedLoop
        Any loop without delays, e.g. a `CarFollowingModel` without
        actuation delay.
    omega : float
        Leader frequency [rad/s], > 0.
    amplitude : float
        Leader amplitude R [m], >= 0.
    seeds : str, sequence of str, or array_like, optional
        ``'candidates'`` (default: rest and every DF candidate, plus every
        bias-aware candidate for asymmetric limits), ``'rest'``,
        ``'linear'`` (the linear steady state), a list of these, or initial
        states shaped ``(k, n)`` (per row the n states in
        ``view.state_labels`` order; ``(v_tilde [m/s], p [m])`` for the
        seed's model).
    candidates : list of OscillationCandidate, optional
        The candidates to seed from with ``'candidates'`` (labelled by their
        `describing` rule); by default `avsat.oscillation_candidates` of this
        point, with ``describing='bias_aware'`` too for asymmetric limits.
    periods : int, optional
        Look for orbits of this many forcing periods (1: harmonic orbits;
        2 or more: subharmonic ones, which also include the harmonic ones).
    saddles : bool, optional
        When two or more stable orbits but no unstable one were found, look
        for the unstable orbit between each pair (seed label ``'edge'``):
        Newton from the midpoint and the quarter points of the segment
        between them and from the candidates' states, which usually
        reaches the saddle in a few periods; failing that, edge tracking:
        bisection on the segment, by the attractor each point's forward
        orbit reaches, then Newton along the forward orbit of the point
        found, which passes near the saddle. This costs up to a few hundred
        periods, only at such points.
    tol : float, optional
        Newton stops when ``max |P(x0) - x0| <= tol (1 + R + max |x0|)``.
    max_iterations : int, optional
        Newton iterations per seed.
    transient_periods, max_transient_periods : int, optional
        Periods simulated from rest before Newton for the ``'rest'`` seed:
        at first up to `transient_periods` (fewer once the change over one
        period has dropped below 1/100 of the first period's), and, while
        the orbit Newton reaches is neither stable nor marginal and the run
        is still settling (see the module docstring), doubling up to
        `max_transient_periods` in all.
    marginal_tolerance : float, optional
        ``||mu| - 1| <=`` this marks an orbit marginal.

    Returns
    -------
    list of PeriodicOrbit
        The distinct orbits found, by increasing ``|F|``. Empty if Newton
        converged from no seed (e.g. no periodic steady state, as with
        windup in the seed's misjudged example at low frequency).

    Raises
    ------
    NotImplementedError
        For a loop with a delay (``actuation_delay > 0``).
    ValueError
        For omega or amplitude out of range, or bad seeds.

    Examples
    --------
    Without limits the orbit is the linear response:

    >>> import numpy as np
    >>> from avsat.scenarios import default_model
    >>> model = default_model()
    >>> (orbit,) = periodic_orbits(model, 1.0, 2.0, seeds='rest')
    >>> bool(abs(orbit.response - model.linear_frequency_response(1.0)) < 1e-10)
    True
    >>> orbit.stable, orbit.modes
    (True, (('linear', 'linear'),))

    Both limits of the seed's Section 6.3, R = 20 m at 0.3 Hz:

    >>> model = default_model(accel=True, velocity=True)
    >>> orbits = periodic_orbits(model, 2 * np.pi * 0.3, 20.0)
    >>> [(o.accel_regime, o.velocity_regime, o.stable) for o in orbits]
    [('both', 'linear', True)]

    Any loop without delays, e.g. three states with an actuator lag: at
    0.05 Hz, R = 30 m the follower of the seed's controller with a 0.5 s lag
    settles on an orbit with ``|F| > 1``:

    >>> from avsat import CarFollowingModel
    >>> lagged = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
    ...                            actuator_lag=0.5)
    >>> (orbit,) = periodic_orbits(lagged, 2 * np.pi * 0.05, 30.0)
    >>> orbit.state_labels, orbit.regimes, orbit.stable
    (('v_tilde', 'p', 'a'), {'accel_saturation': 'both'}, True)
    >>> round(orbit.magnitude, 4)
    1.0097
    """
    omega, amplitude = _check_scalars(omega, amplitude)
    periods = _check_positive_int("periods", periods, 1)
    max_iterations = _check_positive_int("max_iterations", max_iterations, 1)
    transient_periods = _check_positive_int("transient_periods", transient_periods, 0)
    max_transient_periods = _check_positive_int(
        "max_transient_periods", max_transient_periods, transient_periods)
    if not (tol > 0):
        raise ValueError(f"tol must be > 0, got {tol!r}")
    if not (marginal_tolerance >= 0):
        raise ValueError(f"marginal_tolerance must be >= 0, got {marginal_tolerance!r}")
    loop = _loop(model, omega, periods)
    found: list[tuple[Any, list[str]]] = []     # [(shot, [labels])]
    options = dict(tol=tol, max_iterations=max_iterations)

    def add(label, shot):
        if not shot.converged:
            return None
        size = 1.0 + float(np.max(np.abs(shot.state)))
        for entry in found:
            if np.max(np.abs(entry[0].state - shot.state)) <= _SAME_ORBIT * size:
                entry[1].append(label)
                return entry
        entry = (shot, [label])
        found.append(entry)
        return entry

    seed_list = _seed_list(loop, amplitude, seeds, candidates)
    guesses = [seed for label, seed in seed_list if "candidate" in label]
    for label, seed in seed_list:
        if isinstance(seed, str):       # 'rest'
            shot = _transient_shot(
                loop, np.zeros(loop.n_states), amplitude,
                periods=transient_periods, max_periods=max_transient_periods,
                settle=_REST_SETTLE, options=options,
                accept=lambda shot: _is_stable(loop, shot, marginal_tolerance))
            add(label, shot)
        else:
            shot = _newton(loop, seed, amplitude, **options)
            if not shot.converged and transient_periods:
                # Globalise by time-stepping: a few periods forward, then
                # Newton again (e.g. from a seed whose speed stays saturated
                # over a whole period, where dP - I has rank one).
                x = _iterate(loop, shot.state, amplitude, transient_periods)[0]
                shot = _newton(loop, x, amplitude, **options)
            add(label, shot)
    if saddles:
        verdicts = [_verdict(_multipliers(monodromy(loop, shot.run)),
                             marginal_tolerance) for shot, _ in found]
        stable = [shot for (shot, _), (ok, _) in zip(found, verdicts, strict=True)
                  if ok]
        saddle_known = any(not ok and not marginal for ok, marginal in verdicts)
        if len(stable) >= 2 and not saddle_known:
            stable.sort(key=lambda shot: _harmonic_size(loop, shot))
            for first, second in itertools.pairwise(stable):
                shot = _edge_shot(loop, amplitude, first.state, second.state,
                                  guesses=guesses,
                                  monodromies=[monodromy(loop, shot.run)
                                               for shot in (first, second)],
                                  marginal_tolerance=marginal_tolerance, **options)
                if shot is not None:
                    add("edge", shot)
    orbits = [_build_orbit(model, loop, omega, amplitude, shot, labels,
                           marginal_tolerance) for shot, labels in found]
    return sorted(orbits, key=lambda o: (o.magnitude, o.initial_state))


def _is_stable(loop, shot, tolerance):
    if not shot.converged:
        return False
    stable, marginal = _verdict(_multipliers(monodromy(loop, shot.run)), tolerance)
    return stable or marginal


_PRIMARY_RULES = ("rest", "smallest")


def primary_orbit(
    orbits: Sequence[PeriodicOrbit], rule: str = "rest"
) -> PeriodicOrbit | None:
    """The orbit a frequency response reports at one point, or None.

    Parameters
    ----------
    orbits : list of PeriodicOrbit
        The orbits of one point (`periodic_orbits`).
    rule : {'rest', 'smallest'}, optional
        ``'rest'`` (default): the orbit reached from rest (seed ``'rest'``)
        when it is stable or marginal, otherwise the stable orbit of least
        ``|F|``. ``'smallest'``: the stable orbit of least ``|F|``, the rule
        of the ``'idf'`` method's primary value, for like-for-like DF errors.

    Returns
    -------
    PeriodicOrbit or None
        None when no orbit qualifies.
    """
    if rule not in _PRIMARY_RULES:
        raise ValueError(f"primary must be one of {list(_PRIMARY_RULES)}, "
                         f"got {rule!r}")
    if rule == "rest":
        for orbit in orbits:
            if "rest" in orbit.seeds and (orbit.stable or orbit.marginal):
                return orbit
    stable = [orbit for orbit in orbits if orbit.stable]
    return min(stable, key=lambda o: o.magnitude) if stable else None


def _uses_candidates(seeds):
    return (seeds == "candidates" if isinstance(seeds, str)
            else not isinstance(seeds, np.ndarray)
            and any(isinstance(s, str) and s == "candidates" for s in seeds))


def match_candidates(
    candidates: Sequence[OscillationCandidate], orbits: Sequence[PeriodicOrbit]
) -> list[tuple[OscillationCandidate, PeriodicOrbit | None]]:
    """Pair DF candidates with exact orbits, one to one, by nearest response.

    Minimises the total ``|F_candidate - F_orbit|`` over one-to-one pairings
    (`scipy.optimize.linear_sum_assignment`), so a poor candidate is not
    paired with an orbit that another candidate predicts better.

    Parameters
    ----------
    candidates : list of OscillationCandidate
    orbits : list of PeriodicOrbit

    Returns
    -------
    list of (OscillationCandidate, PeriodicOrbit or None)
        In the order of `candidates`; None where there are fewer orbits.

    Examples
    --------
    >>> import numpy as np
    >>> from avsat import oscillation_candidates
    >>> from avsat.scenarios import default_model
    >>> model, omega = default_model(accel=True), 2 * np.pi * 0.2
    >>> candidates = oscillation_candidates(model, omega, 20.0)
    >>> [(c.stable, o.stable) for c, o in match_candidates(
    ...     candidates, periodic_orbits(model, omega, 20.0))]
    [(True, True)]
    """
    from scipy.optimize import linear_sum_assignment

    pairs = [None] * len(candidates)
    if candidates and orbits:
        cost = np.abs(np.subtract.outer([c.response for c in candidates],
                                        [o.response for o in orbits]))
        for row, col in zip(*linear_sum_assignment(cost), strict=True):
            pairs[row] = orbits[col]
    return list(zip(candidates, pairs, strict=True))


def _orbit_chunk(omegas, amplitudes, model, options):
    # None: each point computes (or fails to compute) its own candidates.
    candidates = [None] * len(omegas)
    # (coupled biases: per point, where the linear seed joins the
    # candidates, `_coupled`)
    if _uses_candidates(options.get("seeds", "candidates")) and \
            _balance_fits(model) and not _coupled(model):
        # One vectorised harmonic balance per describing rule for the chunk.
        from .balance import candidate_lists

        candidates = [[] for _ in omegas]
        try:
            for rule in _describing_rules(model):
                lists, unbounded = candidate_lists(
                    model, np.asarray(omegas, dtype=float),
                    np.asarray(amplitudes, dtype=float), describing=rule)
                for point, found, bad in zip(candidates, lists, unbounded,
                                             strict=True):
                    if not bad:
                        point.extend(found)
        except Exception:  # a loop the balance cannot solve
            # Per point then, where the failure adds the linear seed.
            candidates = [None] * len(omegas)
    return [periodic_orbits(model, w, r, candidates=c, **options)
            for w, r, c in zip(omegas, amplitudes, candidates, strict=True)]


def periodic_orbit_response(
    model: SaturatedLoop,
    omega: npt.ArrayLike,
    amplitude: npt.ArrayLike,
    *,
    primary: str = "rest",
    executor: Executor | None = None,
    chunk_size: int | None = None,
    progress: bool = False,
    max_points: float | None = None,
    **options: Any,
) -> NonlinearFrequencyResponse:
    """Exact-orbit frequency response on a grid, as a `NonlinearFrequencyResponse`.

    Runs `periodic_orbits` at every point of ``amplitude x omega``.

    Parameters
    ----------
    model : SaturatedLoop
        Any loop without delays, e.g. a `CarFollowingModel` without
        actuation delay.
    omega : array_like
        Frequencies [rad/s], 1-D, > 0.
    amplitude : float or array_like
        Leader amplitudes R [m], scalar or 1-D, >= 0.
    primary : {'rest', 'smallest'}, optional
        Which orbit gives the value at a point; see `primary_orbit`.
    executor : concurrent.futures.Executor, optional
        Fan the points out with `avsat.parallel.map_chunks`; results are
        identical to the serial run.
    chunk_size : int, optional
        Points per chunk (default: one chunk per worker, or with `progress`
        and no executor, one chunk per frequency).
    progress : bool, optional
        A tqdm bar of the points done, on stderr (`avsat.progress`); off by
        default.
    max_points : float, optional
        Budget of the grid in IDF points (default
        `avsat.budget.MAX_GRID_POINTS`; an orbit point weighs 32): a larger
        grid is refused before anything is computed. ``math.inf`` for none.
    **options
        Passed to `periodic_orbits` (``seeds``, ``periods``, ``tol``, ...).

    Returns
    -------
    NonlinearFrequencyResponse
        ``method='orbit'``. The value at each point is the primary orbit's
        F (`primary_orbit`; by default the orbit reached from rest if it is
        stable or marginal, else the stable orbit of least ``|F|``), NaN
        where no orbit qualifies. ``candidates`` holds every orbit per point (nested
        lists, shape of the grid), ``multivalued`` marks points with more
        than one stable orbit, ``converged`` points with a primary orbit.
        Extra per-point arrays: ``n_orbits``, ``n_stable``, ``max_multiplier``
        and ``thd`` of the primary orbit, ``marginal`` (primary orbit
        marginal), ``from_rest`` (primary orbit reached from rest).

    Examples
    --------
    >>> import numpy as np
    >>> from avsat.scenarios import default_model
    >>> model = default_model(accel=True)
    >>> w = 2 * np.pi * np.array([0.1, 0.3])
    >>> resp = periodic_orbit_response(model, w, [1.0, 20.0], seeds='rest')
    >>> resp.shape
    (2, 2)
    >>> bool(np.allclose(resp.complex[0], model.linear_frequency_response(w),
    ...                  rtol=0, atol=1e-10))
    True

    The error of the DF method against the exact orbits, like for like
    (both take the stable solution of least ``|F|``; neutral orbits masked):

    >>> from avsat import frequency_response
    >>> exact = periodic_orbit_response(model, w, [1.0, 20.0], primary='smallest')
    >>> idf = frequency_response(model, w, [1.0, 20.0], method='idf')
    >>> error = np.where(exact.marginal, np.nan, idf.complex - exact.complex)
    >>> np.round(np.abs(error), 3)   # large near the onset of saturation
    array([[0.   , 0.   ],
           [0.307, 0.002]])
    """
    unknown = set(options) - {"seeds", "periods", "saddles", "tol", "max_iterations",
                              "transient_periods", "max_transient_periods",
                              "marginal_tolerance"}
    if unknown:
        raise TypeError(f"periodic_orbit_response() got unexpected keyword(s) "
                        f"{sorted(unknown)}")
    if primary not in _PRIMARY_RULES:
        raise ValueError(f"primary must be one of {list(_PRIMARY_RULES)}, "
                         f"got {primary!r}")
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    if w.size == 0:
        raise ValueError("omega must not be empty [rad/s]")
    if w.ndim != 1 or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ValueError("omega must be 1-D, finite and > 0 [rad/s]")
    r = np.asarray(amplitude, dtype=float)
    if r.size == 0:
        raise ValueError("amplitude must not be empty [m]")
    if r.ndim > 1 or not np.all(np.isfinite(r)) or np.any(r < 0):
        raise ValueError("amplitude must be a scalar or 1-D, finite and >= 0 [m]")
    if model.view.q:
        _loop(model, float(w[0]), 1)    # raises the NotImplementedError
    amplitudes = np.atleast_1d(r)
    check_grid(w.size * amplitudes.size, "orbit", max_points=max_points)
    # Omega-major order, so that consecutive points share a loop's tables.
    grid_w, grid_r = np.meshgrid(w, amplitudes, indexing="ij")
    with ProgressBar(grid_w.size, "avsat: exact orbits", "point",
                     enabled=progress) as bar:
        if progress:
            if executor is None and chunk_size is None:
                chunk_size = amplitudes.size
            executor = CountingExecutor(executor, bar)
        results = map_chunks(_orbit_chunk, [grid_w.ravel(), grid_r.ravel()],
                             executor=executor, chunk_size=chunk_size,
                             args=(model, options))
    shape = (amplitudes.size, w.size)
    orbits = np.empty(shape, dtype=object)
    for index, value in enumerate(results):
        i_w, i_r = divmod(index, amplitudes.size)
        orbits[i_r, i_w] = value
    response = np.full(shape, np.nan + 0j)
    arrays = {name: np.full(shape, np.nan) for name in ("max_multiplier", "thd")}
    flags = {name: np.zeros(shape, dtype=bool)
             for name in ("multivalued", "converged", "marginal", "from_rest")}
    n_orbits = np.zeros(shape, dtype=int)
    n_stable = np.zeros(shape, dtype=int)
    for index in np.ndindex(shape):
        point = orbits[index]
        n_orbits[index] = len(point)
        n_stable[index] = sum(o.stable for o in point)
        flags["multivalued"][index] = n_stable[index] > 1
        best = primary_orbit(point, primary)
        if best is None:
            continue
        response[index] = best.response
        arrays["max_multiplier"][index] = best.max_multiplier
        arrays["thd"][index] = best.thd
        flags["converged"][index] = True
        flags["marginal"][index] = best.marginal
        flags["from_rest"][index] = "rest" in best.seeds
    squeeze = r.ndim == 0
    if squeeze:
        orbits = orbits[0]
        response = response[0]
        arrays = {k: v[0] for k, v in arrays.items()}
        flags = {k: v[0] for k, v in flags.items()}
        n_orbits, n_stable = n_orbits[0], n_stable[0]
    candidates = orbits.tolist()
    return NonlinearFrequencyResponse(
        w, r, response, method="orbit", candidates=candidates,
        multivalued=flags["multivalued"], converged=flags["converged"],
        model=model, n_orbits=n_orbits, n_stable=n_stable,
        marginal=flags["marginal"], from_rest=flags["from_rest"], **arrays)
