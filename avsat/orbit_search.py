"""Shooting on the exact period map: Newton, verdicts and saddles by edge tracking.

The numerical core of `avsat.orbits`, for any loop that
`avsat.piecewise.PiecewiseLinearLoop` propagates (n states, in
``view.state_labels`` order). Distances between states are measured in
`state_scale` units, so that a trust radius or a tolerance means the same
for positions, speeds and accelerations.
"""

import itertools
import math
from dataclasses import dataclass

import numpy as np

# Relative cut-off on the singular values of dP - I in the Newton step.
_RCOND = 1e-12
#: Multipliers with ``||mu| - 1| <= MARGINAL_TOLERANCE`` mark an orbit marginal.
MARGINAL_TOLERANCE = 1e-6


@dataclass
class _Shot:
    """Outcome of Newton from one seed."""

    state: np.ndarray
    run: object
    converged: bool
    iterations: int
    history: list


def monodromy(loop, run):
    """``dx(T) / dx(0)`` of a `Propagation`: the leading n x n block."""
    n = loop.n_states
    return run.transition[:n, :n]


def _residual(loop, x, amplitude):
    run = loop.propagate(x, amplitude)
    residual = run.final_state[:loop.n_states] - x
    return run, residual, float(np.max(np.abs(residual)))


def state_scale(loop, amplitude):
    """Typical sizes of the states, to measure steps in (n,).

    ``max(R |X_i / P|, 1)`` with ``X_i`` and ``P`` the phasors of state i and
    of the position p on the linear loop (`PiecewiseLinearLoop.linear_phasors`):
    a state's size on the scale of the follower's motion. For the seed's
    model ``(v_tilde, p)`` this is ``(max(R omega, 1), max(R, 1))``, since
    ``V~ = j omega P`` on the linear loop; a lag's acceleration state gets
    ``max(R omega^2, 1)``. Where the linear P vanishes, ``|X_i|`` per unit
    leader amplitude stands in for the ratio.
    """
    cached = loop.__dict__.get("_state_ratio")
    if cached is None:
        X, P = loop.linear_phasors()
        magnitude = np.abs(X)
        cached = loop._state_ratio = magnitude / abs(P) if abs(P) > 0 else magnitude
    return np.maximum(amplitude * cached, 1.0)


_state_scale = state_scale


def _newton(loop, x, amplitude, *, tol, max_iterations):
    """Trust-region Newton on P(x) - x (least-squares steps, see the module).

    The step is the Newton step, shortened to the trust radius (measured in
    `_state_scale` units) when longer. The radius starts at 0.1 and adapts
    to how well the linear model predicted the residual; near the solution
    the full Newton step is inside it, so convergence is quadratic. A small
    initial radius keeps Newton near its seed, so seeds close to different
    orbits reach different orbits.
    """
    x = np.asarray(x, dtype=float)
    scale = _state_scale(loop, amplitude)
    run, residual, norm = _residual(loop, x, amplitude)
    history = [norm]
    radius = 0.1
    accepted = 0
    for iteration in range(max_iterations + 1):
        if not math.isfinite(norm):
            break
        if norm <= tol * (1.0 + amplitude + float(np.max(np.abs(x)))):
            return _Shot(x, run, True, accepted, history)
        if iteration == max_iterations or radius < 1e-12:
            break
        # Stalled: eight accepted steps without halving the residual.
        if accepted >= 8 and history[-1] > 0.5 * history[-9]:
            break
        jacobian = monodromy(loop, run) - np.eye(loop.n_states)
        newton = np.linalg.lstsq(jacobian, -residual, rcond=_RCOND)[0]
        size = float(np.linalg.norm(newton / scale))
        step = newton if size <= radius else newton * (radius / size)
        predicted = residual @ residual - np.sum((residual + jacobian @ step) ** 2)
        trial = x + step
        trial_run, trial_residual, trial_norm = _residual(loop, trial, amplitude)
        actual = residual @ residual - trial_residual @ trial_residual
        ratio = actual / predicted if predicted > 0 else -1.0
        if ratio < 0.25:
            radius = 0.25 * min(radius, size)
        elif ratio > 0.75 and size >= 0.99 * radius:
            radius *= 2.0
        if ratio > 1e-4 or (trial_norm < norm and size <= radius):
            x, run, residual, norm = trial, trial_run, trial_residual, trial_norm
            history.append(norm)
            accepted += 1
    return _Shot(x, run, False, accepted, history)


def _iterate(loop, x, amplitude, count, *, settle=0.0):
    """``count`` periods forward; stop early once a period changes x by less
    than `settle` times the first period's change. Returns (x, periods run,
    the largest max-norm change of x over one period; inf once x is not
    finite)."""
    first = None
    largest = 0.0
    for done in range(1, count + 1):
        new = loop.propagate(x, amplitude).final_state[:loop.n_states]
        change = float(np.max(np.abs(new - x)))
        x = new
        if not np.all(np.isfinite(x)):
            return x, done, math.inf
        largest = max(largest, change)
        first = change if first is None else first
        if change <= settle * first:
            return x, done, largest
    return x, count, largest


def _can_still_settle(previous, latest, periods, remaining, factor):
    """Whether a transient changes fast enough to settle within the budget.

    `previous` and `latest` are the largest changes over one period in two
    consecutive runs of a transient, the latest `periods` long. At the rate
    of change between them, per period and in either direction, can that
    change move by `factor` over the `remaining` periods? A transient that
    settles on a harmonic orbit shrinks it geometrically, and one leaving
    an unstable orbit grows it, both usually fast; one circling an
    invariant torus, or settled on a subharmonic orbit or a less regular
    set, keeps it about constant. False when either change is 0 or not finite.
    """
    if not (0 < previous < math.inf and 0 < latest < math.inf):
        return False
    rate = abs(math.log(latest / previous)) / periods
    return rate * remaining >= math.log(factor)


def _transient_shot(loop, x, amplitude, *, periods, max_periods, settle, options,
                    accept):
    """Newton from the end of a transient from x, lengthened while needed.

    First `periods` periods (fewer once a period changes x by less than
    `settle` times the first period's change), then Newton. While the orbit
    Newton reaches does not pass ``accept(shot)`` (the caller's "stable or
    marginal"), the transient is continued, doubling, up to `max_periods`
    in all, and Newton runs again from its end: the orbit a long run
    settles on may differ from the one Newton reaches from a short one.

    The continuation stops early, handing the current Newton result over,
    once the transient's largest change over a period has not moved by
    enough, between the last two runs, to move by the factor ``1 / settle``
    over the periods left (`_can_still_settle`). Why: such a transient is
    neither settling on a harmonic orbit nor leaving one within the budget
    (in practice it circles an unstable orbit on an invariant torus, as
    around the lag's unstable windup orbits, or has settled on a
    subharmonic orbit or a less regular set, as where a jerk limit
    period-doubles the harmonic orbit), so more periods would only hand
    Newton another point of the same set, from which it reaches the same
    unstable orbit (Newton on the period map converges to unstable orbits
    too), or none. A transient that does settle is continued as before, so
    where the run from rest reaches a stable orbit the result is unchanged.
    Checked against the full continuation at the 466 points of the lag,
    speed-limit and jerk maps of `avsat.reproduce` where it runs: the same
    orbits (to 4e-11) with the same verdicts, and the same stable orbits
    from rest. Only the label 'rest' on an unstable orbit, which there says
    no more than that Newton converged from where the run stopped, moved
    at 39 points (gained at 23, lost at 16).

    Returns the last `_Shot`, or if Newton did not converge from the end of
    the run, the last one that did (on a set that is not a harmonic orbit,
    Newton from some of its points misses the orbit it reaches from others:
    this keeps the result from hanging on the last point).
    """
    x, done, previous = _iterate(loop, x, amplitude, periods, settle=settle)
    shot = _newton(loop, x, amplitude, **options)
    settling, reached = True, None
    while done < max_periods and settling and not accept(shot):
        more = min(max(done, 1), max_periods - done)
        x, _, latest = _iterate(loop, x, amplitude, more)
        # The rate needs two runs of the transient (none before a first period).
        settling = done == 0 or _can_still_settle(
            previous, latest, more, max_periods - done - more, 1.0 / settle)
        done += more
        previous = latest
        reached = shot if shot.converged else reached
        shot = _newton(loop, x, amplitude, **options)
    return reached if reached is not None and not shot.converged else shot


def _multipliers(monodromy):
    mu = np.linalg.eigvals(monodromy)
    order = np.argsort(-np.abs(mu), kind="stable")
    return tuple(complex(m) for m in mu[order])


def _verdict(multipliers, tolerance):
    moduli = np.abs(multipliers)
    marginal = bool(np.any(np.abs(moduli - 1.0) <= tolerance))
    return bool(np.all(moduli < 1.0)) and not marginal, marginal


# Early fate: the step of a point matches the attractor's linearised map to
# this fraction of its distance, ...
_LINEAR_AGREEMENT = 0.05
# ... over this many consecutive periods, ...
_LINEAR_PERIODS = 3
# ... within this fraction of the (scaled) distance between the attractors.
_LINEAR_REACH = 0.5


def _fate(loop, x, amplitude, attractors, monodromies=None, *, radius=0.02,
          max_periods=400):
    """Index of the attractor the forward orbit of x goes to, or None if
    undecided after `max_periods` periods.

    Decided when the orbit comes within `radius` of an attractor (in
    `_state_scale` units), or earlier, given the attractors' `monodromies`,
    when its steps follow an attractor's linearised period map closely
    (`_LINEAR_AGREEMENT`) for `_LINEAR_PERIODS` periods in a row while
    nearer it than `_LINEAR_REACH` times the distance between the
    attractors: the orbit is then in that attractor's contracting
    neighbourhood. Near the saddle between them the linearisation about
    either attractor is off by order one, so such points stay undecided.
    """
    scale = _state_scale(loop, amplitude)
    targets = [np.asarray(target, dtype=float) for target in attractors]
    reach = _LINEAR_REACH * min(
        (np.linalg.norm((a - b) / scale)
         for a, b in itertools.combinations(targets, 2)), default=math.inf)
    streaks = [0] * len(targets)
    for _ in range(max_periods):
        for index, target in enumerate(targets):
            if np.linalg.norm((x - target) / scale) < radius:
                return index
        new = loop.propagate(x, amplitude).final_state[:loop.n_states]
        if not np.all(np.isfinite(new)):
            return None
        if monodromies is not None:
            for index, (target, linearised) in enumerate(
                    zip(targets, monodromies, strict=True)):
                error = x - target
                distance = np.linalg.norm(error / scale)
                mismatch = np.linalg.norm((new - target - linearised @ error) / scale)
                close = distance < reach and mismatch <= _LINEAR_AGREEMENT * distance
                streaks[index] = streaks[index] + 1 if close else 0
                if streaks[index] >= _LINEAR_PERIODS:
                    return index
        x = new
    return None


# Fractions of the segment between two attractors from which Newton is tried
# before edge tracking: the saddle between them is usually within reach.
_SEGMENT_GUESSES = (0.5, 0.25, 0.75)


def _edge_shot(loop, amplitude, first, second, *, tol, max_iterations, guesses=(),
               monodromies=None, marginal_tolerance=MARGINAL_TOLERANCE):
    """Newton on the saddle orbit between two attractors, by edge tracking.

    First, Newton from points of the segment between the attractors
    (`_SEGMENT_GUESSES`) and from `guesses` (the candidates' states): the
    saddle is often in Newton's basin from one of them, at a cost of a few
    periods. A shot counts only if it reaches an unstable orbit (neither
    stable nor marginal), so it cannot stand in for either attractor.

    Otherwise, edge tracking. In the state space the basins of two stable
    orbits are separated by the stable manifold of a saddle orbit (a
    hypersurface: the saddle has one multiplier outside the unit circle),
    which the segment between them crosses. Bisection on that segment
    (classifying points by where their forward orbit goes) gives a point
    near that manifold (within 1e-3, 1e-5, then 1e-7 of the scaled distance between the
    attractors, as needed); its forward orbit passes close to the saddle,
    where Newton converges to it.
    """
    scale = _state_scale(loop, amplitude)
    attractors = (first, second)
    a, b = np.array(first, dtype=float), np.array(second, dtype=float)
    starts = [a + fraction * (b - a) for fraction in _SEGMENT_GUESSES]
    for x in [*starts, *guesses]:
        # The full iteration budget: the trust region makes the approach
        # slow from a far guess, and hopeless guesses stop by stalling.
        shot = _newton(loop, x, amplitude, tol=tol, max_iterations=max_iterations)
        if shot.converged and not any(_verdict(
                _multipliers(monodromy(loop, shot.run)), marginal_tolerance)):
            return shot
    # Coarse first: the forward orbit of a point at distance d from the
    # stable manifold passes within about d**0.6 to d**0.9 of the saddle,
    # which is often already inside Newton's basin.
    for width in (1e-3, 1e-5, 1e-7):
        while np.linalg.norm((b - a) / scale) > width:
            middle = 0.5 * (a + b)
            fate = _fate(loop, middle, amplitude, attractors, monodromies)
            if fate is None:
                return None
            if fate == 0:
                a = middle
            else:
                b = middle
        x = 0.5 * (a + b)
        for _ in range(40):
            # The full budget: from near a strongly unstable saddle the
            # trust region needs a dozen steps or so.
            shot = _newton(loop, x, amplitude, tol=tol, max_iterations=max_iterations)
            if shot.converged:
                if all(np.linalg.norm((shot.state - target) / scale) > 1e-6
                       for target in attractors):
                    return shot
                # The forward orbit has reached an attractor's Newton basin
                # and stays there: try a point nearer the edge.
                break
            x = loop.propagate(x, amplitude).final_state[:loop.n_states]
    return None
