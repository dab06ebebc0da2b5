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

import math

import numpy as np
from control import DescribingFunctionNonlinearity

__all__ = ["Saturation"]

_REGIMES = ("linear", "lower", "upper", "both")


def _half_gain(x):
    """f(x) above, for x >= 0 (x may be +inf); arrays in, arrays out."""
    x = np.asarray(x, dtype=float)
    inside = np.minimum(x, 1.0)
    value = (2 / np.pi) * (np.arcsin(inside) + inside * np.sqrt(1 - inside**2))
    return np.where(x >= 1.0, 1.0, value)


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


def _amplitude(A):
    """Validate an amplitude argument; return (array, was_scalar)."""
    arr = np.asarray(A, dtype=float)
    if np.any(np.isnan(arr)):
        raise ValueError("cannot evaluate describing function for A = NaN")
    if np.any(arr < 0):
        # Same wording as python-control, whose tests match on it.
        raise ValueError("cannot evaluate describing function for A < 0")
    return arr, arr.ndim == 0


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

    def __init__(self, lower, upper):
        super().__init__()
        self._lower = _check_bound("lower", lower, -1)
        self._upper = _check_bound("upper", upper, +1)

    @property
    def lower(self):
        """Lower limit (negative, possibly ``-inf``)."""
        return self._lower

    @property
    def upper(self):
        """Upper limit (positive, possibly ``inf``)."""
        return self._upper

    @property
    def linear_amplitude(self):
        """Largest sinusoid amplitude that passes unclipped: ``min(-lower, upper)``."""
        return min(-self._lower, self._upper)

    @property
    def is_bounded(self):
        """True if at least one limit is finite."""
        return math.isfinite(self.linear_amplitude)

    @property
    def is_symmetric(self):
        """True if ``lower == -upper``."""
        return self._lower == -self._upper

    def __repr__(self):
        return f"Saturation(lower={self._lower!r}, upper={self._upper!r})"

    def __eq__(self, other):
        if not isinstance(other, Saturation):
            return NotImplemented
        return (self._lower, self._upper) == (other._lower, other._upper)

    def __hash__(self):
        return hash((Saturation, self._lower, self._upper))

    def _isstatic(self):
        return True

    def __call__(self, x):
        """Clip ``x`` to ``[lower, upper]``; scalars give floats, arrays arrays."""
        if np.ndim(x) == 0:
            return min(max(float(x), self._lower), self._upper)
        return np.clip(x, self._lower, self._upper)

    def _ratios(self, arr):
        # Limit over amplitude; A = 0 maps to +inf (linear), never a 0/0.
        with np.errstate(divide="ignore", over="ignore"):
            return self._upper / arr, -self._lower / arr

    def describing_function(self, A):
        """Describing function N(A) for the input ``A sin(wt)``.

        Real, equal to 1 for ``A <= min(-lower, upper)``, non-increasing in A,
        and 1 at ``A = 0``.

        Parameters
        ----------
        A : float or array_like
            Amplitude of the sinusoid at the input, ``A >= 0``.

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
        >>> Saturation(-1, 1).describing_function([0.5, 2.0])
        array([1.        , 0.60899778])
        """
        arr, scalar = _amplitude(A)
        upper_ratio, lower_ratio = self._ratios(arr)
        return _out((_half_gain(upper_ratio) + _half_gain(lower_ratio)) / 2, scalar)

    def describing_function_derivative(self, A):
        """Derivative dN/dA of the describing function [1/unit of A].

        Zero in the linear regime. At ``A = 0`` it is 0.

        Examples
        --------
        >>> round(Saturation(-1, 1).describing_function_derivative(2.0), 6)
        -0.275664
        """
        arr, scalar = _amplitude(A)
        upper_ratio, lower_ratio = self._ratios(arr)
        slope = _half_slope(upper_ratio) + _half_slope(lower_ratio)
        with np.errstate(divide="ignore", invalid="ignore"):
            deriv = np.where(arr > 0, -slope / (2 * np.where(arr > 0, arr, 1.0)), 0.0)
        return _out(deriv + 0.0, scalar)  # + 0.0 turns -0.0 into 0.0

    def incremental_describing_function(self, A, theta):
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
            Phase of the perturbation relative to the main input [rad].
            Broadcasts against `A`.

        Returns
        -------
        complex or ndarray of complex

        Examples
        --------
        >>> sat = Saturation(-1, 1)
        >>> sat.incremental_describing_function(0.5, 1.0)
        (1+0j)
        >>> abs(sat.incremental_describing_function(2.0, np.pi / 2) - 0.6090) < 1e-4
        True
        """
        arr, scalar = _amplitude(A)
        theta = np.asarray(theta, dtype=float)
        gain = self.describing_function(arr)
        half_swing = 0.5 * arr * self.describing_function_derivative(arr)
        value = gain + half_swing * (1 + np.exp(-2j * theta))
        return _out(value, scalar and theta.ndim == 0)

    def regime(self, A):
        """Which limits a sinusoid of amplitude A reaches.

        Returns ``'linear'``, ``'lower'`` (only the lower limit), ``'upper'``
        (only the upper limit) or ``'both'``. A limit counts as reached when
        ``A`` exceeds it strictly. For an array, an array of strings.

        Examples
        --------
        >>> sat = Saturation(-2, 1)
        >>> [sat.regime(a) for a in (0.5, 1.5, 3.0)]
        ['linear', 'upper', 'both']
        """
        arr, scalar = _amplitude(A)
        index = (arr > -self._lower).astype(int) + 2 * (arr > self._upper).astype(int)
        names = np.asarray(_REGIMES)[index]
        return str(names) if scalar else names
