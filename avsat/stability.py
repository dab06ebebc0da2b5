"""Stability of oscillations: incremental-input DF loci and limit cycles.

Forced oscillations (seed Section 5)
------------------------------------
A small perturbation ``eps sin(wt + theta)`` riding on the input of a
saturation whose main input is ``B sin(wt)`` sees the incremental-input DF
``N_inc(B, theta) = N + (B/2) N'(B) (1 + exp(-2j theta))`` (a circle of centre
``N + B N'/2`` and radius ``|B N'/2|``, period pi in theta;
`avsat.Saturation.incremental_describing_function`).

The perturbation loop, derived from the controller ``a_cmd = k1 (p_lead - p)
+ k2 v_lead + k3 v``. Splitting ``k3 v = -k2 v + (k3 + k2) v`` gives

    a_cmd = (k1 + k2 s)(p_lead - p) + (k3 + k2) v,

so a perturbation goes through the PD part ``(k1 + k2 s)`` on ``-p``, the
acceleration saturation's gain ``N_a,inc`` (and the delay ``exp(-s d)``),
``1/s``, the speed saturation's gain ``N_v,inc`` (giving v), ``1/s`` (giving
p), and v feeds back into ``a_cmd`` with the gain ``(k3 + k2)``. Hence

    H(s)   = Ninc / (s - (k3 + k2) Ninc),    Ninc = N_a,inc N_v,inc exp(-s d),
    T_o(s) = (k1 + k2 s) H(s) / s.

Three corrections to the seed's printed Section 5.3 (``shared/NOTES.md``
section 4), each checked here:

* The inner gain is ``k3 + k2``, not ``k3 - k2``: with ``Ninc = 1``,
  ``T_o / (1 + T_o) = (k1 + k2 s) / (s^2 - k3 s + k1) = T(s)`` only with
  ``k3 + k2`` (tested in ``tests/test_stability.py``).
* The denominator of eq. (incremental characteristic both) holds
  ``N_a,inc(B_a, theta_a) N_v,inc(B_v, theta_v)`` (the seed prints
  ``N_v,inc(B_a, theta_a)``): it is the same product as the numerator,
  since both come from the one forward path.
* ``theta_v = theta_a + angle N_a,inc(B_a, theta_a)``, without the seed's
  ``-pi/2``: the integrator and the delay between the two saturations shift
  the main signal and the perturbation alike, so their relative phase is
  only changed by the acceleration saturation itself. With the printed
  ``-pi/2`` all three candidates of a jump-resonance set come out stable;
  with the correction the middle one is unstable (tested, and confirmed by
  simulation).

For the bias-aware balance (``describing='bias_aware'``, ``method='didf'``)
N and N' in ``N_inc`` are the bias-aware gain and its total derivative along
the zero-mean bias; `avsat.didf` derives this and compares it with Floquet
multipliers.

The candidate is stable when the closed locus ``T_o(jw; theta)``, theta over
one period, does not encircle -1 (seed Section 5.3). The winding number is
computed robustly by `winding_number`. The criterion only tests
perturbations at the forcing frequency (seed Section 5.1). A candidate that
reaches no limit has ``Ninc = 1`` and its locus is one point; its
incremental loop is the linear loop, so its verdict is the exact one of the
linear loop instead (stable unless the delay exceeds `delay_margin`).

Unforced oscillations (seed Section 4.1)
----------------------------------------
Without the leader the first-harmonic balance is ``1 = N(B_a) c(w)`` with
``c = exp(-jwd)(k1/w^2 - j k3/w)``: c must be real and ``>= 1``. Without
delay ``Im c = -k3/w > 0`` never vanishes, so there is no limit cycle
(the seed's Proposition 1). With a delay ``Im c = 0`` where
``k1 sin(wd) + k3 w cos(wd) = 0``; `limit_cycles` finds these and the
amplitudes that close the balance.
"""

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq, elementwise

from .didf import PLAIN, describing_rule

__all__ = [
    "MARGINAL_TOLERANCE",
    "LimitCycle",
    "delay_margin",
    "incremental_locus",
    "limit_cycles",
    "locus_plot",
    "winding_number",
]

#: A locus that passes within this distance of -1 marks its candidate
#: ``marginal``: the verdict of the winding number is not to be trusted.
#: The distance ``min |1 + T_o|`` is dimensionless (T_o is a loop gain).
MARGINAL_TOLERANCE = 1e-6

# Samples of theta per period at first, the refinement factor and the
# number of refinements of the winding number.
_THETA_SAMPLES = 128
_REFINE_FACTOR = 8
_REFINEMENTS = 3
# The polygon of samples has the winding number of the curve when the point
# is farther from the curve than twice the largest chord-to-arc deviation;
# we ask for this factor.
_SAFETY = 4.0


# --------------------------------------------------------------------------
# the incremental loop, vectorised


def _incremental_parts(model, omega, accel_amplitude, rule=PLAIN):
    """Per candidate: (N_a, B_a N_a'/2, B_v, N_v, B_v N_v'/2).

    N and N' come from the describing rule (`avsat.didf`); for the
    bias-aware rule N' is the total derivative along the zero-mean bias.
    """
    b_a = np.asarray(accel_amplitude, dtype=float)
    sat_a, sat_v = model.accel_saturation, model.velocity_saturation
    n_a = rule.gain(sat_a, b_a)
    swing_a = 0.5 * b_a * rule.gain_derivative(sat_a, b_a)
    b_v = b_a * n_a / omega
    n_v = rule.gain(sat_v, b_v)
    swing_v = 0.5 * b_v * rule.gain_derivative(sat_v, b_v)
    return n_a, swing_a, b_v, n_v, swing_v


def _gain_from_parts(model, omega, parts, theta):
    """``Ninc`` from the parts of `_incremental_parts` (see `incremental_gain`)."""
    n_a, swing_a, _, n_v, swing_v = parts
    rotation = np.exp(-2j * np.asarray(theta, dtype=float))
    accel_inc = n_a + swing_a * (1 + rotation)
    # exp(-2j theta_v) = exp(-2j theta) exp(-2j angle N_a,inc); N_a,inc is
    # never 0 (its circle's nearest point to 0 is d(B N_a)/dB > 0).
    unit = np.conj(accel_inc) / np.abs(accel_inc)
    velocity_inc = n_v + swing_v * (1 + rotation * unit**2)
    return accel_inc * velocity_inc * np.exp(-1j * omega * model.actuation_delay)


def incremental_gain(model, omega, accel_amplitude, theta, *, describing="df"):
    """``Ninc = N_a,inc(B_a, theta) N_v,inc(B_v, theta_v) exp(-jwd)``.

    ``theta_v = theta + angle N_a,inc`` (see the module docstring). Arrays
    broadcast; omega [rad/s], accel_amplitude B_a [m/s^2], theta [rad].
    `describing` picks the describing rule, ``'df'`` or ``'bias_aware'``
    (`avsat.didf`).
    """
    omega = np.asarray(omega, dtype=float)
    parts = _incremental_parts(model, omega, accel_amplitude,
                               describing_rule(describing))
    return _gain_from_parts(model, omega, parts, theta)


def open_loop(model, omega, gain):
    """``T_o(jw) = (k1 + k2 jw) H / (jw)``, ``H = Ninc / (jw - (k3 + k2) Ninc)``."""
    s = 1j * np.asarray(omega, dtype=float)
    inner = model.k3 + model.k2
    return (model.k1 + model.k2 * s) * gain / (s * (s - inner * gain))


def _locus(model, omega, parts, theta):
    return open_loop(model, omega, _gain_from_parts(model, omega, parts, theta))


def incremental_locus(model, candidate, theta=None):
    """Open-loop incremental frequency response ``T_o(jw; theta)`` of a candidate.

    The locus of seed Section 5.3 with the corrections of ``shared/NOTES.md``
    section 4 (module docstring of `avsat.stability`). The candidate is
    stable when this closed curve does not encircle -1.

    Parameters
    ----------
    model : CarFollowingModel
    candidate : OscillationCandidate
        Uses its ``omega`` [rad/s] and ``accel_amplitude`` B_a [m/s^2] (B_v
        follows from them), and its ``describing`` rule (``'df'`` or, for
        ``method='didf'`` candidates, ``'bias_aware'``).
    theta : array_like, optional
        Phases of the perturbation at the acceleration saturation's input
        relative to the main signal [rad]. Default: 361 points over one
        period ``[0, pi]`` (the curve closes).

    Returns
    -------
    ndarray of complex
        ``T_o`` at each theta [-].

    Examples
    --------
    >>> from avsat import oscillation_candidates
    >>> from avsat.scenarios import default_model
    >>> model = default_model(accel=True)
    >>> (cand,) = oscillation_candidates(model, 2 * np.pi * 0.3, 20.0)
    >>> locus = incremental_locus(model, cand)
    >>> locus.shape, bool(abs(locus[0] - locus[-1]) < 1e-12)
    ((361,), True)
    >>> winding_number(1 + locus)
    0
    """
    if theta is None:
        theta = np.linspace(0.0, np.pi, 361)
    rule = describing_rule(getattr(candidate, "describing", "df"))
    omega = np.asarray(candidate.omega, dtype=float)
    parts = _incremental_parts(model, omega, candidate.accel_amplitude, rule)
    return _locus(model, omega, parts, np.asarray(theta, dtype=float))


def winding_number(curve, point=0.0):
    """Winding number of a closed sampled curve around `point`.

    The sum of the angles subtended by its chords, ``angle((z[i+1] - p)
    conj(z[i] - p))``, divided by 2 pi. This is exact for the polygon
    through the samples; it is the curve's winding number when the samples
    are fine enough that no chord-to-arc bulge reaches the point (the
    verdicts of `avsat.oscillation_candidates` check and refine this).

    Parameters
    ----------
    curve : array_like of complex
        Samples along the curve; the last chord closes it back to the first.
    point : complex, optional

    Returns
    -------
    int

    Examples
    --------
    >>> t = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    >>> winding_number(np.exp(1j * t)), winding_number(np.exp(-2j * t) + 3)
    (1, 0)
    """
    z = np.asarray(curve, dtype=complex) - point
    turns = np.angle(np.roll(z, -1, axis=-1) * np.conj(z)).sum(axis=-1) / (2 * np.pi)
    out = np.rint(turns).astype(int)
    return int(out) if out.ndim == 0 else out


def _closest_distance(model, omega, parts, theta, distance):
    """Refine ``min |1 + T_o|`` around the closest sample (a minimiser call)."""
    k = np.argmin(distance, axis=1)
    step = theta[1] - theta[0]
    middle = theta[k]

    def objective(t, w, *point_parts):
        return np.abs(1 + _locus(model, w, point_parts, t))

    res = elementwise.find_minimum(
        objective, (middle - step, middle, middle + step),
        args=(omega, *parts))
    sampled = distance[np.arange(distance.shape[0]), k]
    refined = np.where(np.isfinite(res.f_x), res.f_x, sampled)
    return np.minimum(refined, sampled)


def delay_margin(model):
    """Largest actuation delay [s] for which the linear loop is stable.

    The linear loop ``s^2 + exp(-sd)(k1 - k3 s) = 0`` is stable without delay
    (``k1 > 0``, ``-k3 > 0``). Its roots can only cross the imaginary axis
    at ``w_c``, where ``|L(jw)| = |k1 - j w k3| / w^2 = 1``
    (``w_c^2 = (k3^2 + sqrt(k3^4 + 4 k1^2)) / 2``), and they first do when
    the delay uses up the phase margin: ``d* = atan2(-k3 w_c, k1) / w_c``.
    With a single crossing frequency every crossing is to the right, so the
    loop is stable exactly for ``d < d*``.

    Examples
    --------
    >>> from avsat.scenarios import default_model
    >>> round(delay_margin(default_model()), 4)
    0.484
    """
    k1, k3 = model.k1, model.k3
    crossing = math.sqrt((k3**2 + math.sqrt(k3**4 + 4 * k1**2)) / 2)
    return math.atan2(-k3 * crossing, k1) / crossing


def candidate_verdicts(model, omega, accel_amplitude, *,
                       marginal_tolerance=MARGINAL_TOLERANCE, describing="df"):
    """Stability verdicts of many candidates at once.

    Parameters
    ----------
    model : CarFollowingModel
    omega, accel_amplitude : ndarray, shape (m,)
        Frequencies [rad/s] and B_a [m/s^2] of the candidates.
    marginal_tolerance : float
        See `MARGINAL_TOLERANCE`.
    describing : {'df', 'bias_aware'}
        The describing rule of the candidates (`avsat.didf`).

    Returns
    -------
    dict
        ``stable``, ``marginal`` (bool), ``winding_number`` (int, over one
        period of theta) and ``locus_distance`` (``min |1 + T_o|``), arrays
        of shape (m,).
    """
    omega = np.asarray(omega, dtype=float)
    b = np.asarray(accel_amplitude, dtype=float)
    # The gains depend on B_a only, not on theta: computed once.
    parts = _incremental_parts(model, omega, b, describing_rule(describing))
    m = b.size
    winding = np.zeros(m, dtype=int)
    distance = np.full(m, np.inf)
    resolved = np.zeros(m, dtype=bool)
    todo = np.arange(m)
    samples = _THETA_SAMPLES
    for _ in range(_REFINEMENTS + 1):
        if todo.size == 0:
            break
        # vertices at even indices, chord midpoints at odd ones
        theta = np.arange(2 * samples) * (np.pi / (2 * samples))
        sub = tuple(part[todo, None] for part in parts)
        z = 1 + _locus(model, omega[todo, None], sub, theta[None, :])
        vertices, mids = z[:, 0::2], z[:, 1::2]
        bulge = np.abs(mids - 0.5 * (vertices + np.roll(vertices, -1, axis=1)))
        dist = _closest_distance(model, omega[todo],
                                 tuple(part[todo] for part in parts), theta,
                                 np.abs(z))
        ok = dist > _SAFETY * bulge.max(axis=1)
        winding[todo] = winding_number(vertices)
        distance[todo] = dist
        resolved[todo[ok]] = True
        todo = todo[~ok]
        samples *= _REFINE_FACTOR
    marginal = (distance < marginal_tolerance) | ~resolved
    stable = winding == 0
    # In the linear regime of both saturations the incremental loop is the
    # linear loop, whose stability the delay margin decides exactly; the
    # one-frequency locus (a single point) cannot show a delay instability.
    _, swing_a, _, _, swing_v = parts
    linear = (swing_a == 0) & (swing_v == 0)
    stable = np.where(linear, model.actuation_delay < delay_margin(model), stable)
    return dict(stable=stable, marginal=marginal, winding_number=winding,
                locus_distance=distance)


# --------------------------------------------------------------------------
# limit cycles of the unforced loop


@dataclass(frozen=True)
class LimitCycle:
    """A self-sustained oscillation of the unforced loop (first harmonic).

    Attributes
    ----------
    omega : float
        Frequency [rad/s].
    accel_amplitude : float
        B_a, amplitude of ``a_cmd`` [m/s^2].
    velocity_amplitude : float
        B_v = B_a N_a / w [m/s].
    position_amplitude : float
        Amplitude of the follower's position p, ``B_a N / w^2`` [m].
    describing_function : float
        N = N_a N_v at the cycle; equals ``1 / c(w)``.
    stable : bool
        Loeb's criterion: a slightly larger amplitude moves the quasi-linear
        root into the left half-plane (``d sigma / dB_a < 0``).
    growth_rate : float
        ``d sigma / dB_a`` [1/s per m/s^2].

    Examples
    --------
    Found by `limit_cycles`; with 1.2 s of actuation delay the default
    truck oscillates on its own, and the cycle closes the balance
    ``N c(w) = 1``:

    >>> from avsat.scenarios import default_model
    >>> model = default_model(accel=True, actuation_delay=1.2)
    >>> (cycle,) = limit_cycles(model)
    >>> cycle.stable, round(cycle.omega, 4), round(cycle.accel_amplitude, 3)
    (True, 1.0537, 18.784)
    >>> w, d = cycle.omega, model.actuation_delay
    >>> c = np.exp(-1j * w * d) * (model.k1 / w**2 - 1j * model.k3 / w)
    >>> bool(abs(cycle.describing_function * c - 1) < 1e-9)
    True
    >>> N = model.accel_saturation.describing_function(cycle.accel_amplitude)
    >>> bool(np.isclose(N, cycle.describing_function, rtol=1e-12, atol=0))
    True
    """

    omega: float
    accel_amplitude: float
    velocity_amplitude: float
    position_amplitude: float
    describing_function: float
    stable: bool
    growth_rate: float


def _imag_c_numerator(w, k1, k3, d):
    """``-w^2 Im c(w) = k1 sin(wd) + k3 w cos(wd)``."""
    return k1 * math.sin(w * d) + k3 * w * math.cos(w * d)


def _gain_derivative(model, omega, accel_amplitude):
    """dN/dB_a of the composite N = N_a(B_a) N_v(B_a N_a / w) at fixed w."""
    sat_a, sat_v = model.accel_saturation, model.velocity_saturation
    n_a = sat_a.describing_function(accel_amplitude)
    dn_a = sat_a.describing_function_derivative(accel_amplitude)
    b_v = accel_amplitude * n_a / omega
    n_v = sat_v.describing_function(b_v)
    dn_v = sat_v.describing_function_derivative(b_v)
    return dn_a * n_v + n_a * dn_v * (n_a + accel_amplitude * dn_a) / omega


def limit_cycles(model, *, omega_max=None):
    """Self-sustained oscillations of the loop without a leader (p_lead = 0).

    First-harmonic balance over frequency and amplitude (seed Section 4.1):
    ``1 = N(B_a) c(w)``, ``c = exp(-jwd)(k1/w^2 - j k3/w)``, N real in
    ``(0, 1]``. So c must be real and ``>= 1``: the frequencies solve
    ``k1 sin(wd) + k3 w cos(wd) = 0`` with ``Re c >= 1``, and then
    ``N(B_a) = 1 / c`` gives the amplitude. All frequencies lie below
    ``w_max``, where ``|c(w_max)| = 1``
    (``w_max^2 = (k3^2 + sqrt(k3^4 + 4 k1^2)) / 2``).

    Without delay ``Im c = -k3 / w > 0``: no limit cycle (Proposition 1).
    An empty list does not prove the loop stable: beyond `delay_margin` the
    linear loop is unstable, and for ``d >= -k3 / k1`` the quasi-linear
    characteristic equation has negative damping for every N (expand it for
    small s: ``s^2 + N (k1 - (k3 + k1 d) s) = 0``), so the first-harmonic
    balance has no solution and oscillations grow without bound; as d
    approaches ``-k3 / k1`` from below the cycle's frequency goes to 0 and
    its amplitude to infinity.

    The incremental-DF locus of a limit cycle always passes through -1 (at
    ``theta = pi/2`` the perturbation is a time shift of the cycle, which
    neither grows nor decays), so its winding number cannot judge it;
    stability is judged by Loeb's criterion on the quasi-linear
    characteristic equation ``s^2 + N(B_a) exp(-sd)(k1 - k3 s) = 0``.

    Parameters
    ----------
    model : CarFollowingModel
    omega_max : float, optional
        Upper end of the frequency search [rad/s]; default `w_max`.

    Returns
    -------
    list of LimitCycle
        Sorted by frequency. A frequency where ``c = 1`` exactly (the linear
        loop itself is marginally stable there, and any amplitude within the
        linear range balances) is reported with ``accel_amplitude = nan``.

    Examples
    --------
    >>> from avsat.scenarios import default_model
    >>> limit_cycles(default_model(accel=True))
    []
    >>> (cycle,) = limit_cycles(default_model(accel=True, actuation_delay=1.2))
    >>> round(cycle.omega, 4), cycle.stable
    (1.0537, True)
    """
    k1, k3, d = model.k1, model.k3, model.actuation_delay
    w_top = math.sqrt((k3**2 + math.sqrt(k3**4 + 4 * k1**2)) / 2)
    w_top = w_top if omega_max is None else float(omega_max)
    if not (math.isfinite(w_top) and w_top > 0):
        raise ValueError(f"omega_max must be finite and > 0 [rad/s], got {omega_max!r}")
    if d == 0:
        return []
    # the numerator oscillates with period 2 pi / d in w; sample it finely
    n = int(max(2000, 64 * w_top * d / math.pi))
    grid = np.linspace(w_top / n, w_top, n)
    values = k1 * np.sin(grid * d) + k3 * grid * np.cos(grid * d)
    cycles = []
    for i in np.flatnonzero(values[:-1] * values[1:] < 0):
        w = brentq(_imag_c_numerator, grid[i], grid[i + 1], args=(k1, k3, d),
                   xtol=1e-15, rtol=4 * np.finfo(float).eps)
        c = np.exp(-1j * w * d) * (k1 / w**2 - 1j * k3 / w)
        if c.real < 1:
            continue
        cycle = _limit_cycle_at(model, w, 1 / c.real)
        if cycle is not None:
            cycles.append(cycle)
    return cycles


def _limit_cycle_at(model, omega, target):
    """The amplitude with N(B_a) = target at `omega`, and its stability."""
    sat_a, sat_v = model.accel_saturation, model.velocity_saturation

    def gain(b):
        n_a = sat_a.describing_function(b)
        return n_a * sat_v.describing_function(b * n_a / omega)

    # N = 1 up to the first limit, then decreases to its large-amplitude limit
    start = min(sat_a.linear_amplitude, omega * sat_v.linear_amplitude)
    if target >= 1.0:
        return LimitCycle(omega, math.nan, math.nan, math.nan, 1.0, False, math.nan)
    if not math.isfinite(start):
        return None
    hi = 2 * start
    while gain(hi) > target:
        hi *= 2
        if hi > 1e12 * start:
            return None  # target below the large-amplitude limit of N
    b = brentq(lambda x: gain(x) - target, start, hi, xtol=1e-14 * start,
               rtol=4 * np.finfo(float).eps)
    n_a = sat_a.describing_function(b)
    # Loeb: F(s, B) = s^2 + N(B) e^{-sd} (k1 - k3 s) = 0 at s = jw;
    # ds/dB = -F_B / F_s and the cycle is stable when Re ds/dB < 0.
    s, d, k1, k3 = 1j * omega, model.actuation_delay, model.k1, model.k3
    delayed = np.exp(-s * d)
    f_b = _gain_derivative(model, omega, b) * delayed * (k1 - k3 * s)
    f_s = 2 * s + target * delayed * (-d * (k1 - k3 * s) - k3)
    rate = float(np.real(-f_b / f_s))
    return LimitCycle(omega=float(omega), accel_amplitude=float(b),
                      velocity_amplitude=float(b * n_a / omega),
                      position_amplitude=float(b * target / omega**2),
                      describing_function=float(target), stable=rate < 0,
                      growth_rate=rate)


# --------------------------------------------------------------------------
# plot


def locus_plot(model, candidate, *, ax=None, theta=None, title=None):
    """Plot the incremental locus of a candidate with the point -1 marked.

    Parameters
    ----------
    model : CarFollowingModel
    candidate : OscillationCandidate
    ax : matplotlib Axes, optional
    theta : array_like, optional
        Passed to `incremental_locus`.
    title : str, optional
        Default: the candidate's B_a and verdict.

    Returns
    -------
    control.ControlPlot
        ``lines`` shaped (1, 1) (the locus and the marker of -1).

    Examples
    --------
    >>> from avsat import oscillation_candidates
    >>> from avsat.scenarios import default_model
    >>> model = default_model(accel=True)
    >>> (cand,) = oscillation_candidates(model, 2 * np.pi * 0.3, 20.0)
    >>> locus_plot(model, cand).axes.shape
    (1, 1)
    """
    import matplotlib.pyplot as plt
    from control import ControlPlot

    locus = incremental_locus(model, candidate, theta)
    if ax is None:
        fig, ax = plt.subplots(figsize=(5.0, 4.6))
    fig = ax.figure
    verdict = "stable" if candidate.stable else "unstable"
    if candidate.marginal:
        verdict += ", marginal"
    lines = np.empty((1, 1), dtype=object)
    lines[0, 0] = ax.plot(locus.real, locus.imag, color="tab:blue",
                          label=f"T_o(jw; theta), B_a={candidate.accel_amplitude:.3g}")
    lines[0, 0] += ax.plot([-1.0], [0.0], marker="+", markersize=12, color="tab:red",
                           linestyle="none", label="-1")
    ax.axhline(0, color="0.7", linewidth=0.6, zorder=0)
    ax.axvline(0, color="0.7", linewidth=0.6, zorder=0)
    ax.set_xlabel("Re T_o")
    ax.set_ylabel("Im T_o")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    legend = ax.legend(fontsize="small")
    ax.set_title(title or f"{candidate.omega / (2 * np.pi):.3g} Hz, "
                 f"R={candidate.amplitude:.3g} m: {verdict}")
    return ControlPlot(lines, np.array([[ax]]), fig, legend=legend)

