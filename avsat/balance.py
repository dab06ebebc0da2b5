"""Harmonic balance of the forced loop: every oscillation candidate.

For the leader ``p_lead = R sin(wt)``, let ``A = B_a exp(j phi_a)`` be the
phasor of the commanded acceleration ``a_cmd`` (``x(t) = Im(X exp(jwt))``
throughout), ``N = N_a(B_a) N_v(B_v)`` the product of the two describing
functions with ``B_v = B_a N_a(B_a) / w`` (an absent limit has N = 1) and
``Nd = N exp(-j w d)`` with the actuation delay d. Following the signal round
the loop (controller, saturation, delay, two integrators) gives the balance
of the seed's Section 4.2 in phasor form (``shared/NOTES.md`` section 3)::

    A (1 - Nd k1/w^2 + j Nd k3/w) = R (k1 + j w k2),
    F = p / p_lead = -Nd A / (w^2 R).

Write ``c = exp(-j w d) (k1/w^2 - j k3/w)`` and ``Q = k1 + j w k2``. Taking
moduli leaves one real equation in ``B_a``::

    g(B_a) = B_a |1 - N(B_a) c| - R |Q| = 0,

and the phase follows: ``phi_a = angle Q - angle(1 - N c)``. This is the
seed's eqs. (control triag1)-(both triag2) for all four cases at once, and
with the delay. The seed's two-case ``tan^-1`` form is replaced by ``angle``,
which needs no case split.

All roots, with a proof of the search range
---------------------------------------------
N is real and lies in ``[N_inf, 1]``, where ``N_inf`` is its large-amplitude
limit (0 for a two-sided limit, 1/2 one-sided, 1 none). So

* ``|1 - N c| <= max(|1 - N_inf c|, |1 - c|)`` (convex in N), hence every
  root has ``B_a >= R|Q| / max(...)``;
* ``|1 - N c| >= delta``, the distance from 1 to the segment
  ``[N_inf c, c]``, hence every root has ``B_a <= R|Q| / delta``;
* ``B (N - N_inf) <= Y``, a bound on the first harmonic of the clipped part
  (each finite limit ``L`` contributes at most ``2 |L| / pi``), hence
  ``g >= B |1 - N_inf c| - Y |c| - R|Q|`` and every root has
  ``B_a <= (R|Q| + Y|c|) / |1 - N_inf c|``.

``delta = 0`` means that ``1 - N c = 0`` for some admissible N: the
first-harmonic condition of a self-sustained oscillation of the unforced
loop (see `avsat.limit_cycles`), possible only with delay. Then the third
bound still holds unless ``N_inf c = 1`` as well; where no bound holds, the
point is flagged ``unbounded`` and gets no candidate, never a number.

Inside the range, ``g`` is evaluated on a logarithmic scan that also
contains the regime boundaries (``B_a`` at the acceleration limits, and the
``B_a`` at which ``B_v`` reaches a speed limit), where g has kinks. Sign
changes give brackets; local extrema of g without a sign change (two roots
closer than the scan step, nearly tangent) are refined with a bracketing
minimiser and split into two brackets when they cross zero, or kept as one
double root when they touch it. All brackets of a whole grid are refined in
one call to `scipy.optimize.elementwise.find_root` (Chandrupatla's method, a
Brent-class bracketing solver), so a scalar call is a one-point grid of the
same solver.
"""

import math
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from scipy.optimize import elementwise

from .didf import PLAIN, describing_rule
from .stability import MARGINAL_TOLERANCE, candidate_verdicts

__all__ = ["OscillationCandidate", "oscillation_candidates"]

#: Points of the logarithmic scan of B_a per grid point (regime boundaries
#: are added to these).
N_SCAN = 96

# Relative widening of the proven root range, so that roots never sit on its
# ends; and the relative size under which a local extremum of g counts as a
# double (tangent) root.
_RANGE_MARGIN = 1e-6
_TANGENT_TOLERANCE = 1e-12
# Relative distance under which two roots are the same root.
_DUPLICATE_TOLERANCE = 1e-9
_ROOT_TOLERANCES = dict(xrtol=4 * np.finfo(float).eps, xatol=0.0)


class FirstHarmonic:
    """``magnitude`` and ``phase`` of a record's complex ``response`` F.

    Shared by the records of every method (`OscillationCandidate`,
    `avsat.PeriodicOrbit`, `avsat.simulate.SimulatedSteadyState`), so that
    ``|F|`` and ``angle F`` mean the same everywhere.
    """

    __slots__ = ()

    @property
    def magnitude(self):
        """``|F|`` [-]."""
        return abs(self.response)

    @property
    def phase(self):
        """``angle F`` [rad]."""
        return math.atan2(self.response.imag, self.response.real)


@dataclass(frozen=True)
class OscillationCandidate(FirstHarmonic):
    """One forced-oscillation candidate of the harmonic balance.

    Phases are relative to the leader ``p_lead = R sin(wt)``: in steady state
    the commanded acceleration is ``a_cmd(t) = B_a sin(wt + phi_a)`` and the
    unsaturated speed state is ``v~(t) = B_v sin(wt + phi_v)`` (first
    harmonics).

    Attributes
    ----------
    omega : float
        Frequency [rad/s].
    amplitude : float
        Leader amplitude R [m].
    accel_amplitude : float
        B_a, amplitude of ``a_cmd`` at the acceleration saturation's input
        [m/s^2].
    accel_phase : float
        phi_a [rad], in ``(-pi, pi]``.
    velocity_amplitude : float
        B_v = B_a N_a(B_a) / w, amplitude of ``v~`` at the speed saturation's
        input [m/s].
    velocity_phase : float
        phi_v = phi_a - w d - pi/2 [rad] (the delay d and the integrator
        shift the fundamental), in ``(-pi, pi]``.
    response : complex
        F = p / p_lead = -N exp(-jwd) A / (w^2 R). For ``R = 0`` it is the
        small-signal limit T(jw) while the oscillation itself is zero.
    stable : bool
        The incremental locus does not encircle -1 (`avsat.incremental_locus`).
    marginal : bool
        The locus passes within `locus_distance` < the marginal tolerance of
        -1: the verdict is not to be trusted.
    accel_regime, velocity_regime : str
        ``'linear'``, ``'lower'``, ``'upper'`` or ``'both'``: which limits of
        each saturation the candidate reaches.
    accel_gain, velocity_gain : float
        The describing functions N_a(B_a) and N_v(B_v).
    winding_number : int
        Encirclements of -1 by the locus over one period of theta.
    locus_distance : float
        ``min over theta of |1 + T_o(jw; theta)|``.
    describing : str
        The describing rule of the balance: ``'df'`` (the seed's DF,
        ``method='idf'``) or ``'bias_aware'`` (``method='didf'``; see
        `avsat.didf`). For ``'bias_aware'``, `accel_gain` and
        `velocity_gain` are the bias-aware gains and the regimes are those
        of the biased sinusoids.
    accel_bias : float
        b_a, mean of ``a_cmd`` [m/s^2]: the bias that gives the saturated
        acceleration zero mean. 0.0 for ``'df'``.
    velocity_bias : float
        b_v, mean of ``v~`` [m/s]: the bias that gives the saturated speed
        zero mean. 0.0 for ``'df'``.
    position_offset : float
        Mean of the follower's oscillatory position p [m], ``-b_a / k1``
        (from ``mean a_cmd = -k1 mean p + k3 mean v`` with ``mean v = 0``).
        0.0 for ``'df'``.

    Examples
    --------
    >>> from avsat.scenarios import misjudged_model
    >>> low, middle, high = oscillation_candidates(misjudged_model(),
    ...                                            2 * np.pi * 0.1, 1.8)
    >>> [c.stable for c in (low, middle, high)]
    [True, False, True]
    >>> round(high.accel_amplitude, 3), high.accel_regime, round(high.magnitude, 3)
    (4.125, 'both', 1.774)
    >>> v0, p0 = high.initial_state      # on the predicted orbit at t = 0
    """

    omega: float
    amplitude: float
    accel_amplitude: float
    accel_phase: float
    velocity_amplitude: float
    velocity_phase: float
    response: complex
    stable: bool
    marginal: bool
    accel_regime: str = "linear"
    velocity_regime: str = "linear"
    accel_gain: float = 1.0
    velocity_gain: float = 1.0
    winding_number: int = 0
    locus_distance: float = field(default=math.inf, compare=False)
    describing: str = "df"
    accel_bias: float = 0.0
    velocity_bias: float = 0.0
    position_offset: float = 0.0

    @property
    def accel_phasor(self):
        """``B_a exp(j phi_a)`` [m/s^2]."""
        return self.accel_amplitude * complex(math.cos(self.accel_phase),
                                              math.sin(self.accel_phase))

    @property
    def velocity_phasor(self):
        """``B_v exp(j phi_v)``, the phasor of ``v~`` [m/s]."""
        return self.velocity_amplitude * complex(math.cos(self.velocity_phase),
                                                 math.sin(self.velocity_phase))

    @property
    def position_phasor(self):
        """``F R``, the phasor of the follower's oscillatory position p [m]."""
        return self.response * self.amplitude

    @property
    def initial_state(self):
        """``(v~(0), p(0))`` on the predicted orbit at ``t = 0`` [m/s, m].

        The imaginary parts of `velocity_phasor` and `position_phasor`
        (``p_lead(0) = 0``), plus the means `velocity_bias` and
        `position_offset` (zero for ``'df'``). With a limit reached the true
        orbit is not a sinusoid, so this state is close to it, not on it.
        """
        velocity, position = self.velocity_phasor.imag, self.position_phasor.imag
        if self.velocity_bias or self.position_offset:
            velocity, position = (velocity + self.velocity_bias,
                                  position + self.position_offset)
        return velocity, position


# --------------------------------------------------------------------------
# validation


def _check_omega(omega):
    w = np.asarray(omega, dtype=float)
    if w.ndim > 1:
        raise ValueError(f"omega must be a scalar or 1-D, got shape {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("omega must be finite [rad/s]")
    if np.any(w <= 0):
        raise ValueError(f"omega must be > 0 [rad/s], got min {w.min()!r}")
    return w


def _check_amplitude(amplitude):
    r = np.asarray(amplitude, dtype=float)
    if r.ndim > 1:
        raise ValueError(f"amplitude must be a scalar or 1-D, got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("amplitude R must be finite [m]")
    if np.any(r < 0):
        raise ValueError(f"amplitude R must be >= 0 [m], got min {r.min()!r}")
    return r


# --------------------------------------------------------------------------
# the loop seen by the first harmonic


def loop_coefficients(model, omega):
    """``c = exp(-jwd)(k1/w^2 - j k3/w)`` and ``Q = k1 + j w k2`` (arrays)."""
    w = np.asarray(omega, dtype=float)
    c = np.exp(-1j * w * model.actuation_delay) * (model.k1 / w**2
                                                    - 1j * model.k3 / w)
    return c, model.k1 + 1j * w * model.k2


def loop_gains(model, omega, accel_amplitude, *, describing="df"):
    """``(N_a, B_v, N_v)`` for accel amplitudes B_a [m/s^2] (broadcasting).

    `describing` is ``'df'`` (the seed's DF) or ``'bias_aware'`` (the gains
    at the zero-mean biases, `avsat.didf`), or a rule object from there.
    """
    rule = describing_rule(describing)
    accel_amplitude = np.asarray(accel_amplitude, dtype=float)
    accel_gain = rule.gain(model.accel_saturation, accel_amplitude)
    velocity_amplitude = accel_amplitude * accel_gain / omega
    velocity_gain = rule.gain(model.velocity_saturation, velocity_amplitude)
    return accel_gain, velocity_amplitude, velocity_gain


def _residual(model, rule, accel_amplitude, omega, c_real, c_imag, forcing):
    """g(B_a) = B_a |1 - N c| - R|Q|, elementwise (the solvers' callback)."""
    accel_gain, _, velocity_gain = loop_gains(model, omega, accel_amplitude,
                                              describing=rule)
    gain = accel_gain * velocity_gain
    return accel_amplitude * np.hypot(1 - gain * c_real, gain * c_imag) - forcing


def _root_range(model, omega, forcing, c, rule=PLAIN):
    """Proven bounds ``(lower, upper)`` on every root of g; upper may be inf.

    Uses the rule's ``(N_inf, Y)`` per saturation: N in [N_inf, 1] and
    ``B (N(B) - N_inf) <= Y``.
    """
    na_inf, ya = rule.bounds(model.accel_saturation)
    nv_inf, yv = rule.bounds(model.velocity_saturation)
    n_inf = na_inf * nv_inf
    # B (N_a N_v - N_inf) = B N_a (N_v - N_v,inf) + N_v,inf B (N_a - N_a,inf)
    # and B N_a = w B_v, so it is at most w Y_v + N_v,inf Y_a.
    clipped = omega * yv + nv_inf * ya
    far = n_inf * c
    # distance from 1 to the segment [far, c] of admissible N c
    span = c - far
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.clip(np.real((1 - far) * np.conj(span)) / np.abs(span)**2, 0, 1)
    t = np.where(np.abs(span) > 0, t, 0.0)
    delta = np.abs(1 - far - t * span)
    far_gap = np.abs(1 - far)
    with np.errstate(divide="ignore"):
        upper = np.minimum(np.where(delta > 0, forcing / delta, np.inf),
                           np.where(far_gap > 0,
                                    (forcing + clipped * np.abs(c)) / far_gap,
                                    np.inf))
        lower = forcing / np.maximum(far_gap, np.abs(1 - c))
    return lower, upper, delta


def _velocity_breakpoints(model, omega, upper, rule=PLAIN):
    """B_a at which B_v = B_a N_a(B_a)/w reaches each speed regime boundary."""
    sat_a, sat_v = model.accel_saturation, model.velocity_saturation
    limits = rule.breakpoints(sat_v)
    if sat_v.lower == -sat_v.upper:
        limits = limits[:1]
    linear_edge = sat_a.linear_amplitude
    points = []
    for limit in limits:
        target = omega * limit
        point = np.where(target <= linear_edge, target, np.nan)
        need = (target > linear_edge) & np.isfinite(upper)
        if need.any():
            lo = np.full(need.sum(), linear_edge)
            hi = upper[need]
            tgt = target[need]
            ok = hi * rule.gain(sat_a, hi) > tgt
            if ok.any():
                res = elementwise.find_root(
                    lambda b, tg: b * rule.gain(sat_a, b) - tg,
                    (lo[ok], hi[ok]), args=(tgt[ok],),
                    tolerances=_ROOT_TOLERANCES)
                sub = np.full(need.sum(), np.nan)
                sub[ok] = res.x
                point[need] = sub
        points.append(point)
    return points


def _scan_points(model, omega, lower, upper, n_scan, rule=PLAIN):
    """Logarithmic scan of [lower, upper] plus the regime boundaries, sorted.

    One more point on each side, outside the proven range, makes the two end
    intervals interior: an extremum of g (a nearly tangent root pair) just
    inside an end of the range is then a strict local extremum of the scan.
    Outside the range g keeps its sign, so no root is found there.
    """
    lo = lower * (1 - _RANGE_MARGIN)
    hi = upper * (1 + _RANGE_MARGIN)
    steps = np.arange(-1, n_scan + 1) / (n_scan - 1)
    scan = lo[:, None] * (hi / lo)[:, None] ** steps[None, :]
    breaks = [np.full_like(lo, x) for x in rule.breakpoints(model.accel_saturation)]
    breaks += _velocity_breakpoints(model, omega, upper, rule)
    if breaks:
        extra = np.stack(breaks, axis=1)
        inside = (extra > lo[:, None]) & (extra < hi[:, None])
        # Breakpoints outside the range become copies of the outermost scan
        # point: equal neighbours at the end make neither a sign change nor
        # a strict extremum.
        extra = np.where(inside, extra, scan[:, -1:])
        scan = np.sort(np.concatenate([scan, extra], axis=1), axis=1)
    return scan


def _refine_roots(model, rule, omega, c, forcing, rows, left, right):
    """Roots of g in the brackets ``(left, right)`` of grid points ``rows``."""
    if rows.size == 0:
        return np.empty(0)
    res = elementwise.find_root(
        partial(_residual, model, rule), (left, right),
        args=(omega[rows], c.real[rows], c.imag[rows], forcing[rows]),
        tolerances=_ROOT_TOLERANCES)
    return res.x


def solve_balance(model, omega, amplitude, *, n_scan=N_SCAN, describing="df"):
    """All roots B_a of the amplitude balance on a flat grid of points.

    The one solver behind `oscillation_candidates` and
    `avsat.frequency_response`, for both describing rules.

    Parameters
    ----------
    model : CarFollowingModel
    omega, amplitude : ndarray
        Aligned 1-D arrays [rad/s], [m] (already validated).
    n_scan : int
        Scan points per grid point.
    describing : {'df', 'bias_aware'}
        Which describing function the balance uses (`avsat.didf`): the
        seed's (``'idf'``) or the gains at the zero-mean biases (``'didf'``).
        The amplitude equation, its proven range and the scan are the same.

    Returns
    -------
    roots : ndarray, shape (n_points, max_roots)
        The roots B_a [m/s^2] of each point in increasing order, NaN-padded.
        ``R = 0`` gives the single root 0.
    unbounded : ndarray of bool
        Points without a proven bound on the roots (no candidate returned).
    tangent : ndarray of bool, shape like `roots`
        Roots found as a double root (g touches zero without crossing).
    """
    rule = describing_rule(describing)
    omega = np.asarray(omega, dtype=float)
    amplitude = np.asarray(amplitude, dtype=float)
    c, q = loop_coefficients(model, omega)
    forcing = amplitude * np.abs(q)
    lower, upper, _ = _root_range(model, omega, forcing, c, rule)
    unbounded = ~np.isfinite(upper) & (forcing > 0)
    active = np.flatnonzero((forcing > 0) & ~unbounded)
    zero = np.flatnonzero(forcing == 0)
    found = [(zero, np.zeros(zero.size), np.zeros(zero.size, dtype=bool))]
    if active.size:
        found += _roots_of_active(model, rule, omega, c, forcing, active,
                                  lower[active], upper[active], n_scan)
    rows = np.concatenate([f[0] for f in found]).astype(int)
    roots = np.concatenate([f[1] for f in found])
    tangent = np.concatenate([f[2] for f in found])
    return _collect(omega.size, rows, roots, tangent, unbounded)


def _roots_of_active(model, rule, omega, c, forcing, active, lower, upper, n_scan):
    """Scan, bracket and refine; a list of (rows, roots, tangent) triples."""
    w, cc, f = omega[active], c[active], forcing[active]
    scan = _scan_points(model, w, lower, upper, n_scan, rule)
    values = _residual(model, rule, scan, w[:, None], cc.real[:, None],
                       cc.imag[:, None], f[:, None])
    found = []
    # exact zeros on the scan are roots already
    zr, zc = np.nonzero(values == 0)
    found.append((active[zr], scan[zr, zc], np.zeros(zr.size, dtype=bool)))
    # sign changes
    sr, sc = np.nonzero(values[:, :-1] * values[:, 1:] < 0)
    found.append((active[sr],
                  _refine_roots(model, rule, omega, c, forcing, active[sr],
                                scan[sr, sc], scan[sr, sc + 1]),
                  np.zeros(sr.size, dtype=bool)))
    # strict local extrema without a sign change: nearly tangent root pairs
    mid, prev, nxt = values[:, 1:-1], values[:, :-2], values[:, 2:]
    is_min = (mid > 0) & (mid < prev) & (mid < nxt)
    is_max = (mid < 0) & (mid > prev) & (mid > nxt)
    er, ec = np.nonzero(is_min | is_max)
    if er.size:
        found += _split_extrema(
            model, rule, omega, c, forcing, active[er], scan[er, ec], scan[er, ec + 1],
            scan[er, ec + 2], np.where(is_min[er, ec], 1.0, -1.0))
    return found


def _split_extrema(model, rule, omega, c, forcing, rows, left, middle, right, sign):
    """Refine extrema of g; where they cross zero, return the two roots."""
    def objective(b, w, cr, ci, f, s):
        return s * _residual(model, rule, b, w, cr, ci, f)

    args = (omega[rows], c.real[rows], c.imag[rows], forcing[rows], sign)
    res = elementwise.find_minimum(objective, (left, middle, right), args=args)
    extreme, value = res.x, res.f_x  # value = sign * g at the extremum
    touch = np.abs(value) <= _TANGENT_TOLERANCE * forcing[rows]
    cross = (value < 0) & ~touch
    found = [(rows[touch], extreme[touch], np.ones(touch.sum(), dtype=bool))]
    if cross.any():
        r = rows[cross]
        for lo, hi in ((left[cross], extreme[cross]), (extreme[cross], right[cross])):
            found.append((r, _refine_roots(model, rule, omega, c, forcing, r, lo, hi),
                          np.zeros(r.size, dtype=bool)))
    return found


def _collect(n, rows, roots, tangent, unbounded):
    """Sort roots per point, drop duplicates, pad with NaN."""
    order = np.lexsort((roots, rows))
    rows, roots, tangent = rows[order], roots[order], tangent[order]
    if rows.size:
        same_row = np.r_[False, rows[1:] == rows[:-1]]
        close = np.r_[False, np.abs(np.diff(roots))
                      <= _DUPLICATE_TOLERANCE * np.abs(roots[1:])]
        keep = ~(same_row & close)
        rows, roots, tangent = rows[keep], roots[keep], tangent[keep]
    counts = np.bincount(rows, minlength=n)
    width = max(1, int(counts.max()) if counts.size else 1)
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    column = np.arange(rows.size) - starts[rows]
    out = np.full((n, width), np.nan)
    out_tangent = np.zeros((n, width), dtype=bool)
    out[rows, column] = roots
    out_tangent[rows, column] = tangent
    return out, unbounded, out_tangent


# --------------------------------------------------------------------------
# candidate fields, vectorised


def _wrap(phase):
    """Wrap to (-pi, pi]."""
    return np.pi - np.mod(np.pi - phase, 2 * np.pi)


def candidate_fields(model, omega, amplitude, accel_amplitude, *, describing="df"):
    """Every field of the candidates given their B_a, vectorised.

    Parameters
    ----------
    omega, amplitude : ndarray, shape (n,)
    accel_amplitude : ndarray, shape (n, m)
        Roots B_a, NaN where a point has fewer than m.
    describing : {'df', 'bias_aware'}
        The describing rule the roots were found with.

    Returns
    -------
    dict of ndarray, shape (n, m)
    """
    rule = describing_rule(describing)
    sat_a, sat_v = model.accel_saturation, model.velocity_saturation
    w = omega[:, None]
    b = accel_amplitude
    valid = np.isfinite(b)
    b0 = np.where(valid, b, 0.0)
    accel_gain, accel_bias = rule.gain_and_bias(sat_a, b0)
    velocity_amplitude = b0 * accel_gain / w
    velocity_gain, velocity_bias = rule.gain_and_bias(sat_v, velocity_amplitude)
    gain = accel_gain * velocity_gain
    c, q = loop_coefficients(model, omega)
    balance = 1 - gain * c[:, None]
    delay = np.exp(-1j * w * model.actuation_delay)
    accel_phase = _wrap(np.angle(q)[:, None] - np.angle(balance))
    response = -gain * delay * q[:, None] / (w**2 * balance)
    nan = np.nan
    return dict(
        accel_amplitude=np.where(valid, b, nan),
        accel_phase=np.where(valid, accel_phase, nan),
        velocity_amplitude=np.where(valid, velocity_amplitude, nan),
        velocity_phase=np.where(
            valid, _wrap(accel_phase - w * model.actuation_delay - np.pi / 2), nan),
        response=np.where(valid, response, nan + 0j),
        accel_gain=np.where(valid, accel_gain, nan),
        velocity_gain=np.where(valid, velocity_gain, nan),
        accel_regime=rule.regime(sat_a, b0, accel_bias),
        velocity_regime=rule.regime(sat_v, velocity_amplitude, velocity_bias),
        accel_bias=np.where(valid, accel_bias, nan),
        velocity_bias=np.where(valid, velocity_bias, nan),
        # mean a_cmd = -k1 mean p + k3 mean v, and mean v = 0
        position_offset=np.where(valid, -accel_bias / model.k1 + 0.0, nan),
    )


def _check_options(n_scan, marginal_tolerance):
    if isinstance(n_scan, bool) or not isinstance(n_scan, (int, np.integer)) \
            or n_scan < 8:
        raise ValueError(f"n_scan must be an integer >= 8, got {n_scan!r}")
    tol = float(marginal_tolerance)
    if not (math.isfinite(tol) and tol >= 0):
        raise ValueError(f"marginal_tolerance must be finite and >= 0, got "
                         f"{marginal_tolerance!r}")


def candidate_grid(model, omega, amplitude, *, n_scan=N_SCAN,
                   marginal_tolerance=MARGINAL_TOLERANCE, describing="df"):
    """Candidates of a flat grid, as arrays (the grid path of the solver).

    `describing` (``'df'`` or ``'bias_aware'``) picks the describing rule of
    the balance and of the stability verdicts (`avsat.didf`).

    Returns
    -------
    fields : dict of ndarray, shape (n, m)
        `candidate_fields` plus ``stable``, ``marginal``, ``winding_number``
        and ``locus_distance``; ``valid`` marks the real entries.
    unbounded : ndarray of bool, shape (n,)
    """
    _check_options(n_scan, marginal_tolerance)
    rule = describing_rule(describing)
    roots, unbounded, _ = solve_balance(model, omega, amplitude, n_scan=int(n_scan),
                                        describing=rule)
    fields = candidate_fields(model, omega, amplitude, roots, describing=rule)
    valid = np.isfinite(roots)
    point_omega = np.broadcast_to(omega[:, None], roots.shape)[valid]
    verdicts = candidate_verdicts(model, point_omega, roots[valid],
                                  marginal_tolerance=marginal_tolerance,
                                  describing=rule)
    for key, value in verdicts.items():
        full = np.zeros(roots.shape, dtype=value.dtype)
        if key == "locus_distance":
            full[:] = np.nan
        full[valid] = value
        fields[key] = full
    fields["valid"] = valid
    fields["describing"] = rule.name
    return fields, unbounded


_FIELD_NAMES = ("accel_amplitude", "accel_phase", "velocity_amplitude",
                "velocity_phase", "response", "stable", "marginal", "accel_regime",
                "velocity_regime", "accel_gain", "velocity_gain", "winding_number",
                "locus_distance", "accel_bias", "velocity_bias", "position_offset")


def candidates_from_fields(omega, amplitude, fields):
    """Per grid point, the list of its `OscillationCandidate` objects."""
    columns = {name: fields[name].tolist() for name in _FIELD_NAMES}
    valid = fields["valid"].tolist()
    describing = fields.get("describing", "df")
    omega, amplitude = np.asarray(omega).tolist(), np.asarray(amplitude).tolist()
    out = []
    for i, row in enumerate(valid):
        out.append([OscillationCandidate(
            omega=omega[i], amplitude=amplitude[i], describing=describing,
            **{name: columns[name][i][j] for name in _FIELD_NAMES})
            for j, ok in enumerate(row) if ok])
    return out


def candidate_lists(model, omega, amplitude, *, n_scan=N_SCAN,
                    marginal_tolerance=MARGINAL_TOLERANCE, describing="df"):
    """Candidates of a flat grid: ``(list of lists, unbounded flags)``."""
    fields, unbounded = candidate_grid(model, omega, amplitude, n_scan=n_scan,
                                       marginal_tolerance=marginal_tolerance,
                                       describing=describing)
    return candidates_from_fields(omega, amplitude, fields), unbounded


def oscillation_candidates(model, omega, amplitude, *,
                           marginal_tolerance=MARGINAL_TOLERANCE, n_scan=N_SCAN,
                           describing="df"):
    """Every forced-oscillation candidate for the leader ``R sin(wt)``.

    Solves the first-harmonic balance (seed Section 4.2, phasor form of
    ``shared/NOTES.md`` section 3) for all roots B_a over a proven range, and
    labels each root stable or not by the incremental-input describing
    function (seed Section 5, with the corrections of NOTES.md section 4;
    see `avsat.incremental_locus`). This is the one-point case of the grid
    solver behind `avsat.frequency_response`.

    Parameters
    ----------
    model : CarFollowingModel
        Gains, limits and actuation delay. An absent limit has N = 1.
    omega : float
        Frequency [rad/s], finite and > 0.
    amplitude : float
        Leader amplitude R [m], finite and >= 0.
    marginal_tolerance : float, optional
        A candidate is `marginal` when its incremental locus passes within
        this distance of -1 (default `avsat.stability.MARGINAL_TOLERANCE`).
    n_scan : int, optional
        Points of the logarithmic scan of B_a (regime boundaries are added).
    describing : {'df', 'bias_aware'}, optional
        ``'df'`` (default): the seed's describing function. ``'bias_aware'``:
        each saturation's input carries the bias that gives its output zero
        mean, as the integrators demand in a periodic steady state; the
        candidates then carry `accel_bias`, `velocity_bias` and
        `position_offset` (`avsat.didf`, ``method='didf'`` of
        `avsat.frequency_response`). Equal for symmetric limits.

    Returns
    -------
    list of OscillationCandidate
        Sorted by increasing ``accel_amplitude`` (hence increasing ``|F|``:
        ``B_a N = w B_v N_v`` grows with B_a). ``R = 0`` gives one candidate
        with zero amplitudes.

    Raises
    ------
    ValueError
        For ``omega <= 0``, non-finite omega or R, ``R < 0``; and when no
        bound on the amplitude exists at this frequency (the loop's
        large-amplitude first harmonic has a pole at j omega).

    Examples
    --------
    The seed's default controller with ``|a| <= 5`` m/s^2 and speeds in
    [0, 20] m/s, for a leader of amplitude 20 m at 0.3 Hz:

    >>> from avsat.scenarios import default_model
    >>> model = default_model(accel=True, velocity=True)
    >>> (cand,) = oscillation_candidates(model, 2 * np.pi * 0.3, 20.0)
    >>> cand.accel_regime, cand.stable
    ('both', True)
    >>> round(cand.magnitude, 4)
    0.0895
    >>> round(float(abs(model.linear_frequency_response(2 * np.pi * 0.3))), 4)
    0.6286

    Without limits the candidate is the linear response:

    >>> linear = oscillation_candidates(default_model(), 1.0, 3.0)
    >>> linear[0].response, complex(default_model().linear_frequency_response(1.0))
    ((0.6666666666666666-0.3333333333333333j), (0.6666666666666666-0.3333333333333333j))
    """
    w = _check_omega(omega)
    r = _check_amplitude(amplitude)
    if w.ndim or r.ndim:
        raise ValueError("oscillation_candidates takes a scalar omega and amplitude; "
                         "use avsat.frequency_response for grids")
    w, r = w.reshape(1), r.reshape(1)
    (candidates,), unbounded = candidate_lists(
        model, w, r, n_scan=n_scan, marginal_tolerance=marginal_tolerance,
        describing=describing)
    if unbounded[0]:
        raise ValueError(
            f"no bounded oscillation at omega={float(w[0])!r} rad/s: the loop's "
            "first harmonic has a pole there for large amplitudes "
            "(the limit-cycle condition 1 = N c with N at its large-amplitude "
            "limit); see avsat.limit_cycles")
    return candidates
