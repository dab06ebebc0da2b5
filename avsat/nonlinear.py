"""Saturation nonlinearity with its describing functions.

One closed form serves all four regimes of the seed's Section 3.2 (no limit
reached, lower only, upper only, both). With

    f(x) = (2/pi) (asin x + x sqrt(1 - x^2))   for x < 1,   f(x) = 1 for x >= 1,

the describing function of a saturation with limits ``lower < 0 < upper`` for
the input ``A sin(wt)`` is

    N(A) = ( f(upper/A) + f(-lower/A) ) / 2.

Each half is the contribution of one limit: the output above zero only sees
``upper`` and the output below zero only sees ``lower``. This is the seed's
eqs. (control DF1)-(control DF4) rewritten; the seed, like this class, drops
the DC term that an asymmetric saturation produces (see
`Saturation.dual_input_describing_function` for the bias-aware version).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from control import DescribingFunctionNonlinearity
from scipy.optimize import elementwise

if TYPE_CHECKING:
    import numpy.typing as npt

__all__ = ["BiasAwareDF", "DualInputDF", "Saturation"]


class DualInputDF(NamedTuple):
    """Result of `Saturation.dual_input_describing_function`.

    Attributes
    ----------
    dc_output : float or ndarray
        Mean of the output over one period (the DC term), in the units of
        the signal. Given as the value itself, not as a gain ``dc/bias``,
        because an asymmetric saturation has a DC output at zero bias.
    gain : float or ndarray
        First-harmonic gain N1: amplitude of the output's fundamental over A.
    """

    dc_output: float | npt.NDArray[np.float64]
    gain: float | npt.NDArray[np.float64]


class BiasAwareDF(NamedTuple):
    """Result of `Saturation.bias_aware_describing_function`.

    Attributes
    ----------
    gain : float or ndarray
        First-harmonic gain N1 at the zero-mean bias.
    bias : float or ndarray
        Input bias that makes the output's mean zero.
    """

    gain: float | npt.NDArray[np.float64]
    bias: float | npt.NDArray[np.float64]

_REGIMES = ("linear", "lower", "upper", "both")


def _half_gain(x):
    """f(x) above, extended as an odd function: f = sign(x) for |x| >= 1.

    Clipping to [-1, 1] is exact: the formula gives +-1 at +-1. x may be inf.
    """
    # the two ufuncs: np.clip's Python wrapper costs more than the clipping
    inside = np.minimum(np.maximum(np.asarray(x, dtype=float), -1.0), 1.0)
    return (2 / np.pi) * (np.arcsin(inside) + inside * np.sqrt(1 - inside**2))


def _clipped_ratios(lower, upper, bias, A):
    """``x = (upper - bias)/A`` and ``y = (lower - bias)/A``, clipped to [-1, 1].

    The limits seen by ``bias + A sin t`` (A > 0; a limit may be infinite).
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return (np.clip((upper - bias) / A, -1.0, 1.0),
                np.clip((lower - bias) / A, -1.0, 1.0))


def _cosines_and_span(lower, upper, x, y, A):
    """``cx = sqrt(1 - x^2)``, ``cy = sqrt(1 - y^2)`` and ``span = A (x - y)``.

    The span is taken as ``upper - lower`` where neither ratio is clipped:
    that difference is exact, where ``x - y`` loses every digit once
    ``|bias|`` or A dwarfs the limits (a bias of 1e16 next to limits of
    order 1).
    """
    cx, cy = np.sqrt((1 - x) * (1 + x)), np.sqrt((1 - y) * (1 + y))
    with np.errstate(over="ignore", invalid="ignore"):
        span = np.where(cx * cy > 0, upper - lower, A * (x - y))
    return cx, cy, span


def _same_side_arcsin_difference(x, y, cx, cy, d):
    """``asin(x) - asin(y)`` for ``x >= y`` of one sign, ``d = x - y``.

    ``atan2(sin, cos)`` of the difference, the sine ``x cy - y cx`` written
    ``d (x + y) / (x cy + y cx)`` so that it does not cancel (both terms of
    that denominator share the sign of x and y).
    """
    denominator = x * cy + y * cx
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        sine = np.where(denominator != 0,
                        d * (x + y) / np.where(denominator != 0, denominator, 1.0),
                        0.0)
    return np.arctan2(sine, cx * cy + x * y)


# Where x and y share a sign and lie closer than this, the plain differences
# asin(x) - asin(y) and f(x) - f(y) give way to the cancellation-free forms:
# their relative error is about 1e-16 / (x - y), under 1e-14 above it.
_NEAR = 0.05


def _near_same_side(x, y):
    """Where x, y (ratios of `_clipped_ratios`) need the cancellation-free forms."""
    return (x * y > 0) & (x - y < _NEAR)


def _patched(plain, mask, compute, lower, upper, x, y, A):
    """`plain` with ``compute(x, y, cx, cy, d)`` on the points of `mask`.

    The stable forms are evaluated on those points only (often none, at most
    the large amplitudes and biases), with ``cx, cy`` and ``d = span / A``
    from `_cosines_and_span`.
    """
    if not np.any(mask):
        return plain
    out = np.array(plain, dtype=float)
    xs, ys = x[mask], y[mask]
    amplitude = np.broadcast_to(A, np.shape(x))[mask]
    cx, cy, span = _cosines_and_span(lower, upper, xs, ys, amplitude)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        out[mask] = compute(xs, ys, cx, cy, span / amplitude)
    return out


def _arcsin_difference(lower, upper, x, y, A, plain=None):
    """``asin(x) - asin(y)`` for the ratios of `_clipped_ratios`.

    Where x and y lie on either side of 0 (the bias between the limits), or
    far apart, the plain difference (`plain`, if already at hand) does not
    cancel; elsewhere `_same_side_arcsin_difference` takes over.
    """
    if plain is None:
        plain = np.arcsin(x) - np.arcsin(y)
    return _patched(plain, _near_same_side(x, y), _same_side_arcsin_difference,
                    lower, upper, x, y, A)


def _same_side_kernel_difference(x, y, cx, cy, d):
    total = cx + cy
    # Where cx = cy = 0 (x, y = +-1) both g vanish and so does the term.
    product = d * (cy - x * (x + y) / (total + (total == 0)))
    return (2 / np.pi) * (_same_side_arcsin_difference(x, y, cx, cy, d) + product)


def _kernel_difference(lower, upper, x, y, A):
    """``f(x) - f(y)`` of the DF kernel f, for the ratios of `_clipped_ratios`.

    ``f(s) = (2/pi) (asin s + s sqrt(1 - s^2))`` is odd and increasing, so
    where x and y lie on either side of 0 the two values add without
    cancellation (and the result is bit for bit `describing_function` at
    zero bias). Where they share a sign and lie close (a bias beyond a
    limit, at a large amplitude), both differences are taken in
    cancellation-free forms: `_same_side_arcsin_difference`, and for
    ``g(s) = s sqrt(1 - s^2)``,
    ``g(x) - g(y) = x (cx - cy) + d cy = d (cy - x (x + y) / (cx + cy))``
    (whose bracket cancels only where g' = 0, where the arcsine term
    dominates).
    """
    return _patched(_half_gain(x) - _half_gain(y), _near_same_side(x, y),
                    _same_side_kernel_difference, lower, upper, x, y, A)


def _mean_and_fraction(lower, upper, bias, A):
    """Mean of ``clip(bias + A sin t, lower, upper)`` over a period, and the
    fraction of the period inside the limits (its derivative in bias), A > 0.

    With x, y the limits' ratios (`_clipped_ratios`) the input sits above
    ``upper`` for a fraction ``(pi/2 - asin x)/pi`` of the period, below
    ``lower`` for ``(pi/2 + asin y)/pi``, and in between for
    ``(asin x - asin y)/pi``, where its mean contribution is ``bias`` times
    that fraction plus ``A (sqrt(1 - y^2) - sqrt(1 - x^2))/pi``. Every term is
    bounded by the limits or by ``|bias|`` times its own fraction, so no two
    large terms cancel: the mean is exact to rounding for any bias and
    amplitude (the form ``bias - E(upper - bias) + E(bias - lower)``, E the
    mean excess over a limit, loses everything at a bias of 1e17 or an
    amplitude of 1e20). `lower` and `upper` are scalars, possibly infinite.
    """
    x, y = _clipped_ratios(lower, upper, bias, A)
    cx, cy, span = _cosines_and_span(lower, upper, x, y, A)
    ax, ay = np.arcsin(x), np.arcsin(y)
    # An infinite limit is never reached (its time fraction is 0 exactly).
    mean = 0.0 if math.isinf(upper) else upper * (np.pi / 2 - ax)
    if not math.isinf(lower):
        mean = mean + lower * (np.pi / 2 + ay)
    inside = _arcsin_difference(lower, upper, x, y, A, plain=ax - ay)
    # A (cy - cx) = span (x + y) / (cx + cy); where both ratios are clipped
    # the numerator is exactly 0 (x = y, or x + y = 0).
    total = cx + cy
    with np.errstate(over="ignore", invalid="ignore"):
        swing = span * (x + y) / (total + (total == 0))
        return (mean + bias * inside + swing) / np.pi, inside / np.pi


def _clipped_mean(lower, upper, bias, A):
    """The mean of `_mean_and_fraction`."""
    return _mean_and_fraction(lower, upper, bias, A)[0]


def _half_slope(x):
    """x f'(x) for x >= 0, where f'(x) = (4/pi) sqrt(1 - x^2) below 1, else 0."""
    x = np.asarray(x, dtype=float)
    inside = np.minimum(x, 1.0)
    return np.where(x >= 1.0, 0.0, (4 / np.pi) * inside * np.sqrt(1 - inside**2))


def _check_bound(name, value, sign):
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if math.isnan(value):
        raise ValueError(f"{name} must not be NaN")
    if sign * value <= 0:
        relation = "> 0" if sign > 0 else "< 0"
        raise ValueError(f"{name} must be {relation} (or {'' if sign > 0 else '-'}inf "
                         f"for no limit), got {value!r}")
    return value


def _shown(value):
    """A short description of an argument for an error message."""
    if np.ndim(value) == 0 or isinstance(value, (str, bytes)):
        text = repr(value)
        return text if len(text) <= 60 else text[:57] + "..."
    return f"an array of shape {np.shape(value)}"


def _real_array(name, value):
    """`value` as a float array; a ValueError naming `name` if it is not real."""
    # A float array passes as it is: the solvers call the describing
    # functions on their own arrays many times per point.
    if type(value) is np.ndarray and value.dtype == np.float64:
        return value
    if isinstance(value, (str, bytes)):
        raise ValueError(_not_real(name, value))
    try:
        if np.iscomplexobj(value):
            raise ValueError(_not_real(name, value))
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(_not_real(name, value)) from None


def _not_real(name, value):
    return (f"{name} must be real (a number or an array of numbers), "
            f"got {_shown(value)}")


def _finite_array(name, value):
    """`_real_array` that also refuses NaN and infinities."""
    arr = _real_array(name, value)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {_shown(value)}")
    return arr


def _amplitude(A):
    """Validate an amplitude argument; return (array, was_scalar)."""
    # + 0.0 turns -0.0 into 0.0: the ratios limit / A must be +inf at A = 0.
    arr = _real_array("A", A) + 0.0
    # one pass for the valid case: NaN and negative values both fail A >= 0
    if not (arr >= 0).all():
        if np.isnan(arr).any():
            raise ValueError("cannot evaluate describing function for A = NaN")
        # Same wording as python-control, whose tests match on it.
        raise ValueError("cannot evaluate describing function for A < 0")
    return arr, arr.ndim == 0


def _broadcast_shape(names, *arrays):
    """The common shape of `arrays`; a ValueError naming them if there is none."""
    try:
        return np.broadcast_shapes(*(np.shape(a) for a in arrays))
    except ValueError:
        shapes = " and ".join(str(np.shape(a)) for a in arrays)
        raise ValueError(f"{names} must broadcast together, got shapes {shapes}"
                         ) from None


def _out(arr, scalar):
    return arr.item() if scalar else arr


class Saturation(DescribingFunctionNonlinearity):
    """Saturation ``y = clip(x, lower, upper)`` with describing functions.

    A `control.DescribingFunctionNonlinearity`, so it can be passed to
    `control.describing_function`, `control.describing_function_response` and
    `control.describing_function_plot`. Unlike python-control 0.10.2's
    `control.saturation_nonlinearity`, its describing function is exact for
    asymmetric limits.

    Parameters
    ----------
    lower : float
        Lower limit, ``lower < 0``. ``-inf`` means no lower limit. Units are
        those of the signal, e.g. [m/s^2] for acceleration.
    upper : float
        Upper limit, ``upper > 0``. ``inf`` means no upper limit.

    Raises
    ------
    ValueError
        If ``lower >= 0``, ``upper <= 0``, or either is NaN.

    Examples
    --------
    >>> import numpy as np
    >>> from avsat import Saturation
    >>> sat = Saturation(-2.0, 1.0)
    >>> sat(np.array([-3.0, 0.5, 3.0]))
    array([-2. ,  0.5,  1. ])
    >>> sat.describing_function(0.8)
    1.0
    >>> round(sat.describing_function(4.0), 6)
    0.46198
    >>> sat.regime(1.5)
    'upper'
    """

    def __init__(self, lower: float, upper: float) -> None:
        """Saturation with limits ``lower < 0 < upper`` (see the class docstring).

        Raises
        ------
        ValueError
            Naming `lower` or `upper` if it is NaN, not a real number, or on
            the wrong side of 0.
        """
        super().__init__()
        self._lower = _check_bound("lower", lower, -1)
        self._upper = _check_bound("upper", upper, +1)

    @property
    def lower(self) -> float:
        """Lower limit (negative, possibly ``-inf``)."""
        return self._lower

    @property
    def upper(self) -> float:
        """Upper limit (positive, possibly ``inf``)."""
        return self._upper

    @property
    def linear_amplitude(self) -> float:
        """Largest sinusoid amplitude that passes unclipped: ``min(-lower, upper)``."""
        return min(-self._lower, self._upper)

    @property
    def is_bounded(self) -> bool:
        """True if at least one limit is finite."""
        return math.isfinite(self.linear_amplitude)

    @property
    def is_symmetric(self) -> bool:
        """True if ``lower == -upper``."""
        return self._lower == -self._upper

    def __repr__(self) -> str:
        """``Saturation(lower=..., upper=...)``, which evaluates to an equal object."""
        return f"Saturation(lower={self._lower!r}, upper={self._upper!r})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Saturation):
            return NotImplemented
        return (self._lower, self._upper) == (other._lower, other._upper)

    def __hash__(self) -> int:
        return hash((Saturation, self._lower, self._upper))

    def _isstatic(self):
        return True

    def __call__(self, x: npt.ArrayLike) -> float | npt.NDArray[np.float64]:
        """Clip ``x`` to ``[lower, upper]``; scalars give floats, arrays arrays."""
        # The two ufuncs directly: np.clip's Python wrappers cost more than
        # the clipping for the batch sizes of the fast simulators, which call
        # this with 1-D arrays (tested first, before the slower np.ndim).
        try:
            if (type(x) is np.ndarray and x.ndim) or np.ndim(x):
                return np.minimum(np.maximum(x, self._lower), self._upper)
            return min(max(float(x), self._lower), self._upper)
        except (TypeError, ValueError):
            raise ValueError("x must be real (a number or an array of numbers), "
                             f"got {_shown(x)}") from None

    def _ratios(self, arr):
        # Limit over amplitude; A = 0 maps to +inf (linear), never a 0/0. An
        # absent limit is never reached, so its ratio is +inf at every A,
        # A = inf included (the limit A -> inf of inf / A), not inf/inf = NaN.
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            upper = np.full(arr.shape, np.inf) if math.isinf(self._upper) \
                else self._upper / arr
            lower = np.full(arr.shape, np.inf) if math.isinf(self._lower) \
                else -self._lower / arr
        return upper, lower

    def describing_function(
        self, A: npt.ArrayLike
    ) -> float | npt.NDArray[np.float64]:
        """Describing function N(A) for the input ``A sin(wt)``.

        Real, equal to 1 for ``A <= min(-lower, upper)``, non-increasing in A,
        and 1 at ``A = 0``. ``A = inf`` gives the limit ``A -> inf``: each
        finite limit contributes 0 and each absent one 1/2, so N is 0 with
        both limits, 1/2 with one and 1 with none.

        Parameters
        ----------
        A : float or array_like
            Amplitude of the sinusoid at the input, ``A >= 0``, ``inf``
            allowed.

        Returns
        -------
        float or ndarray
            N(A), with the shape of `A` (a float for a scalar).

        Raises
        ------
        ValueError
            If any ``A < 0`` or is NaN.

        Examples
        --------
        >>> import numpy as np
        >>> from avsat import Saturation
        >>> Saturation(-1, 1).describing_function([0.5, 2.0])
        array([1.        , 0.60899778])
        >>> [Saturation(lo, up).describing_function(np.inf)
        ...  for lo, up in ((-1, 1), (-np.inf, 1), (-np.inf, np.inf))]
        [0.0, 0.5, 1.0]
        """
        arr, scalar = _amplitude(A)
        upper_ratio, lower_ratio = self._ratios(arr)
        return _out((_half_gain(upper_ratio) + _half_gain(lower_ratio)) / 2, scalar)

    def describing_function_derivative(
        self, A: npt.ArrayLike
    ) -> float | npt.NDArray[np.float64]:
        """Derivative dN/dA of the describing function [1/unit of A].

        Zero in the linear regime. At ``A = 0`` it is 0.

        Examples
        --------
        >>> from avsat import Saturation
        >>> round(Saturation(-1, 1).describing_function_derivative(2.0), 6)
        -0.275664
        """
        arr, scalar = _amplitude(A)
        upper_ratio, lower_ratio = self._ratios(arr)
        slope = _half_slope(upper_ratio) + _half_slope(lower_ratio)
        # -(slope / 2) / A: the same bits as -slope / (2 A), without the
        # overflow of 2 A near the largest float.
        with np.errstate(divide="ignore", invalid="ignore"):
            deriv = np.where(arr > 0, -(slope / 2) / np.where(arr > 0, arr, 1.0), 0.0)
        return _out(deriv + 0.0, scalar)  # + 0.0 turns -0.0 into 0.0

    def incremental_describing_function(
        self, A: npt.ArrayLike, theta: npt.ArrayLike
    ) -> complex | npt.NDArray[np.complex128]:
        """Incremental-input describing function N_inc(A, theta).

        Gain seen by a small perturbation ``eps sin(wt + theta)`` riding on
        the input ``A sin(wt)`` (seed eq. (incremental DF)):

            N_inc(A, theta) = N(A) + (A/2) N'(A) (1 + exp(-2j theta)).

        For fixed A it traces a circle with centre ``N + A N'/2`` and radius
        ``|A N'/2|``, with period pi in theta.

        Parameters
        ----------
        A : float or array_like
            Amplitude of the main input, ``A >= 0``.
        theta : float or array_like
            Phase of the perturbation relative to the main input [rad],
            finite. Broadcasts against `A`.

        Returns
        -------
        complex or ndarray of complex

        Raises
        ------
        ValueError
            If any ``A < 0`` or is NaN, or `theta` is not finite.

        Examples
        --------
        >>> import numpy as np
        >>> from avsat import Saturation
        >>> sat = Saturation(-1, 1)
        >>> sat.incremental_describing_function(0.5, 1.0)
        (1+0j)
        >>> abs(sat.incremental_describing_function(2.0, np.pi / 2) - 0.6090) < 1e-4
        True
        """
        arr, scalar = _amplitude(A)
        try:
            theta = np.asarray(theta, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"theta must be real, got {theta!r}") from None
        if not np.all(np.isfinite(theta)):
            raise ValueError("theta must be finite [rad]")
        _broadcast_shape("A and theta", arr, theta)
        gain = self.describing_function(arr)
        upper_ratio, lower_ratio = self._ratios(arr)
        # A N'(A) / 2 = -(x f'(x) summed over both limits) / 4, written
        # without the product A * N'(A), which is inf * 0 at A = inf (its
        # limit is 0: x f'(x) -> 0 as x = limit / A -> 0).
        half_swing = -(_half_slope(upper_ratio) + _half_slope(lower_ratio)) / 4
        # N_inc has period pi in theta: reduce huge phases first, where
        # 2 theta would overflow (the others keep their bits).
        theta = np.where(np.abs(theta) > 1e6, np.remainder(theta, np.pi), theta)
        value = gain + half_swing * (1 + np.exp(-2j * theta))
        return _out(value, scalar and theta.ndim == 0)

    def regime(self, A: npt.ArrayLike) -> str | npt.NDArray[np.str_]:
        """Which limits a sinusoid of amplitude A reaches.

        Returns ``'linear'``, ``'lower'`` (only the lower limit), ``'upper'``
        (only the upper limit) or ``'both'``. A limit counts as reached when
        ``A`` exceeds it strictly. For an array, an array of strings.

        Examples
        --------
        >>> from avsat import Saturation
        >>> sat = Saturation(-2, 1)
        >>> [sat.regime(a) for a in (0.5, 1.5, 3.0)]
        ['linear', 'upper', 'both']
        """
        arr, scalar = _amplitude(A)
        index = (arr > -self._lower).astype(int) + 2 * (arr > self._upper).astype(int)
        names = np.asarray(_REGIMES)[index]
        return str(names) if scalar else names

    # -- bias + sinusoid (dual-input describing function) -------------------
    def dual_input_describing_function(
        self, bias: npt.ArrayLike, A: npt.ArrayLike
    ) -> DualInputDF:
        """DC output and first-harmonic gain for the input ``bias + A sin(wt)``.

        With ``f`` the odd extension of the DF kernel (``f = sign`` beyond
        +-1) and ``E(g, A)`` the mean of ``max(A sin t - g, 0)``::

            gain      = ( f((upper - bias)/A) + f((bias - lower)/A) ) / 2
            dc_output = bias - E(upper - bias, A) + E(bias - lower, A)

        derived from ``clip(x) = x - max(x - upper, 0) + max(lower - x, 0)``.
        At ``bias = 0`` the gain is `describing_function`. At ``A = 0`` the
        gain is the slope of the saturation at `bias` (1/2 exactly on a limit)
        and the DC output is ``clip(bias)``.

        Parameters
        ----------
        bias : float or array_like
            Mean of the input, in the units of the signal.
        A : float or array_like
            Amplitude of the sinusoid, ``A >= 0``; broadcasts with `bias`.

        Returns
        -------
        DualInputDF
            ``(dc_output, gain)``, floats for scalar inputs.

        Examples
        --------
        >>> from avsat import Saturation
        >>> sat = Saturation(-4, 1)
        >>> dc, gain = sat.dual_input_describing_function(0.0, 2.0)
        >>> round(dc, 4), round(gain, 4)
        (-0.218, 0.8045)
        >>> bool(gain == sat.describing_function(2.0))
        True
        """
        arr, scalar = _amplitude(A)
        bias = _finite_array("bias", bias)
        _broadcast_shape("bias and A", bias, arr)
        bias, arr = np.broadcast_arrays(bias, arr)
        upper_gap, lower_gap = self._upper - bias, bias - self._lower
        # Nonzero finite amplitudes through the cancellation-free forms;
        # A = 0 and A = inf get their limits below.
        positive = np.where((arr > 0) & np.isfinite(arr), arr, 1.0)
        gain = _kernel_difference(
            self._lower, self._upper,
            *_clipped_ratios(self._lower, self._upper, bias, positive), positive) / 2
        slope = np.where((upper_gap > 0) & (lower_gap > 0), 1.0,
                         np.where((upper_gap == 0) | (lower_gap == 0), 0.5, 0.0))
        gain = np.where(arr > 0, gain, slope)
        dc = np.where(arr > 0, _clipped_mean(self._lower, self._upper, bias, positive),
                      np.minimum(np.maximum(bias, self._lower), self._upper))
        infinite = np.isinf(arr)
        if infinite.any():
            # The limits as A -> inf, whatever the bias: the gain of
            # `describing_function`, and the mean of the square wave between
            # the limits (E(g, A) = A/pi - g/2 + O(1/A)), or of the unbounded
            # side when only one limit exists.
            gain = np.where(infinite, self.describing_function(np.inf), gain)
            dc = np.where(infinite, self._dc_at_infinite_amplitude(bias), dc)
        scalar = scalar and bias.ndim == 0
        return DualInputDF(_out(dc + 0.0, scalar), _out(gain, scalar))

    def _dc_at_infinite_amplitude(self, bias):
        upper_finite, lower_finite = np.isfinite(self._upper), np.isfinite(self._lower)
        if upper_finite and lower_finite:
            return np.full_like(bias, 0.5 * (self._upper + self._lower))
        if not (upper_finite or lower_finite):
            return bias
        return np.full_like(bias, np.inf if lower_finite else -np.inf)

    def zero_mean_bias(self, A: npt.ArrayLike) -> float | npt.NDArray[np.float64]:
        """Input bias b for which ``clip(b + A sin(wt))`` has zero mean.

        In a periodic steady state of the car-following loop the integrators
        force the mean saturated acceleration and the mean saturated speed to
        zero, so the input of each saturation settles at this bias. The DC
        output is continuous and non-decreasing in b, from ``lower`` to
        ``upper``, so the bias exists; it is 0 for symmetric limits and in the
        linear regime, and is found by a bracketing root finder elsewhere,
        on the DC output in a form that stays exact for any bias and
        amplitude (so it does not drift at ``A = 1e16``).

        Parameters
        ----------
        A : float or array_like
            Amplitude of the sinusoid, ``A >= 0``; ``inf`` gives the limit
            ``A -> inf``: 0 for symmetric limits (or none), else ``+inf``
            or ``-inf`` (b grows like A, towards the limit that clips less).

        Returns
        -------
        float or ndarray

        Raises
        ------
        ValueError
            If any A is negative, NaN or not a real number.

        Examples
        --------
        >>> from avsat import Saturation
        >>> sat = Saturation(-4, 1)
        >>> b = sat.zero_mean_bias(3.0)
        >>> dc = sat.dual_input_describing_function(b, 3.0).dc_output
        >>> round(b, 4), abs(dc) < 1e-12
        (0.9107, True)
        """
        arr, scalar = _amplitude(A)
        bias = np.zeros_like(arr)
        dc_at_zero = self.dual_input_describing_function(0.0, arr).dc_output
        dc_at_zero = np.asarray(dc_at_zero)
        # Zero bias is the answer whenever its DC output vanishes exactly
        # (symmetric limits, or no limit reached); solve only the rest.
        todo = dc_at_zero != 0
        infinite = todo & np.isinf(arr)
        if np.any(infinite):
            # The limit A -> inf: b / A tends to a nonzero constant, so b is
            # infinite, on the side of the limit that clips less.
            bias[infinite] = np.where(dc_at_zero[infinite] < 0, np.inf, -np.inf)
            todo &= ~infinite
        if np.any(todo):
            amp, below = arr[todo], dc_at_zero[todo] < 0
            # dc < 0 at b = 0 means the lower limit clips more: the bias is
            # positive, and b = upper + A puts the whole input at the upper limit.
            low = np.where(below, 0.0, self._lower - amp)
            high = np.where(below, self._upper + amp, 0.0)
            # scipy's Chandrupatla step takes sqrt of a negative number in
            # its interpolation test for nearly symmetric limits, and
            # discards the NaN (it falls back to bisection).
            with np.errstate(invalid="ignore"):
                result = elementwise.find_root(
                    lambda b, a: self.dual_input_describing_function(b, a).dc_output,
                    (low, high), args=(amp,))
            bias[todo] = result.x
        return _out(bias + 0.0, scalar)

    def bias_aware_describing_function(self, A: npt.ArrayLike) -> BiasAwareDF:
        """First-harmonic gain at the zero-mean bias, and that bias.

        The describing function that the seed's Remark on asymmetric limits
        asks for: the input ``b + A sin(wt)`` with b from `zero_mean_bias`.
        Equal to `describing_function` for symmetric limits.

        Parameters
        ----------
        A : float or array_like
            Amplitude of the sinusoid, ``A >= 0``; ``inf`` gives the limit
            ``A -> inf``: ``describing_function(inf)`` with bias 0 for
            symmetric limits, else gain 0 with an infinite bias (the
            output's fundamental stays bounded while A grows).

        Returns
        -------
        BiasAwareDF
            ``(gain, bias)``, floats for a scalar A.

        Raises
        ------
        ValueError
            If any A is negative, NaN or not a real number.

        Examples
        --------
        >>> from avsat import Saturation
        >>> gain, bias = Saturation(-4, 1).bias_aware_describing_function(3.0)
        >>> round(gain, 4), round(bias, 4)
        (0.5189, 0.9107)
        """
        arr, scalar = _amplitude(A)
        bias = np.asarray(self.zero_mean_bias(arr), dtype=float)
        finite = np.isfinite(bias)
        gain = np.zeros_like(arr)
        if finite.any():
            gain[finite] = self.dual_input_describing_function(bias[finite],
                                                               arr[finite]).gain
        return BiasAwareDF(_out(gain, scalar), _out(bias + 0.0, scalar))
