"""Exact periodic steady states of the saturated loop, with Floquet stability.

The describing-function candidates of `avsat.oscillation_candidates` are
first-harmonic approximations, and their stability verdicts come from the
incremental-input DF, a heuristic. This module computes the ground truth: the
periodic orbits of the loop itself under ``p_lead = R sin(wt)``,
``v_lead = R w cos(wt)``, with states ``(v_tilde, p)`` (the order of
`CarFollowingModel.nonlinear_system`).

Method
------
Shooting: Newton's method on ``P(x0) - x0 = 0``, where P is the period map
over ``periods`` forcing periods ``2 pi / w``. P is evaluated exactly by
`avsat.piecewise.PiecewiseLinearLoop` (the loop is linear in each of its nine
saturation modes; the flow between switching instants is a matrix
exponential, and the switching instants are roots of polynomials located to
rounding). The vector field is continuous across every switching surface, so
the saltation matrices are the identity and the Jacobian of P, the monodromy
matrix, is the product of the mode-wise state-transition matrices. It is
exact, and Newton converges quadratically (tested).

The Newton step is a least-squares step (``numpy.linalg.lstsq`` with a
relative cut-off of 1e-12 on the singular values of ``dP - I``) inside a
trust region (`_newton`). ``dP - I`` is singular (rank one) when a state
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
the one a simulation from rest settles on.
``'linear'``: the linear steady state ``p = Im(T(jw) R e^{jwt})``.
If Newton fails from a seed other than rest, the seed is advanced by
`transient_periods` periods and Newton runs once more.
``'candidates'`` (the default): rest and, for each DF candidate of
`avsat.oscillation_candidates`, its predicted state at ``t = 0``
(``OscillationCandidate.initial_state``), labelled ``'candidate i'``. With
asymmetric limits (``lower != -upper`` on either saturation) also each
bias-aware candidate (``describing='bias_aware'``, `avsat.didf`), whose
state includes the biases, labelled ``'didf candidate i'``: these are often
much nearer the orbit, and at some points reach orbits that no plain-DF seed
reaches (tested). Symmetric limits seed from the plain DF only (the two
agree there). Orbits reached from several seeds are merged; each orbit lists
the seeds that reached it.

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
speed is saturated whenever the acceleration is linear. The trace
of the Jacobian of ``(v_tilde, p)`` is k3 in the fully linear mode and 0 in the
eight others, so ``det(monodromy) = exp(k3 * time in the fully linear mode)``
(Liouville; tested); an orbit that never visits that mode has ``det = 1``,
its complex multipliers lie on the unit circle, and nearby motions neither
decay nor grow: a simulation from rest circles the orbit without settling.
The IDF calls these orbits stable; they are ``marginal`` here. The seed's
misjudged truck at 0.02 Hz, R = 189.98 m, is such a case (the "no periodic
steady state" of NOTES.md section 6), and so are 42 of the 1681 points of the
seed's both-saturations sensitivity map (0.1-0.11 Hz, R >= 20 m). The DF can
also miss orbits: at 0.1 Hz, R = 19 m on that map it has one candidate,
while the loop has two stable orbits and a saddle between them. And it can
misplace folds: with the seed's default gains, a in +-5 m/s^2, at 0.02 Hz,
the large candidate pair (stable and unstable) appears at R = 147.4 m, the
exact pair of orbits only at R = 181.1 m; in between (e.g. R = 162.7 m,
three candidates) Newton from the candidates and from a 17 x 17 grid of
seeds finds only the small orbit.

Actuation delay
---------------
Not supported: a delay makes the loop a delay-differential equation whose
period map acts on a function space. `periodic_orbits` raises
`NotImplementedError` naming ``actuation_delay``; use the simulation of
`avsat.simulate` for delayed models.
"""

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from . import piecewise
from .balance import FirstHarmonic
from .parallel import map_chunks
from .piecewise import MODE_NAMES, PiecewiseLinearLoop
from .response import NonlinearFrequencyResponse

__all__ = [
    "MARGINAL_TOLERANCE",
    "PeriodicOrbit",
    "match_candidates",
    "periodic_orbit_response",
    "periodic_orbits",
    "primary_orbit",
]

#: Multipliers with ``||mu| - 1| <= MARGINAL_TOLERANCE`` mark an orbit marginal.
MARGINAL_TOLERANCE = 1e-6

_SEED_NAMES = ("rest", "linear", "candidates")
# Orbits whose initial states differ by less than this (relative to the size
# of the states) are one orbit.
_SAME_ORBIT = 1e-7
# Relative cut-off on the singular values of dP - I in the Newton step.
_RCOND = 1e-12
# Samples per horizon for the harmonic distortion.
_THD_SAMPLES = 256


@dataclass(frozen=True)
class PeriodicOrbit(FirstHarmonic):
    """One exact periodic steady state of the forced loop.

    Phases are relative to the leader ``p_lead = R sin(wt)``; phasors follow
    ``x(t) = Im(X e^{jwt})`` (first harmonic).

    Attributes
    ----------
    omega : float
        Leader frequency [rad/s].
    amplitude : float
        Leader amplitude R [m].
    periods : int
        Period of the orbit in forcing periods (1 for a harmonic orbit).
    initial_state : tuple of float
        ``(v_tilde(0) [m/s], p(0) [m])`` at ``t = 0`` (where p_lead = 0).
    response : complex
        First-harmonic ``F = p / p_lead``. For ``R = 0`` (the zero orbit) it is
        the small-signal limit T(jw), as for the DF candidates.
    floquet_multipliers : tuple of complex
        Eigenvalues of the monodromy matrix, by decreasing modulus.
    stable, marginal : bool
        See the module docstring; exclusive.
    switch_times : tuple of float
        Instants [s] in ``(0, periods * 2 pi / w)`` at which a saturation
        changes mode, in order.
    modes : tuple of (str, str)
        ``(accel_mode, velocity_mode)`` in each segment between switches
        (``len(switch_times) + 1`` of them), each ``'lower'``, ``'linear'``
        or ``'upper'``. The first and the last segment may be the same
        mode, cut at ``t = 0``.
    accel_amplitude, accel_phase : float
        First harmonic of ``a_cmd``: ``B_a`` [m/s^2] and ``phi_a`` [rad], as
        in `avsat.OscillationCandidate`.
    velocity_amplitude, velocity_phase : float
        First harmonic of ``v_tilde``: ``B_v`` [m/s] and ``phi_v`` [rad].
    mean_position : float
        Mean of p over the orbit [m] (nonzero only with asymmetric limits).
    mean_velocity_state : float
        Mean of v_tilde over the orbit [m/s], the DC bias at the speed
        saturation's input. The mean of ``a_cmd`` is ``-k1 mean_position``.
    thd : float
        Total harmonic distortion of p: RMS of all harmonics but the first
        and the mean, over the first harmonic, from 256 samples per horizon.
    newton_iterations : int
        Newton iterations from the seed that found it first.
    residual : float
        ``max |P(x0) - x0|`` at the returned state [m/s or m].
    residual_history : tuple of float
        That residual before each Newton iteration and after the last.
    seeds : tuple of str
        Seeds from which Newton reached this orbit.
    monodromy : ndarray, shape (2, 2)
        ``dP/dx0`` at the orbit.
    """

    omega: float
    amplitude: float
    periods: int
    initial_state: tuple
    response: complex
    floquet_multipliers: tuple
    stable: bool
    marginal: bool
    switch_times: tuple
    modes: tuple
    accel_amplitude: float
    accel_phase: float
    velocity_amplitude: float
    velocity_phase: float
    mean_position: float
    mean_velocity_state: float
    thd: float
    newton_iterations: int
    residual: float
    residual_history: tuple = field(repr=False)
    seeds: tuple = ()
    monodromy: np.ndarray = field(default=None, repr=False, compare=False)
    model: object = field(default=None, repr=False, compare=False)

    @property
    def max_multiplier(self):
        """Largest Floquet multiplier modulus ``max |mu|`` [-]."""
        return max(abs(mu) for mu in self.floquet_multipliers)

    @property
    def accel_regime(self):
        """Limits of the acceleration saturation reached: ``'linear'``, ``'lower'``,
        ``'upper'`` or ``'both'`` (as `Saturation.regime`)."""
        return _regime({accel for accel, _ in self.modes})

    @property
    def velocity_regime(self):
        """Limits of the speed saturation reached (as `accel_regime`)."""
        return _regime({velocity for _, velocity in self.modes})

    def trajectory(self, times=None):
        """Loop signals along the orbit, from the block table.

        Parameters
        ----------
        times : array_like, optional
            Instants [s] in ``[0, periods * 2 pi / omega]``; default 257
            uniform instants over the orbit.

        Returns
        -------
        dict of ndarray
            ``'t'`` [s] and every signal of `CarFollowingModel.evaluate`:
            ``'p_lead', 'v_lead', 'v_tilde', 'p'``, ``'v'`` [m/s], ``'a_cmd'``,
            ``'a'`` [m/s^2], ...

        Examples
        --------
        >>> from avsat.scenarios import default_model
        >>> (orbit,) = periodic_orbits(default_model(accel=True), 1.0, 8.0)
        >>> sig = orbit.trajectory()
        >>> bool(np.abs(sig['a']).max() <= 5.0)
        True
        """
        loop = _loop(self.model, self.omega, self.periods)
        if times is None:
            times = np.linspace(0.0, loop.horizon, 257)
        times = np.asarray(times, dtype=float)
        if np.any(times < 0) or np.any(times > loop.horizon * (1 + 1e-12)):
            raise ValueError(f"times must lie in [0, {loop.horizon!r}] s")
        run = loop.propagate(self.initial_state, self.amplitude,
                             modes=_mode_index(self.modes[0]))
        states = loop.sample(run, times)
        out = self.model.evaluate(
            states[:, piecewise.STATE_S],
            self.omega * states[:, piecewise.STATE_C],
            states[:, piecewise.STATE_V], states[:, piecewise.STATE_P])
        out["t"] = times
        return out


def _regime(modes):
    lower, upper = "lower" in modes, "upper" in modes
    return ("both" if lower and upper else "lower" if lower
            else "upper" if upper else "linear")


def _mode_index(names):
    return tuple(MODE_NAMES.index(name) for name in names)


def _model_key(model):
    sats = (model.accel_saturation, model.velocity_saturation)
    return (type(model), model.kd, model.kv, model.time_gap, model.actuation_delay,
            *((sat.lower, sat.upper) for sat in sats))


_LOOPS = {}
_LOOP_CACHE_SIZE = 8


def _loop(model, omega, periods):
    """A cached `PiecewiseLinearLoop` (its mode tables are the costly part)."""
    key = (_model_key(model), float(omega), int(periods))
    loop = _LOOPS.pop(key, None)
    if loop is None:
        loop = PiecewiseLinearLoop(model, omega, periods=periods)
    _LOOPS[key] = loop
    while len(_LOOPS) > _LOOP_CACHE_SIZE:
        _LOOPS.pop(next(iter(_LOOPS)))
    return loop


# --------------------------------------------------------------------------
# Newton on the period map


@dataclass
class _Shot:
    """Outcome of Newton from one seed."""

    state: np.ndarray
    run: object
    converged: bool
    iterations: int
    history: list


def _residual(loop, x, amplitude):
    run = loop.propagate(x, amplitude)
    residual = run.final_state[:2] - x
    return run, residual, float(np.max(np.abs(residual)))


def _state_scale(loop, amplitude):
    """Typical sizes of (v_tilde [m/s], p [m]), to measure steps in."""
    return np.array([max(amplitude * loop.omega, 1.0), max(amplitude, 1.0)])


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
        jacobian = run.transition[:2, :2] - np.eye(2)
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
    than `settle` times the first period's change. Returns (x, periods run)."""
    first = None
    for done in range(1, count + 1):
        new = loop.propagate(x, amplitude).final_state[:2]
        change = float(np.max(np.abs(new - x)))
        x = new
        if not np.all(np.isfinite(x)):
            break
        first = change if first is None else first
        if change <= settle * first:
            return x, done
    return x, count


def _multipliers(monodromy):
    mu = np.linalg.eigvals(monodromy)
    order = np.argsort(-np.abs(mu), kind="stable")
    return tuple(complex(m) for m in mu[order])


def _verdict(multipliers, tolerance):
    moduli = np.abs(multipliers)
    marginal = bool(np.any(np.abs(moduli - 1.0) <= tolerance))
    return bool(np.all(moduli < 1.0)) and not marginal, marginal


def _build_orbit(model, loop, omega, amplitude, shot, seeds, tolerance):
    run = shot.run
    horizon = loop.horizon
    y = run.final_state
    S = piecewise
    position_phasor = 2 / horizon * complex(y[S.STATE_XP_IM], y[S.STATE_XP_RE])
    velocity_phasor = 2 / horizon * complex(y[S.STATE_XV_IM], y[S.STATE_XV_RE])
    g = loop.gains
    jw = 1j * omega
    accel_phasor = ((g["p_lead"] + jw * g["v_lead"]) * amplitude
                    + (g["p"] + jw * g["v"]) * position_phasor)
    if amplitude > 0:
        response = position_phasor / amplitude
    else:
        response = complex(model.linear_frequency_response(omega))
    monodromy = run.transition[:2, :2].copy()
    multipliers = _multipliers(monodromy)
    stable, marginal = _verdict(multipliers, tolerance)
    samples = loop.sample(run, np.arange(_THD_SAMPLES) * horizon / _THD_SAMPLES)
    spectrum = np.abs(np.fft.rfft(samples[:, S.STATE_P]))
    fundamental = spectrum[loop.periods]
    others = np.delete(spectrum[1:], loop.periods - 1)
    thd = (float(np.sqrt(np.sum(others**2)) / fundamental) if fundamental > 0
           else 0.0)
    modes = tuple((MODE_NAMES[a], MODE_NAMES[v]) for a, v in run.segment_modes)
    return PeriodicOrbit(
        omega=float(omega), amplitude=float(amplitude), periods=loop.periods,
        initial_state=(float(shot.state[0]), float(shot.state[1])),
        response=complex(response), floquet_multipliers=multipliers,
        stable=stable, marginal=marginal,
        switch_times=tuple(float(t) for t in run.segment_starts[1:]),
        modes=modes,
        accel_amplitude=abs(accel_phasor), accel_phase=_angle(accel_phasor),
        velocity_amplitude=abs(velocity_phasor),
        velocity_phase=_angle(velocity_phasor),
        mean_position=float(y[S.STATE_IP] / horizon),
        mean_velocity_state=float(y[S.STATE_IV] / horizon),
        thd=thd, newton_iterations=shot.iterations,
        residual=float(shot.history[-1]), residual_history=tuple(shot.history),
        seeds=tuple(seeds), monodromy=monodromy, model=model)


def _angle(z):
    return math.atan2(z.imag, z.real) if z != 0 else 0.0


def _harmonic_size(shot):
    """|first harmonic of p| of a shot's orbit (orders attractors by size)."""
    y = shot.run.final_state
    return abs(complex(y[piecewise.STATE_XP_IM], y[piecewise.STATE_XP_RE]))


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
        new = loop.propagate(x, amplitude).final_state[:2]
        if not np.all(np.isfinite(new)):
            return None
        if monodromies is not None:
            for index, (target, monodromy) in enumerate(
                    zip(targets, monodromies, strict=True)):
                error = x - target
                distance = np.linalg.norm(error / scale)
                mismatch = np.linalg.norm((new - target - monodromy @ error) / scale)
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

    Otherwise, edge tracking. In the plane of ``(v_tilde, p)`` the basins of
    two stable orbits are separated by the stable manifold of a saddle
    orbit. Bisection on the segment between them (classifying points by
    where their forward orbit goes) gives a point near that manifold
    (within 1e-3, 1e-5, then 1e-7 of the scaled distance between the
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
                _multipliers(shot.run.transition[:2, :2]), marginal_tolerance)):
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
            x = loop.propagate(x, amplitude).final_state[:2]
    return None


# --------------------------------------------------------------------------
# seeds


def _linear_seed(model, omega, amplitude):
    response = complex(model.linear_frequency_response(omega)) * amplitude
    return np.array([omega * response.real, response.imag])


def _asymmetric(model):
    """Whether a limit pair is not symmetric about 0 (then a DC bias appears)."""
    return any(sat.lower != -sat.upper
               for sat in (model.accel_saturation, model.velocity_saturation))


def _describing_rules(model):
    """The DF rules to seed from: the plain DF, and for asymmetric limits the
    bias-aware one (`avsat.didf`), whose states include the biases."""
    return ("df", "bias_aware") if _asymmetric(model) else ("df",)


# Seed labels by the candidate's describing rule.
_CANDIDATE_LABELS = {"df": "candidate", "bias_aware": "didf candidate"}


def _candidate_seeds(model, omega, amplitude, candidates):
    if candidates is None:
        from .balance import oscillation_candidates

        candidates = []
        for rule in _describing_rules(model):
            try:
                candidates += oscillation_candidates(model, omega, amplitude,
                                                     describing=rule)
            except ValueError:      # no bounded candidate at this point
                pass
    out, counts = [], {}
    for c in candidates:
        label = _CANDIDATE_LABELS.get(c.describing, f"{c.describing} candidate")
        index = counts[label] = counts.get(label, -1) + 1
        out.append((f"{label} {index}", np.array(c.initial_state, dtype=float)))
    return out


def _seed_list(model, omega, amplitude, seeds, candidates):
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
        if "linear" in seeds:
            out.append(("linear", _linear_seed(model, omega, amplitude)))
        if "candidates" in seeds:
            out.extend(_candidate_seeds(model, omega, amplitude, candidates))
        return out
    states = np.asarray(seeds, dtype=float)
    if states.ndim == 1:
        states = states[None, :]
    if states.ndim != 2 or states.shape[1] != 2 or not np.all(np.isfinite(states)):
        raise ValueError("seeds given as states must be finite and shaped (n, 2): "
                         f"(v_tilde [m/s], p [m]) per row, got shape {states.shape}")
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


def periodic_orbits(model, omega, amplitude, *, seeds="candidates", candidates=None,
                    periods=1, saddles=True, tol=1e-11, max_iterations=40,
                    transient_periods=8, max_transient_periods=200,
                    marginal_tolerance=MARGINAL_TOLERANCE):
    """Exact periodic steady states under the leader ``p_lead = R sin(wt)``.

    Shooting with Newton's method on the exact period map, from several
    seeds; see the module docstring for the method, the seeds and the
    stability verdict.

    Parameters
    ----------
    model : CarFollowingModel
        Without actuation delay.
    omega : float
        Leader frequency [rad/s], > 0.
    amplitude : float
        Leader amplitude R [m], >= 0.
    seeds : str, sequence of str, or array_like, optional
        ``'candidates'`` (default: rest and every DF candidate, plus every
        bias-aware candidate for asymmetric limits), ``'rest'``,
        ``'linear'`` (the linear steady state), a list of these, or initial
        states ``(v_tilde [m/s], p [m])`` shaped ``(n, 2)``.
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
        the orbit Newton reaches is neither stable nor marginal, doubling up
        to `max_transient_periods` in all.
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
        For a model with ``actuation_delay > 0``.
    ValueError
        For omega or amplitude out of range, or bad seeds.

    Examples
    --------
    Without limits the orbit is the linear response:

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
    found = []     # [(shot, [labels])]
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

    seed_list = _seed_list(model, omega, amplitude, seeds, candidates)
    guesses = [seed for label, seed in seed_list if "candidate" in label]
    for label, seed in seed_list:
        if isinstance(seed, str):       # 'rest'
            x, done = _iterate(loop, np.zeros(2), amplitude, transient_periods,
                               settle=1e-2)
            shot = _newton(loop, x, amplitude, **options)
            while done < max_transient_periods and not _is_stable(
                    shot, marginal_tolerance):
                more = min(max(done, 1), max_transient_periods - done)
                x = _iterate(loop, x, amplitude, more)[0]
                done += more
                shot = _newton(loop, x, amplitude, **options)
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
        verdicts = [_verdict(_multipliers(shot.run.transition[:2, :2]),
                             marginal_tolerance) for shot, _ in found]
        stable = [shot for (shot, _), (ok, _) in zip(found, verdicts, strict=True)
                  if ok]
        saddle_known = any(not ok and not marginal for ok, marginal in verdicts)
        if len(stable) >= 2 and not saddle_known:
            stable.sort(key=_harmonic_size)
            for first, second in itertools.pairwise(stable):
                shot = _edge_shot(loop, amplitude, first.state, second.state,
                                  guesses=guesses,
                                  monodromies=[shot.run.transition[:2, :2]
                                               for shot in (first, second)],
                                  marginal_tolerance=marginal_tolerance, **options)
                if shot is not None:
                    add("edge", shot)
    orbits = [_build_orbit(model, loop, omega, amplitude, shot, labels,
                           marginal_tolerance) for shot, labels in found]
    return sorted(orbits, key=lambda o: (o.magnitude, o.initial_state))


def _is_stable(shot, tolerance):
    if not shot.converged:
        return False
    stable, marginal = _verdict(_multipliers(shot.run.transition[:2, :2]), tolerance)
    return stable or marginal


_PRIMARY_RULES = ("rest", "smallest")


def primary_orbit(orbits, rule="rest"):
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


def match_candidates(candidates, orbits):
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
    candidates = [None] * len(omegas)
    if _uses_candidates(options.get("seeds", "candidates")):
        # One vectorised harmonic balance per describing rule for the chunk.
        from .balance import candidate_lists

        candidates = [[] for _ in omegas]
        for rule in _describing_rules(model):
            lists, unbounded = candidate_lists(
                model, np.asarray(omegas, dtype=float),
                np.asarray(amplitudes, dtype=float), describing=rule)
            for point, found, bad in zip(candidates, lists, unbounded, strict=True):
                if not bad:
                    point.extend(found)
    return [periodic_orbits(model, w, r, candidates=c, **options)
            for w, r, c in zip(omegas, amplitudes, candidates, strict=True)]


def periodic_orbit_response(model, omega, amplitude, *, primary="rest",
                            executor=None, chunk_size=None, **options):
    """Exact-orbit frequency response on a grid, as a `NonlinearFrequencyResponse`.

    Runs `periodic_orbits` at every point of ``amplitude x omega``.

    Parameters
    ----------
    model : CarFollowingModel
        Without actuation delay.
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
        Points per chunk.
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
    if w.ndim != 1 or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ValueError("omega must be 1-D, finite and > 0 [rad/s]")
    r = np.asarray(amplitude, dtype=float)
    if r.ndim > 1 or not np.all(np.isfinite(r)) or np.any(r < 0):
        raise ValueError("amplitude must be a scalar or 1-D, finite and >= 0 [m]")
    if model.actuation_delay > 0:
        _loop(model, float(w[0]), 1)    # raises the NotImplementedError
    amplitudes = np.atleast_1d(r)
    # Omega-major order, so that consecutive points share a loop's tables.
    grid_w, grid_r = np.meshgrid(w, amplitudes, indexing="ij")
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
