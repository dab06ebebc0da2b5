"""Describing-function rules of the harmonic balance: plain and bias-aware.

The harmonic balance (`avsat.balance`) and the incremental-DF stability test
(`avsat.stability`) see each saturation only through a *rule*: its gain
N(A), the total derivative dN/dA, the DC bias of its input, bounds of N for
the proof of the root range, and the amplitudes at which N changes regime.
Two rules exist, picked by ``describing=``:

``'df'``
    The seed's describing function `Saturation.describing_function`: the
    input is ``A sin(wt)`` with zero mean (``method='idf'``).
``'bias_aware'``
    The input is ``b + A sin(wt)`` with the bias b that makes the saturated
    output's mean zero (`zero_mean_bias`), and N is the first-harmonic gain
    of the dual-input DF there (`Saturation.dual_input_describing_function`;
    ``method='didf'``). For symmetric limits this rule *is* the plain rule,
    so both methods agree bit for bit.

Why the biases are the zero-mean ones
-------------------------------------
In a periodic steady state both integrators return to their start after a
period, so their inputs have zero mean::

    mean a = mean sat_a(a_cmd) = 0        (dv~/dt = a)
    mean v = mean sat_v(v~)    = 0        (dp/dt = v)

The integration constants are free: v~ and p may carry any mean. So the
input of the acceleration saturation is ``a_cmd = b_a + B_a sin(...) + ...``
with ``b_a`` fixed by ``mean sat_a = 0``, and the input of the speed
saturation is ``v~ = b_v + B_v sin(...) + ...`` with ``b_v`` fixed by
``mean sat_v = 0``. Neglecting the higher harmonics (the DF hypothesis),
``b_a = zero_mean_bias(sat_a, B_a)`` and ``b_v = zero_mean_bias(sat_v,
B_v)`` (on any loop whose integrators force every saturation output's mean
to zero, `avsat.phasors` solves the DC balance for the state means in the
same way). Where they do not (a jerk limit behind the acceleration
saturation: ``mean sat_a = tau_a mean j_cmd``), the biases solve the coupled
DC system ``N0(b, B) = T b`` of `avsat.dcbalance`, of which this rule is the
case ``T = 0``. The controller's mean, ``mean a_cmd = -k1 mean p + k3 mean v
(+ 0 from the leader)``, with ``mean v = 0`` gives the spacing offset
``mean p = -b_a / k1`` (the delay does not change means). The first
harmonics pass each saturation with the gain at its bias, so the
first-harmonic balance is the one of `avsat.balance` with
``N_a(B_a) -> N_a^b(B_a)``, ``B_v = B_a N_a^b(B_a) / w``,
``N_v(B_v) -> N_v^b(B_v)``: the same amplitude equation, the same solver.

Checked on exact periodic orbits (`avsat.periodic_orbits`,
``tests/test_didf.py``): the means of a and v vanish to 1e-7, ``mean a_cmd
= -k1 mean p`` to 1e-7, the measured means of a_cmd and v~ are within 7 % of
the zero-mean biases at the orbit's first-harmonic amplitudes (of the
amplitude where that bias is 0; the rest is the waveform's higher
harmonics), and the measured first-harmonic gains of the saturations match
the bias-aware gains (0.0772 vs 0.0784 for the speed saturation v~ in
[-18, 2] m/s, where the plain DF says 0.258; 0.0688 vs 0.0689 for a truck
with a in [-4, 1] m/s^2, plain DF 0.117).

Stability of bias-aware candidates
----------------------------------
The incremental DF keeps its form ``N_inc = N + (B/2) N'(B) (1 +
exp(-2j theta))``, with N' the *total* derivative of the bias-aware gain
along the zero-mean bias, ``dN/dB = dN/dB|_b + dN/db|_B db/dB`` (see
`BIAS_AWARE.gain_derivative`). Derivation: a perturbation at the forcing
frequency shifts the amplitude by ``eps cos(theta)`` and the phase by
``eps sin(theta) / B``; the output's first harmonic then moves by
``d(B N)/dB eps cos(theta)`` in phase and ``N eps sin(theta)`` in
quadrature. The amplitude shift also changes the output's mean, which the
integrators turn into a drift of the input's bias until the mean is zero
again (the DC loop ``s^2 - k3 N0 s + k1 N0``, N0 the fraction of time
unsaturated, is stable). So in the perturbed steady state that the
one-frequency test looks at, the bias has followed the amplitude: the
derivative is the total one. Holding the bias instead would describe a state
whose output mean is not zero, i.e. not a periodic state. On five
jump-resonance cases with asymmetric limits (``tests/test_didf.py``) the
verdicts are stable, unstable, stable, as the Floquet multipliers of the
exact orbits say; with the bias held fixed (the partial derivative) one of
them (kd = 1, kv = 0.4, tau = 0.4, a in [-4, 1] m/s^2, 0.04 Hz, R = 16.7 m)
comes out stable, stable, unstable.

Accuracy, and what it cannot see
--------------------------------
Against exact orbits (README section "Bias-aware describing function", and
``tests/test_didf.py``): with the speed limits [0, 20] m/s at v_e = 18 m/s,
a in [-4, 1] m/s^2, or both, over 0.1-0.5 Hz and R = 2-40 m, the error
``|F - F_exact|`` of the bias-aware balance is smaller than that of the
seed's DF at 349 of 351 points, its median 11 to 13 times smaller. The seed's
DF overstates ``|F|`` by a median 70 % (a) to 230 % (v): it centres the
sinusoid between limits that are not centred. The bias-aware ``|F|`` is off
by a median 0.4 % or less. Its phase is not better: a real DF cannot show the
phase lead that the saturation's distorted input gives its fundamental, and
the bias-aware phase lags the exact one by a median 3 to 9 degrees (seed's
DF: 1 to 8). At low frequency (0.05 Hz) near the onset of saturation, the
commanded acceleration is far from a biased sinusoid, its bias is
overestimated (26 vs 6 m/s^2 at R = 20 m), and the seed's DF is closer.
Neither verdict sees period doubling: with asymmetric limits the harmonic
orbit can lose stability through a multiplier at -1 (e.g. a in [-4, 1]
m/s^2 with the default gains at 0.1 Hz, R = 20 m, where a stable orbit of
two periods takes over; or with the truck's gains kd = 1, kv = 0.4,
tau = 0.4 at 0.1-0.2 Hz for R of a few metres), which a test at the forcing
frequency cannot detect.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import brentq

from .nonlinear import (
    Saturation,
    _arcsin_difference,
    _clipped_mean,
    _clipped_ratios,
    _cosines_and_span,
    _kernel_difference,
    _mean_and_fraction,
)

if TYPE_CHECKING:
    import numpy.typing as npt

__all__ = ["BIAS_AWARE", "DESCRIBING", "PLAIN", "describing_rule",
           "dual_input_partials", "zero_mean_bias"]

#: Values of the ``describing=`` option.
DESCRIBING = ("df", "bias_aware")

# The zero-mean bias: table points per decade of amplitude, and decades
# above the linear amplitude covered by the table (beyond it b/A is held at
# its last value as the first guess), Newton polishing steps, and the
# tolerance on the output mean below which a polished bias is accepted,
# relative to the size of the finite limits plus |b| times the mean's slope
# in b (what one ulp of b moves the mean by); the rest go to the bracketing
# solver. The mean (`avsat.nonlinear._clipped_mean`) is exact to rounding at
# any amplitude, so the tolerance need not grow with A.
_TABLE_PER_DECADE = 400
_TABLE_DECADES = 12
_NEWTON_STEPS = 3
_MEAN_TOLERANCE = 1e-13


def _ratios(lower, upper, bias, A):
    """(upper - bias)/A and (bias - lower)/A, clipped to [-1, 1] (A > 0)."""
    with np.errstate(over="ignore", invalid="ignore"):
        upper_ratio = np.clip((upper - bias) / A, -1.0, 1.0)
        lower_ratio = np.clip((bias - lower) / A, -1.0, 1.0)
    return upper_ratio, lower_ratio


def _linear_fraction(lower, upper, bias, A):
    """Fraction of the period inside the limits: d(mean)/d(bias) (A > 0).

    ``(asin x_u + asin x_l) / pi``, taken as a difference of arcsines that
    does not cancel when the bias is large (`avsat.nonlinear`).
    """
    return _arcsin_difference(lower, upper, *_clipped_ratios(lower, upper, bias, A),
                              A) / np.pi


@functools.lru_cache(maxsize=64)
def _bias_table(lower, upper):
    """(log A, b/A) on a logarithmic grid above the linear amplitude."""
    sat = Saturation(lower, upper)
    n = _TABLE_PER_DECADE * _TABLE_DECADES + 1
    amplitude = sat.linear_amplitude * np.logspace(0, _TABLE_DECADES, n)
    # scipy's Chandrupatla step takes sqrt of a negative number in its
    # interpolation test for nearly symmetric limits and discards the NaN.
    with np.errstate(invalid="ignore"):
        bias = np.asarray(sat.zero_mean_bias(amplitude))
    return np.log(amplitude), bias / amplitude


def zero_mean_bias(sat: Saturation, A: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Input bias b for which ``sat(b + A sin(wt))`` has zero mean, vectorised.

    The same value as `Saturation.zero_mean_bias` (to rounding), at a cost
    fit for grids: a first guess interpolated from a per-saturation table of
    ``b/A`` (built once with `Saturation.zero_mean_bias`), polished by
    Newton steps on the closed-form mean, whose derivative in b is the
    fraction of the period spent inside the limits. Points that do not meet
    the tolerance after polishing go to `Saturation.zero_mean_bias`. Zero
    (exactly) for symmetric limits and for ``A <= sat.linear_amplitude``.

    Parameters
    ----------
    sat : Saturation
    A : float or array_like
        Amplitude of the sinusoid at the input, ``A >= 0`` (not validated:
        the balance solver passes valid amplitudes).

    Returns
    -------
    ndarray
        Same shape as `A`, in the units of the signal.

    Examples
    --------
    >>> import numpy as np
    >>> from avsat import Saturation
    >>> from avsat.didf import zero_mean_bias
    >>> sat = Saturation(-4, 1)
    >>> b = zero_mean_bias(sat, np.array([0.5, 3.0]))
    >>> bool(abs(b[1] - sat.zero_mean_bias(3.0)) < 1e-12), float(b[0])
    (True, 0.0)
    """
    A = np.asarray(A, dtype=float)
    bias = np.zeros_like(A)
    if sat.is_symmetric:
        return bias
    todo = A > sat.linear_amplitude
    if not todo.any():
        return bias
    amp = A[todo]
    log_amplitude, table = _bias_table(sat.lower, sat.upper)
    b = amp * np.interp(np.log(amp), log_amplitude, table)
    lower, upper = sat.lower, sat.upper
    for _ in range(_NEWTON_STEPS):
        mean, slope = _mean_and_fraction(lower, upper, b, amp)
        with np.errstate(divide="ignore", invalid="ignore"):
            b = np.where(slope > 0, b - mean / slope, b)
    mean, slope = _mean_and_fraction(lower, upper, b, amp)
    scale = sum(abs(x) for x in (lower, upper) if math.isfinite(x))
    bad = ~(np.abs(mean) <= _MEAN_TOLERANCE * (scale + slope * np.abs(b)))
    if bad.any():
        b[bad] = sat.zero_mean_bias(amp[bad])
    bias[todo] = b
    return bias


def _gain_at(sat, bias, A):
    """First-harmonic gain of the dual-input DF at (bias, A), A > 0."""
    lower, upper = sat.lower, sat.upper
    return _kernel_difference(lower, upper, *_clipped_ratios(lower, upper, bias, A),
                              A) / 2


def dual_input_partials(
    sat: Saturation, bias: npt.ArrayLike, A: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], ...]:
    """Dual-input DF at (bias, A) and its partial derivatives, vectorised.

    For the input ``bias + A sin(wt)`` (any bias, ``A >= 0``; A = 0 is
    taken as the limit A -> 0+) with ``x = (upper - bias)/A``,
    ``y = (lower - bias)/A`` clipped to [-1, 1], ``c(s) = sqrt(1 - s^2)``
    and the DF kernel ``f(s) = (2/pi)(asin s + s c(s))``::

        N0 = mean of the output            dN0/db = (asin x - asin y) / pi
                                           dN0/dA = (c(y) - c(x)) / pi
        N1 = (f(x) - f(y)) / 2             dN1/db = (2/pi) (c(y) - c(x)) / A
                                           dN1/dA = -(x c(x) - y c(y)) (2/pi) / A

    (each difference in the cancellation-free forms of `avsat.nonlinear`).
    At the zero-mean bias these are the pieces of
    `BIAS_AWARE.gain_derivative`; `avsat.dcbalance` uses them off it.

    Returns
    -------
    N0, N1, dN0_db, dN0_dA, dN1_db, dN1_dA : ndarray
        Broadcast shape of `bias` and `A`.

    Examples
    --------
    >>> from avsat import Saturation
    >>> from avsat.didf import dual_input_partials
    >>> sat = Saturation(-4, 1)
    >>> N0, N1, *_ = dual_input_partials(sat, 0.5, 2.0)
    >>> dc, gain = sat.dual_input_describing_function(0.5, 2.0)
    >>> bool(abs(N0 - dc) < 1e-15), bool(abs(N1 - gain) < 1e-15)
    (True, True)
    """
    bias, A = np.broadcast_arrays(np.asarray(bias, dtype=float),
                                  np.asarray(A, dtype=float))
    lower, upper = sat.lower, sat.upper
    # the limit A -> 0+: the ratios saturate at +-1 (or sit at 0 on a limit)
    amp = np.where(A > 0, A, np.finfo(float).tiny)
    mean, fraction = _mean_and_fraction(lower, upper, bias, amp)
    x, y = _clipped_ratios(lower, upper, bias, amp)
    cx, cy, span = _cosines_and_span(lower, upper, x, y, amp)
    total = cx + cy
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        # A (c(y) - c(x)) = span (x + y) / (cx + cy), without cancellation
        swing = span * (x + y) / (total + (total == 0))
        gain = _kernel_difference(lower, upper, x, y, amp) / 2
        mean_amplitude = np.where(A > 0, swing / amp, 0.0) / np.pi
        gain_bias = np.where(A > 0, (2 / np.pi) * swing / amp**2, 0.0)
        gain_amplitude = np.where(A > 0, -(2 / np.pi) * (x * cx - y * cy) / amp, 0.0)
    return mean, gain, fraction, mean_amplitude, gain_bias, gain_amplitude


class _PlainRule:
    """The seed's describing function (zero-mean input, no bias)."""

    name: str = "df"

    def gain(
        self, sat: Saturation, A: npt.ArrayLike
    ) -> float | npt.NDArray[np.float64]:
        """N(A) [-] (`Saturation.describing_function`)."""
        return sat.describing_function(A)

    def gain_and_bias(
        self, sat: Saturation, A: npt.ArrayLike
    ) -> tuple[float | npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(N(A), 0)."""
        gain = sat.describing_function(A)
        return gain, np.zeros_like(np.asarray(gain, dtype=float))

    def gain_derivative(
        self, sat: Saturation, A: npt.ArrayLike
    ) -> float | npt.NDArray[np.float64]:
        """dN/dA [1/unit of A] (`Saturation.describing_function_derivative`)."""
        return sat.describing_function_derivative(A)

    def bounds(self, sat: Saturation) -> tuple[float, float]:
        """(N_inf, Y): the large-amplitude limit of N and sup of A (N - N_inf).

        Each finite limit L adds at most ``2 |L| / pi`` to the clipped
        part's first harmonic.
        """
        finite = [abs(x) for x in (sat.lower, sat.upper) if math.isfinite(x)]
        return (2 - len(finite)) / 2, 2 * sum(finite) / np.pi

    def breakpoints(self, sat: Saturation) -> list[float]:
        """Amplitudes at which a limit starts to be reached (regime changes)."""
        return [abs(x) for x in (sat.lower, sat.upper) if math.isfinite(x)]

    def regime(
        self, sat: Saturation, A: npt.ArrayLike, bias: npt.ArrayLike
    ) -> str | npt.NDArray[np.str_]:
        """'linear', 'lower', 'upper' or 'both' (`Saturation.regime`)."""
        return sat.regime(A)


class _BiasAwareRule(_PlainRule):
    """Bias-aware DF: the input carries the bias that zeroes the output mean.

    Symmetric saturations delegate to the plain rule (their zero-mean bias is
    0, so the two coincide).
    """

    name: str = "bias_aware"

    def gain_and_bias(
        self, sat: Saturation, A: npt.ArrayLike
    ) -> tuple[float | npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(N^b(A), b(A)): gain at the zero-mean bias, and that bias."""
        if sat.is_symmetric:
            return super().gain_and_bias(sat, A)
        A = np.asarray(A, dtype=float)
        bias = zero_mean_bias(sat, A)
        gain = np.ones_like(A)
        clipped = A > sat.linear_amplitude
        gain[clipped] = _gain_at(sat, bias[clipped], A[clipped])
        return gain, bias

    def gain(
        self, sat: Saturation, A: npt.ArrayLike
    ) -> float | npt.NDArray[np.float64]:
        """N^b(A) [-]."""
        return self.gain_and_bias(sat, A)[0]

    def gain_derivative(
        self, sat: Saturation, A: npt.ArrayLike
    ) -> float | npt.NDArray[np.float64]:
        """Total derivative dN^b/dA along the zero-mean bias [1/unit of A].

        ``dN/dA|_b + dN/db|_A db/dA`` with ``db/dA = -(dm/dA) / (dm/db)``,
        m the output mean, ``dm/db`` the fraction of the period inside the
        limits. In closed form, with ``x_u = (upper - b)/A``,
        ``x_l = (b - lower)/A`` (clipped to [-1, 1]) and
        ``f'(x) = (4/pi) sqrt(1 - x^2)``::

            dN/dA|_b = -(x_u f'(x_u) + x_l f'(x_l)) / (2A)
            dN/db|_A = (f'(x_l) - f'(x_u)) / (2A)
            dm/dA    = (sqrt(1 - x_l^2) - sqrt(1 - x_u^2)) / pi
            dm/db    = (asin x_u + asin x_l) / pi
        """
        if sat.is_symmetric:
            return super().gain_derivative(sat, A)
        A = np.asarray(A, dtype=float)
        out = np.zeros_like(A)
        clipped = A > sat.linear_amplitude
        if clipped.any():
            amp = A[clipped]
            bias = zero_mean_bias(sat, amp)
            lower, upper = sat.lower, sat.upper
            x_u, x_l = _ratios(lower, upper, bias, amp)
            root_u, root_l = np.sqrt(1 - x_u**2), np.sqrt(1 - x_l**2)
            slope_u, slope_l = (4 / np.pi) * root_u, (4 / np.pi) * root_l
            partial_amplitude = -(x_u * slope_u + x_l * slope_l) / (2 * amp)
            # root_l - root_u = (x_u + x_l)(x_u - x_l) / (root_l + root_u) and
            # x_u + x_l = (upper - lower) / A where neither is clipped: the
            # differences of nearly equal roots and arcsines, without
            # cancellation (`avsat.nonlinear`).
            x, y = _clipped_ratios(lower, upper, bias, amp)
            span = _cosines_and_span(lower, upper, x, y, amp)[2]
            total = root_l + root_u
            roots = (span / amp) * (x_u - x_l) / (total + (total == 0))
            partial_bias = (4 / np.pi) * roots / (2 * amp)
            mean_amplitude = roots / np.pi
            mean_bias = _linear_fraction(lower, upper, bias, amp)
            # mean_bias = 0 (the input never inside the limits) only where
            # rounding puts the zero-mean bias on the edge: hold the bias.
            with np.errstate(divide="ignore", invalid="ignore"):
                drift = np.where(mean_bias > 0, partial_bias * mean_amplitude
                                 / np.where(mean_bias > 0, mean_bias, 1.0), 0.0)
            out[clipped] = partial_amplitude - drift
        return out

    def bounds(self, sat: Saturation) -> tuple[float, float]:
        """(N_inf, Y) for the bias-aware gain.

        N^b lies in (0, 1] and tends to 0 when any limit is finite. Its
        first harmonic ``A N^b`` is that of a zero-mean output y: with a
        finite limit L, ``|Y1| = |mean((y - L) 2 exp(-jt))| <= 2 mean|y - L|
        = 2 |L|`` (y - L has one sign and mean -L); with both finite also
        ``<= 2 (upper - lower) / pi`` (y is bounded by them).
        """
        if sat.is_symmetric:
            return super().bounds(sat)
        finite = [abs(x) for x in (sat.lower, sat.upper) if math.isfinite(x)]
        if not finite:
            return 1.0, 0.0
        bound = 2 * min(finite)
        if len(finite) == 2:
            bound = min(bound, 2 * sum(finite) / np.pi)
        return 0.0, bound

    def breakpoints(self, sat: Saturation) -> list[float]:
        """Where the biased sinusoid starts to reach the near, then the far limit."""
        if sat.is_symmetric:
            return super().breakpoints(sat)
        return list(_bias_aware_breakpoints(sat.lower, sat.upper))

    def regime(
        self, sat: Saturation, A: npt.ArrayLike, bias: npt.ArrayLike
    ) -> str | npt.NDArray[np.str_]:
        """Which limits ``bias + A sin(wt)`` reaches (strictly)."""
        if sat.is_symmetric:
            return super().regime(sat, A, bias)
        A, bias = np.broadcast_arrays(np.asarray(A, float), np.asarray(bias, float))
        index = ((bias - A < sat.lower).astype(int)
                 + 2 * (bias + A > sat.upper).astype(int))
        names = np.asarray(("linear", "lower", "upper", "both"))[index]
        return str(names) if names.ndim == 0 else names


@functools.lru_cache(maxsize=64)
def _bias_aware_breakpoints(lower, upper):
    """(A_1,) or (A_1, A_2): the amplitudes where the biased input first reaches
    the nearer limit (A_1 = the linear amplitude) and then the other one."""
    sat = Saturation(lower, upper)
    first = sat.linear_amplitude
    if not (math.isfinite(lower) and math.isfinite(upper)):
        return (first,) if math.isfinite(first) else ()
    # The nearer limit clips first and the bias moves the sinusoid towards
    # it; the far limit is reached when the far extreme of b + A sin sits on
    # it, i.e. at the root of the mean with b = far_limit -+ A.
    if upper <= -lower:
        def mean_at_touch(a):
            return _clipped_mean(lower, upper, lower + a, a)
    else:
        def mean_at_touch(a):
            return -_clipped_mean(lower, upper, upper - a, a)
    high = 2 * first
    while mean_at_touch(high) <= 0:
        high *= 2
    second = brentq(mean_at_touch, first, high, xtol=1e-14 * first,
                    rtol=4 * np.finfo(float).eps)
    return first, second


#: The seed's describing function (``describing='df'``).
PLAIN = _PlainRule()
#: The bias-aware describing function (``describing='bias_aware'``).
BIAS_AWARE = _BiasAwareRule()

_RULES = {rule.name: rule for rule in (PLAIN, BIAS_AWARE)}


def describing_rule(describing: str | _PlainRule) -> _PlainRule:
    """The rule object for ``describing='df'|'bias_aware'`` (or a rule itself).

    Raises
    ------
    ValueError
        For any other value; the message lists the valid ones.

    Examples
    --------
    >>> from avsat.didf import describing_rule
    >>> describing_rule('bias_aware').name
    'bias_aware'
    """
    if isinstance(describing, _PlainRule):
        return describing
    try:
        return _RULES[describing]
    except (KeyError, TypeError):
        raise ValueError(f"describing must be one of "
                         f"{', '.join(map(repr, DESCRIBING))}; got {describing!r}"
                         ) from None
