"""Tests of avsat.nonlinear: Saturation and its describing functions."""

import math

import control as ct
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from avsat import Saturation

INF = math.inf

limit = st.floats(0.05, 50.0, allow_nan=False)
maybe_infinite = st.one_of(limit, st.just(INF))
amplitude = st.floats(0.0, 500.0, allow_nan=False)


def fourier_df(sat, A, points=200_000):
    """First-harmonic gain of sat(A sin t) by direct numerical integration."""
    t = (np.arange(points) + 0.5) * (2 * np.pi / points)
    y = sat(A * np.sin(t))
    return (2 / points) * np.sum(y * np.exp(-1j * t)) * 1j / A


@st.composite
def saturations(draw):
    lower = -draw(maybe_infinite)
    upper = draw(maybe_infinite)
    return Saturation(lower, upper)


# -- construction -----------------------------------------------------------

@pytest.mark.parametrize("lower, upper, message", [
    (0.0, 1.0, "lower must be < 0"),
    (1.0, 2.0, "lower must be < 0"),
    (-1.0, 0.0, "upper must be > 0"),
    (-1.0, -0.5, "upper must be > 0"),
    (math.nan, 1.0, "lower must not be NaN"),
    (-1.0, math.nan, "upper must not be NaN"),
    ("a", 1.0, "lower must be a real number"),
    (-1.0, None, "upper must be a real number"),
    (INF, INF, "lower must be < 0"),
])
def test_bad_limits(lower, upper, message):
    with pytest.raises(ValueError, match=message):
        Saturation(lower, upper)


@pytest.mark.parametrize("method", [
    "describing_function", "describing_function_derivative", "regime",
    "incremental_describing_function"])
@pytest.mark.parametrize("value, message", [
    (-1.0, "A < 0"), (np.array([1.0, -0.1]), "A < 0"), (math.nan, "A = NaN")])
def test_bad_amplitude(method, value, message):
    args = (0.3,) if method == "incremental_describing_function" else ()
    with pytest.raises(ValueError, match=message):
        getattr(Saturation(-1, 1), method)(value, *args)


@pytest.mark.parametrize("theta, message", [
    (math.nan, "theta must be finite"), (INF, "theta must be finite"),
    (np.array([0.0, -INF]), "theta must be finite"), ("x", "theta must be real")])
def test_bad_theta(theta, message):
    with pytest.raises(ValueError, match=message):
        Saturation(-1, 1).incremental_describing_function(2.0, theta)


@pytest.mark.parametrize("lower, upper, limit", [
    (-1, 1, 0.0), (-2, 1, 0.0), (-INF, 1, 0.5), (-1, INF, 0.5), (-INF, INF, 1.0)])
def test_infinite_amplitude_is_the_limit(lower, upper, limit, recwarn):
    """N(inf) is the limit A -> inf: 1/2 per absent limit, no NaN, no warning."""
    sat = Saturation(lower, upper)
    assert sat.describing_function(INF) == limit
    large = sat.describing_function(1e12)
    assert large == pytest.approx(limit, abs=1e-11)
    assert sat.describing_function_derivative(INF) == 0.0
    for theta in (0.0, 0.7, np.pi / 2):
        assert sat.incremental_describing_function(INF, theta) == limit
        np.testing.assert_allclose(sat.incremental_describing_function(1e12, theta),
                                   limit, rtol=0, atol=1e-11)
    np.testing.assert_array_equal(sat.describing_function([1.0, INF])[1:], [limit])
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_is_python_control_nonlinearity():
    sat = Saturation(-2, 1)
    assert isinstance(sat, ct.DescribingFunctionNonlinearity)
    assert sat._isstatic()
    assert sat.linear_amplitude == 1.0
    assert not sat.is_symmetric and Saturation(-1, 1).is_symmetric
    assert not Saturation(-INF, INF).is_bounded and Saturation(-INF, 3).is_bounded
    assert Saturation(-2, 1) == Saturation(-2.0, 1.0)
    assert eval(repr(sat), {"Saturation": Saturation}) == sat


def test_call_clips_scalars_and_arrays():
    sat = Saturation(-2, 1)
    assert sat(5) == 1.0 and isinstance(sat(5), float)
    assert sat(-5.0) == -2.0
    assert sat(0.25) == 0.25
    x = np.linspace(-4, 4, 9).reshape(3, 3)
    np.testing.assert_array_equal(sat(x), np.clip(x, -2, 1))
    np.testing.assert_array_equal(Saturation(-INF, INF)(x), x)


# -- describing function ----------------------------------------------------

@pytest.mark.parametrize("lower, upper", [
    (-1, 1), (-2, 1), (-1, 3), (-18, 2), (-4, 1), (-INF, 1), (-1, INF)])
@pytest.mark.parametrize("ratio", [0.5, 1.0, 1.3, 2.0, 3.7, 10.0, 50.0])
def test_df_matches_fourier_integral(lower, upper, ratio):
    sat = Saturation(lower, upper)
    A = ratio * sat.linear_amplitude
    expected = fourier_df(sat, A)
    assert abs(expected.imag) < 1e-9
    np.testing.assert_allclose(sat.describing_function(A), expected.real,
                               rtol=0, atol=1e-8)


def test_df_shapes_and_types():
    sat = Saturation(-2, 1)
    assert isinstance(sat.describing_function(3.0), float)
    assert sat.describing_function(0.0) == 1.0
    A = np.linspace(0, 10, 12).reshape(3, 4)
    assert sat.describing_function(A).shape == (3, 4)
    assert sat.describing_function_derivative(A).shape == (3, 4)
    assert sat.incremental_describing_function(A[..., None], np.linspace(0, 1, 5)
                                               ).shape == (3, 4, 5)
    assert sat.regime(A).shape == (3, 4)
    assert isinstance(sat.regime(1.0), str)
    assert isinstance(sat.incremental_describing_function(3.0, 0.2), complex)


def test_regimes():
    sat = Saturation(-2, 1)
    assert [sat.regime(a) for a in (0, 1.0, 1.5, 2.0, 2.5)] == [
        "linear", "linear", "upper", "upper", "both"]
    assert Saturation(-1, 2).regime(1.5) == "lower"
    assert Saturation(-1, INF).regime(1e9) == "lower"


@settings(max_examples=200, deadline=None)
@given(sat=saturations(), A=amplitude)
def test_df_bounds(sat, A):
    gain = sat.describing_function(A)
    assert 0 < gain <= 1
    if A <= sat.linear_amplitude:
        assert gain == 1.0


@settings(max_examples=200, deadline=None)
@given(sat=saturations(), A=amplitude, dA=st.floats(1e-6, 50.0))
def test_df_non_increasing(sat, A, dA):
    assert sat.describing_function(A + dA) <= sat.describing_function(A) + 1e-15


@settings(max_examples=100, deadline=None)
@given(sat=saturations(), side=st.sampled_from(["lower", "upper"]))
def test_df_continuous_at_regime_boundaries(sat, side):
    boundary = -sat.lower if side == "lower" else sat.upper
    if not math.isfinite(boundary):
        return
    eps = 1e-9 * boundary
    below, above = sat.describing_function([boundary - eps, boundary + eps])
    assert abs(above - below) < 1e-8


@settings(max_examples=200, deadline=None)
@given(sat=saturations(), A=st.floats(0.01, 400.0))
def test_derivative_matches_finite_differences(sat, A):
    # dN/dA ~ sqrt(A - bound) just past a bound: keep the stencil to one side.
    h = 1e-6 * A
    assume(all(abs(A - b) > 10 * h for b in (-sat.lower, sat.upper)))
    df = sat.describing_function
    numeric = (df(A + h) - df(A - h)) / (2 * h)
    np.testing.assert_allclose(sat.describing_function_derivative(A), numeric,
                               rtol=1e-4, atol=1e-7 / A)


# -- incremental describing function -----------------------------------------

@settings(max_examples=100, deadline=None)
@given(sat=saturations(), A=st.floats(0.01, 400.0),
       theta=st.floats(-10.0, 10.0))
def test_idf_circle_and_period(sat, A, theta):
    gain = sat.describing_function(A)
    half_swing = 0.5 * A * sat.describing_function_derivative(A)
    value = sat.incremental_describing_function(A, theta)
    centre, radius = gain + half_swing, abs(half_swing)
    np.testing.assert_allclose(abs(value - centre), radius, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sat.incremental_describing_function(A, theta + np.pi),
                               value, rtol=0, atol=1e-12)


def test_idf_matches_perturbed_fourier_integral():
    # The IDF is the first-harmonic response to a small in-phase-shifted
    # perturbation: (N(u + eps e^{j theta}) - N u) / eps in phasor terms.
    sat, A, eps = Saturation(-2, 1), 3.0, 1e-5
    points = 400_000
    t = (np.arange(points) + 0.5) * (2 * np.pi / points)
    for theta in np.linspace(0, np.pi, 7):
        base = sat(A * np.sin(t))
        pert = sat(A * np.sin(t) + eps * np.sin(t + theta))
        phasor = 1j * (2 / points) * np.sum((pert - base) * np.exp(-1j * t))
        expected = phasor / (eps * np.exp(1j * theta))
        np.testing.assert_allclose(sat.incremental_describing_function(A, theta),
                                   expected, rtol=0, atol=1e-4)


def test_idf_is_one_in_linear_regime():
    sat = Saturation(-2, 1)
    np.testing.assert_array_equal(
        sat.incremental_describing_function(0.9, np.linspace(0, 3, 7)), 1.0)


# -- python-control compatibility --------------------------------------------

@pytest.mark.parametrize("sat", [Saturation(-1, 1), Saturation(-2, 1),
                                 Saturation(-18, 2), Saturation(-INF, 1.5)])
def test_control_describing_function_uses_analytic_method(sat):
    A = np.linspace(0.1, 20, 40)
    analytic = ct.describing_function(sat, A)
    np.testing.assert_allclose(analytic, sat.describing_function(A), rtol=0, atol=0)
    numeric = ct.describing_function(sat, A, try_method=False, num_points=20_000)
    np.testing.assert_allclose(analytic, numeric, rtol=0, atol=1e-6)


@pytest.mark.parametrize("sat", [Saturation(-1, 1), Saturation(-2, 1),
                                 Saturation(-1, 3)])
def test_python_control_own_test_passes(sat):
    from control.tests.descfcn_test import test_describing_function

    test_describing_function(sat, 0, 10)


def test_describing_function_response_asymmetric():
    H = ct.tf([8], [1, 2, 2, 1])
    sat = Saturation(-2, 1)
    amp = np.linspace(1, 6, 60)
    response = ct.describing_function_response(H, sat, amp, np.logspace(-1, 2, 400))
    assert len(response.intersections) == 1
    a, w = response.intersections[0]
    np.testing.assert_allclose(H(1j * w) * sat.describing_function(a), -1,
                               rtol=0, atol=1e-4)
    # python-control's own plot function accepts the response.
    ct.describing_function_plot(response)


@pytest.mark.pycontrol_behaviour
def test_python_control_saturation_is_wrong_for_asymmetric_limits():
    """Documents python-control 0.10.2: its asymmetric saturation DF is wrong.

    Between min(|lb|, ub) and max(|lb|, ub) it returns 1 or fails with a math
    domain error, where the true value is below 1.
    """
    with pytest.warns(UserWarning, match="asymmetric"):
        theirs = ct.saturation_nonlinearity(ub=1, lb=-2)
    ours = Saturation(-2, 1)
    try:
        value = theirs.describing_function(1.5)
    except ValueError as err:
        assert "math domain error" in str(err)
    else:
        assert value == 1.0
    assert ours.describing_function(1.5) < 0.99
    with pytest.raises(ValueError, match="math domain"):
        ct.describing_function_response(ct.tf([8], [1, 2, 2, 1]), theirs,
                                        np.linspace(1, 6, 60))


# -- dual-input (bias + sinusoid) describing function -------------------------

def fourier_dual(sat, bias, A, points=200_000):
    t = (np.arange(points) + 0.5) * (2 * np.pi / points)
    y = sat(bias + A * np.sin(t))
    return y.mean(), 2 * np.mean(y * np.sin(t)) / A, 2 * np.mean(y * np.cos(t)) / A


@pytest.mark.parametrize("lower, upper", [(-1, 1), (-4, 1), (-18, 2), (-INF, 1.5),
                                          (-2, INF)])
@pytest.mark.parametrize("bias, A", [(0.0, 0.5), (0.0, 3.0), (0.7, 2.0), (-1.5, 2.0),
                                     (3.0, 1.0), (-6.0, 2.5), (0.3, 40.0)])
def test_dual_input_df_matches_fourier_integral(lower, upper, bias, A):
    sat = Saturation(lower, upper)
    dc, gain = sat.dual_input_describing_function(bias, A)
    dc_num, gain_num, quadrature = fourier_dual(sat, bias, A)
    assert abs(quadrature) < 1e-9  # no phase shift, as for the plain DF
    np.testing.assert_allclose(dc, dc_num, rtol=0, atol=1e-8 * max(1, A))
    np.testing.assert_allclose(gain, gain_num, rtol=0, atol=1e-8)


@settings(max_examples=100, deadline=None)
@given(sat=saturations(), A=amplitude)
def test_dual_input_df_at_zero_bias_is_the_df(sat, A):
    assert sat.dual_input_describing_function(0.0, A).gain == pytest.approx(
        sat.describing_function(A), abs=1e-15)


@pytest.mark.parametrize("lower, upper, dc_limit", [
    (-4, 1, -1.5), (-2, 2, 0.0), (-INF, INF, None), (-INF, 1, -INF), (-4, INF, INF)])
def test_dual_input_df_at_infinite_amplitude_is_the_limit(lower, upper, dc_limit,
                                                          recwarn):
    """A = inf gives the limit A -> inf: the DF's gain, and the mean of the
    square wave between the limits (the bias itself without limits)."""
    sat = Saturation(lower, upper)
    bias = np.array([-0.5, 0.0, 0.3])
    dc, gain = sat.dual_input_describing_function(bias, INF)
    np.testing.assert_array_equal(gain, sat.describing_function(INF))
    expected = bias if dc_limit is None else np.full(bias.shape, dc_limit)
    np.testing.assert_array_equal(dc, expected)
    # Both converge like 1/A; at 1e6 the closed form still has digits to
    # spare (its A/pi terms cancel in dc).
    dc_large, gain_large = sat.dual_input_describing_function(bias, 1e6)
    np.testing.assert_allclose(gain_large, gain, rtol=0, atol=1e-5)
    if np.all(np.isfinite(expected)):
        np.testing.assert_allclose(dc_large, expected, rtol=0, atol=1e-5)
    else:
        assert np.all(np.sign(dc_large) == np.sign(expected))
        assert np.all(np.abs(dc_large) > 1e5)
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_dual_input_df_at_zero_amplitude_is_static():
    sat = Saturation(-2, 1)
    dc, gain = sat.dual_input_describing_function(np.array([-3.0, -2.0, 0.5, 1.0, 4.0]),
                                                  0.0)
    np.testing.assert_array_equal(dc, [-2.0, -2.0, 0.5, 1.0, 1.0])
    np.testing.assert_array_equal(gain, [0.0, 0.5, 1.0, 0.5, 0.0])
    with pytest.raises(ValueError, match="bias must be finite"):
        sat.dual_input_describing_function(math.nan, 1.0)
    with pytest.raises(ValueError, match="A < 0"):
        sat.dual_input_describing_function(0.0, -1.0)


@pytest.mark.parametrize("lower, upper", [(-4, 1), (-18, 2), (-1, 3), (-INF, 2),
                                          (-0.5, INF)])
@pytest.mark.parametrize("A", [0.5, 1.5, 3.0, 10.0, 100.0])
def test_zero_mean_bias_zeroes_the_mean(lower, upper, A):
    sat = Saturation(lower, upper)
    bias = sat.zero_mean_bias(A)
    dc, gain = sat.dual_input_describing_function(bias, A)
    np.testing.assert_allclose(dc, 0.0, rtol=0, atol=1e-12 * max(1.0, A))
    dc_num, gain_num, _ = fourier_dual(sat, bias, A)
    np.testing.assert_allclose(gain, gain_num, rtol=0, atol=1e-8)
    np.testing.assert_allclose(dc_num, 0.0, rtol=0, atol=1e-8 * A)
    np.testing.assert_allclose(sat.bias_aware_describing_function(A).gain, gain,
                               rtol=0, atol=0)
    if A <= sat.linear_amplitude:
        assert bias == 0.0 and gain == 1.0


@settings(max_examples=100, deadline=None)
@given(upper=limit, A=amplitude)
def test_bias_aware_df_equals_df_for_symmetric_limits(upper, A):
    sat = Saturation(-upper, upper)
    gain, bias = sat.bias_aware_describing_function(A)
    assert bias == 0.0
    assert gain == sat.describing_function(A)


def test_bias_aware_df_vectorised():
    sat = Saturation(-18, 2)
    A = np.linspace(0, 30, 31).reshape(31, 1)
    gain, bias = sat.bias_aware_describing_function(A)
    assert gain.shape == bias.shape == (31, 1)
    # The upper limit clips first, so the bias rises with A to keep the mean 0.
    assert np.all(np.diff(bias[:, 0]) >= -1e-12)
    assert np.all((gain > 0) & (gain <= 1))
