"""The dual-input and bias-aware DFs stay exact at every magnitude.

The reference is the same closed form evaluated in 60-digit arithmetic
(mpmath), where the cancellations that double precision suffers are
harmless, itself checked against 60-digit quadrature of the clipped
sinusoid. Property tests are derandomized (the same examples every run);
more examples run under the ``slow`` marker.
"""

import math
import warnings

import mpmath as mp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from avsat import Saturation
from avsat.didf import BIAS_AWARE
from avsat.didf import zero_mean_bias as tabulated_zero_mean_bias

mp.mp.dps = 60


def _exact(lower, upper, bias, A):
    """(mean, first-harmonic gain) of clip(bias + A sin t), in mpmath, A > 0.

    With 40 digits more than the ratio of the largest argument to the
    smallest limit, so that ``(limit - bias) / A`` keeps the limit's digits.
    """
    finite = [abs(v) for v in (lower, upper) if math.isfinite(v)] or [1.0]
    spread = max(1.0, abs(bias), A, *finite) / min(1.0, *finite)
    with mp.workdps(40 + int(math.log10(spread))):
        mean, gain = _exact_at_precision(lower, upper, bias, A)
    return +mean, +gain


def _exact_at_precision(lower, upper, bias, A):
    lower, upper, bias, A = (mp.mpf(v) for v in (lower, upper, bias, A))

    def ratio(limit):
        if mp.isinf(limit):
            return mp.mpf(1) if limit > 0 else mp.mpf(-1)
        return min(max((limit - bias) / A, mp.mpf(-1)), mp.mpf(1))

    x, y = ratio(upper), ratio(lower)
    ax, ay = mp.asin(x), mp.asin(y)
    cx, cy = mp.sqrt(1 - x * x), mp.sqrt(1 - y * y)
    mean = bias * (ax - ay) + A * (cy - cx)
    if mp.isfinite(upper):
        mean += upper * (mp.pi / 2 - ax)
    if mp.isfinite(lower):
        mean += lower * (mp.pi / 2 + ay)
    gain = ((ax - ay) + (x * cx - y * cy)) / mp.pi
    return mean / mp.pi, gain


def _quadrature(lower, upper, bias, A):
    """The same two numbers by 60-digit quadrature, split at the crossings."""
    lower, upper, bias, A = (mp.mpf(v) for v in (lower, upper, bias, A))
    points = [mp.mpf(0), 2 * mp.pi]
    for limit in (lower, upper):
        if mp.isfinite(limit) and -1 < (limit - bias) / A < 1:
            angle = mp.asin((limit - bias) / A)
            points += [angle % (2 * mp.pi), (mp.pi - angle) % (2 * mp.pi)]
    points.sort()

    def clipped(t):
        return min(max(bias + A * mp.sin(t), lower), upper)

    mean = mp.quad(clipped, points) / (2 * mp.pi)
    gain = mp.quad(lambda t: clipped(t) * mp.sin(t), points) / (mp.pi * A)
    return mean, gain


LIMITS = [(-2.0, 1.0), (-4.0, 1.0), (-18.0, 2.0), (-1.0, 1.0), (-math.inf, 1.0),
          (-1.0, math.inf), (-1e-3, 5e3)]


@pytest.mark.parametrize("lower, upper", LIMITS)
@pytest.mark.parametrize("bias, A", [(0.0, 3.0), (0.7, 2.5), (-3.0, 1.5),
                                     (2.0, 0.5), (5.0, 40.0), (-0.1, 1e3)])
def test_reference_closed_form_equals_quadrature(lower, upper, bias, A):
    for exact, quad in zip(_exact(lower, upper, bias, A),
                           _quadrature(lower, upper, bias, A), strict=True):
        assert abs(exact - quad) < mp.mpf(10) ** -40


def _close(value, reference, scale):
    """|value - reference| within 8 ulp-ish of the reference or of `scale`."""
    return abs(mp.mpf(value) - reference) <= mp.mpf(2e-15) * (abs(reference) + scale)


def _check_dual_input(lower, upper, bias, A):
    sat = Saturation(lower, upper)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dc, gain = sat.dual_input_describing_function(bias, A)
    mean, exact_gain = _exact(lower, upper, bias, A)
    limits = sum(abs(v) for v in (lower, upper) if math.isfinite(v))
    # The mean is a clipped value: rounding of the limits' size (and of the
    # bias where the input is unclipped, or the size of the mean).
    assert _close(dc, mean, limits + abs(bias) * 1e-3 if math.isfinite(limits)
                  else abs(bias) + A), (lower, upper, bias, A, dc, mean)
    # The gain to a few ulp of itself, the ulp of the ratios
    # (limit - bias) / A amplified where a limit sits near an extreme of the
    # input (the gain grows like (1 - |ratio|)^(3/2) there, so a ratio one
    # ulp from -1 or 1 gives a gain of order ulp^(3/2) = 1e-24 at most).
    edge = min([1 - abs((v - bias) / A) for v in (lower, upper)
                if math.isfinite(v) and abs(v - bias) < A] or [1.0])
    rtol = mp.mpf(1e-13) + mp.mpf(1e-15) / edge
    assert abs(mp.mpf(gain) - exact_gain) <= rtol * abs(exact_gain) + \
        mp.mpf(1e-23), (lower, upper, bias, A, gain, exact_gain)


@pytest.mark.parametrize("lower, upper", LIMITS)
@pytest.mark.parametrize("exponent", [-3, 0, 3, 8, 12, 15, 16, 17, 20, 100])
def test_dual_input_df_is_exact_at_every_magnitude(lower, upper, exponent):
    # A bias of 1e17 on an amplitude of 1, and an amplitude of 1e17 on
    # biases from 0 to about the zero-mean one: the cases that cancelled.
    magnitude = 10.0**exponent
    for bias, A in [(magnitude, 1.0), (-magnitude, 1.0), (0.0, magnitude),
                    (0.5, magnitude), (0.6 * magnitude, magnitude),
                    (-0.8 * magnitude, magnitude), (1e5, magnitude)]:
        _check_dual_input(lower, upper, bias, A)


@pytest.mark.parametrize("bias, expected", [(1e17, 1.0), (-1e17, -2.0),
                                            (1e300, 1.0), (3.0, 1.0)])
def test_dc_output_of_a_far_bias_is_the_clipped_bias(bias, expected):
    dc, gain = Saturation(-2, 1).dual_input_describing_function(bias, 1.0)
    assert dc == expected and gain == 0.0


magnitudes = st.floats(-6, 18).map(lambda e: 10.0**e)


@st.composite
def dual_inputs(draw):
    lower, upper = draw(st.sampled_from(LIMITS))
    A = draw(magnitudes)
    # Biases on the scale of the amplitude (where b/A matters) and of the
    # limits, of either sign.
    bias = draw(st.one_of(st.floats(-1.2, 1.2).map(lambda r: r * A),
                          st.floats(-30.0, 30.0), magnitudes,
                          magnitudes.map(lambda m: -m)))
    return lower, upper, bias, A


@settings(max_examples=150, deadline=2000, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(case=dual_inputs())
def test_dual_input_df_matches_the_exact_value(case):
    _check_dual_input(*case)


@pytest.mark.slow
@settings(max_examples=2000, deadline=2000, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(case=dual_inputs())
def test_dual_input_df_matches_the_exact_value_many(case):
    _check_dual_input(*case)


def _check_zero_mean_bias(lower, upper, A):
    sat = Saturation(lower, upper)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gain, bias = sat.bias_aware_describing_function(A)
        table_bias = float(tabulated_zero_mean_bias(sat, np.array([A]))[0])
        table_gain = float(BIAS_AWARE.gain(sat, np.array([A]))[0])
    mean, exact_gain = _exact(lower, upper, bias, A)
    limits = sum(abs(v) for v in (lower, upper) if math.isfinite(v))
    # The bias zeroes the exact mean to rounding on the limits' scale, and
    # the gain there is exact (it does not drift to 0 at A = 1e16).
    # One ulp of b moves the mean by the fraction of the period inside the
    # limits times that ulp: the best any float b can do.
    inside = sum(math.asin(max(-1.0, min(1.0, (v - bias) / A))) * sign
                 for v, sign in ((upper, 1), (lower, -1))) / math.pi
    assert abs(mean) <= 1e-12 * limits + 4 * inside * math.ulp(bias), \
        (lower, upper, A, bias, mean)
    # The gain to the rounding of the bias and of the ratios, amplified where
    # a limit sits near an extreme of the input (as in _check_dual_input).
    edge = min([1 - abs((v - bias) / A) for v in (lower, upper)
                if math.isfinite(v) and abs(v - bias) < A] or [1.0])
    rtol = mp.mpf(1e-12) + mp.mpf(1e-14) / edge
    assert abs(mp.mpf(gain) - exact_gain) <= rtol * abs(exact_gain), \
        (lower, upper, A, gain, exact_gain, edge)
    assert gain > 0
    # The tabulated bias of the balance agrees with the bracketing one.
    np.testing.assert_allclose(table_bias, bias, rtol=1e-10, atol=1e-12 * limits)
    np.testing.assert_allclose(table_gain, gain, rtol=1e-8, atol=0)


@pytest.mark.parametrize("lower, upper", [(-2.0, 1.0), (-4.0, 1.0), (-18.0, 2.0),
                                          (-1e-3, 5e3)])
@pytest.mark.parametrize("A", [3e4, 1e6, 1e9, 1e12, 1e14, 1e15, 1e16, 1e17])
def test_bias_aware_df_does_not_drift_at_large_amplitude(lower, upper, A):
    _check_zero_mean_bias(lower, upper, A)


@pytest.mark.parametrize("lower, upper", [(-2.0, 1.0), (-4.0, 1.0)])
def test_bias_aware_df_tends_to_its_asymptote(lower, upper):
    # For A -> inf, b/A -> c with asin(c) = -pi (u + l) / (2 (u - l)) and
    # A N -> 2 (u - l) sqrt(1 - c^2) / pi: the band [l, u] is crossed at the
    # slope A sqrt(1 - c^2).
    c = math.sin(-math.pi * (upper + lower) / (2 * (upper - lower)))
    for A in (1e12, 1e16, 1e17, 1e30):
        gain, bias = Saturation(lower, upper).bias_aware_describing_function(A)
        np.testing.assert_allclose(bias / A, c, rtol=1e-10, atol=0)
        np.testing.assert_allclose(A * gain, 2 * (upper - lower)
                                   * math.sqrt(1 - c * c) / math.pi,
                                   rtol=1e-9, atol=0)


@pytest.mark.parametrize("lower, upper, bias", [
    (-2.0, 1.0, math.inf), (-4.0, 1.0, math.inf), (-1.0, 2.0, -math.inf),
    (-math.inf, 1.0, math.inf), (-1.0, math.inf, -math.inf), (-1.0, 1.0, 0.0),
    (-math.inf, math.inf, 0.0)])
def test_zero_mean_bias_at_infinite_amplitude_is_the_limit(lower, upper, bias):
    sat = Saturation(lower, upper)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert sat.zero_mean_bias(math.inf) == bias
        gain, b = sat.bias_aware_describing_function(math.inf)
    assert b == bias
    assert gain == (sat.describing_function(math.inf) if bias == 0 else 0.0)


@pytest.mark.parametrize("call", ["zero_mean_bias", "bias_aware_describing_function",
                                  "describing_function", "regime"])
@pytest.mark.parametrize("A, message", [
    (-1.0, "A < 0"), (math.nan, "A = NaN"), ("abc", "A must be real"),
    (1j, "A must be real"), ([1.0, "x"], "A must be real"),
])
def test_amplitude_errors_name_the_amplitude(call, A, message):
    with pytest.raises(ValueError, match=message):
        getattr(Saturation(-4, 1), call)(A)


@pytest.mark.parametrize("bias, message", [
    (math.nan, "bias must be finite"), (math.inf, "bias must be finite"),
    ("x", "bias must be real"), (2j, "bias must be real"),
])
def test_bias_errors_name_the_bias(bias, message):
    with pytest.raises(ValueError, match=message):
        Saturation(-4, 1).dual_input_describing_function(bias, 1.0)


@pytest.mark.parametrize("module_name", ["avsat.nonlinear", "avsat.didf",
                                         "avsat.cli"])
def test_docstring_examples_are_self_contained(module_name):
    # Each example imports what it uses: run them with empty globals (not
    # the module's, which pytest's doctest collection provides).
    import doctest
    import importlib

    module = importlib.import_module(module_name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(
        optionflags=doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS)
    tests = finder.find(module, module_name, globs={})
    for test in tests:
        test.globs = {}
        runner.run(test, out=lambda text: None)
    assert runner.tries > 0
    assert runner.failures == 0, f"{runner.failures} example(s) fail on their own"


def test_help_shows_avsats_own_constructor_docs():
    import pydoc

    text = pydoc.render_doc(Saturation, renderer=pydoc.plaintext)
    assert "Initialize a describing function nonlinearity" not in text
    assert "Saturation with limits ``lower < 0 < upper``" in text
