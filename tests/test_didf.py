"""Tests of avsat.didf and of the bias-aware balance (method='didf').

The ground truth is the exact periodic orbit (`avsat.periodic_orbits`).
"""

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from avsat import (
    CarFollowingModel,
    Saturation,
    frequency_response,
    match_candidates,
    oscillation_candidates,
    periodic_orbit_response,
    periodic_orbits,
)
from avsat.balance import _root_range, loop_coefficients, loop_gains, solve_balance
from avsat.didf import BIAS_AWARE, DESCRIBING, PLAIN, describing_rule, zero_mean_bias
from avsat.scenarios import default_model, misjudged_model

INF = math.inf
SPEED = dict(speed_limits=(0, 20), equilibrium_speed=18)   # v~ in [-18, 2] m/s

ASYMMETRIC = [Saturation(-4, 1), Saturation(-18, 2), Saturation(-1, 3),
              Saturation(-INF, 2), Saturation(-0.5, INF), Saturation(-1, 1.0001)]


def speed_model(**kwargs):
    """Default controller, speeds in [0, 20] m/s at v_e = 18 m/s."""
    return CarFollowingModel.from_speed_limits(1, 2, 1, **SPEED, **kwargs)


MODELS = {
    "speed": speed_model,
    "accel": lambda: CarFollowingModel(1, 2, 1, accel_limits=(-4, 1)),
    "both": lambda: speed_model(accel_limits=(-4, 1)),
    "truck_both": lambda: CarFollowingModel.from_speed_limits(
        1, 0.4, 0.4, accel_limits=(-4, 1), **SPEED),
}


def fourier(signal, t, omega):
    """(first-harmonic phasor X with x = Im(X e^{jwt}), mean) over one period."""
    period = 2 * np.pi / omega
    sine = np.trapezoid(signal * np.sin(omega * t), t) * 2 / period
    cosine = np.trapezoid(signal * np.cos(omega * t), t) * 2 / period
    return sine + 1j * cosine, np.trapezoid(signal, t) / period


# --------------------------------------------------------------------------
# the rules


@pytest.mark.parametrize("value", ["idf", "didf", "", None, 1])
def test_unknown_rule_is_a_value_error(value):
    with pytest.raises(ValueError,
                       match="describing must be one of 'df', 'bias_aware'"):
        describing_rule(value)
    with pytest.raises(ValueError, match="describing must be one of"):
        oscillation_candidates(default_model(accel=True), 1.0, 1.0, describing=value)


def test_rule_lookup():
    assert DESCRIBING == ("df", "bias_aware")
    assert describing_rule("df") is PLAIN
    assert describing_rule("bias_aware") is BIAS_AWARE
    assert describing_rule(BIAS_AWARE) is BIAS_AWARE


@pytest.mark.parametrize("sat", ASYMMETRIC, ids=repr)
def test_fast_zero_mean_bias_equals_the_bracketing_one(sat):
    rng = np.random.default_rng(5)
    A = np.concatenate([np.geomspace(1e-3, 1e4, 400) * sat.linear_amplitude,
                        rng.uniform(0, 60, 400)]).reshape(16, 50)
    bias = zero_mean_bias(sat, A)
    assert bias.shape == A.shape
    reference = np.asarray(sat.zero_mean_bias(A))
    np.testing.assert_allclose(bias, reference, rtol=0, atol=1e-11 * (A.max() + 1))
    dc = sat.dual_input_describing_function(bias, A).dc_output
    np.testing.assert_allclose(dc, 0.0, rtol=0, atol=1e-12 * (A.max() + 1))
    linear = A <= sat.linear_amplitude
    assert np.all(bias[linear] == 0.0)


def test_symmetric_rule_is_the_plain_rule():
    sat = Saturation(-3, 3)
    A = np.linspace(0, 40, 81)
    assert np.all(zero_mean_bias(sat, A) == 0.0)
    gain, bias = BIAS_AWARE.gain_and_bias(sat, A)
    assert np.all(bias == 0.0)
    np.testing.assert_array_equal(gain, sat.describing_function(A))
    np.testing.assert_array_equal(BIAS_AWARE.gain_derivative(sat, A),
                                  sat.describing_function_derivative(A))
    assert BIAS_AWARE.bounds(sat) == PLAIN.bounds(sat)
    assert BIAS_AWARE.breakpoints(sat) == PLAIN.breakpoints(sat)


@pytest.mark.parametrize("sat", ASYMMETRIC, ids=repr)
def test_gain_is_the_saturations_bias_aware_df(sat):
    A = np.geomspace(0.01, 1000, 300)
    gain, bias = BIAS_AWARE.gain_and_bias(sat, A)
    reference = sat.bias_aware_describing_function(A)
    np.testing.assert_allclose(gain, reference.gain, rtol=0, atol=1e-12)
    assert np.all(np.abs(bias - reference.bias) <= 1e-11 * A)


@pytest.mark.parametrize("sat", ASYMMETRIC, ids=repr)
def test_total_derivative_matches_finite_differences(sat):
    A = np.geomspace(1.01 * sat.linear_amplitude, 300 * sat.linear_amplitude, 60)
    step = 1e-6 * A
    numeric = (BIAS_AWARE.gain(sat, A + step)
               - BIAS_AWARE.gain(sat, A - step)) / (2 * step)
    np.testing.assert_allclose(BIAS_AWARE.gain_derivative(sat, A), numeric,
                               rtol=1e-5, atol=1e-12)
    below = np.linspace(0, sat.linear_amplitude, 5)
    assert np.all(BIAS_AWARE.gain_derivative(sat, below) == 0.0)


@pytest.mark.parametrize("sat", ASYMMETRIC, ids=repr)
def test_bounds_and_monotone_first_harmonic(sat):
    """N^b in (0, 1], A N^b <= Y and A N^b non-decreasing (used by the solver)."""
    n_inf, bound = BIAS_AWARE.bounds(sat)
    A = np.geomspace(1e-3, 1e6, 4000) * sat.linear_amplitude
    gain = BIAS_AWARE.gain(sat, A)
    assert n_inf == 0.0
    assert np.all((gain > 0) & (gain <= 1))
    harmonic = A * (gain - n_inf)
    assert np.all(harmonic <= bound * (1 + 1e-12))
    assert harmonic[-1] > 0.9 * bound      # and the bound is nearly reached
    assert np.all(np.diff(harmonic) >= -1e-9 * harmonic[1:])


@pytest.mark.parametrize("sat", [s for s in ASYMMETRIC
                                 if math.isfinite(s.lower) and math.isfinite(s.upper)],
                         ids=repr)
def test_second_breakpoint_is_where_the_far_limit_is_touched(sat):
    first, second = BIAS_AWARE.breakpoints(sat)
    assert first == sat.linear_amplitude < second
    bias = zero_mean_bias(sat, np.array([second]))[0]
    if sat.upper < -sat.lower:      # upper clips first, the bottom reaches lower
        touch = bias - second - sat.lower
    else:
        touch = bias + second - sat.upper
    assert abs(touch) < 1e-9 * second
    below, above = second * (1 - 1e-6), second * (1 + 1e-6)
    b_below, b_above = zero_mean_bias(sat, np.array([below, above]))
    assert BIAS_AWARE.regime(sat, below, b_below) in ("upper", "lower")
    assert BIAS_AWARE.regime(sat, above, b_above) == "both"


# --------------------------------------------------------------------------
# the derivation, checked on exact orbits


@pytest.mark.parametrize("name, hz, amplitude, bias_tolerance", [
    ("speed", 0.1, 20.0, 0.07),
    ("accel", 0.2, 10.0, 0.02),
    ("both", 0.15, 15.0, 0.04),
])
def test_zero_mean_biases_and_bias_aware_gains_on_exact_orbits(name, hz, amplitude,
                                                               bias_tolerance):
    model = MODELS[name]()
    omega = 2 * np.pi * hz
    orbit = next(o for o in periodic_orbits(model, omega, amplitude) if o.stable)
    t = np.linspace(0, 2 * np.pi / omega, 20001)
    sig = orbit.trajectory(t)
    accel_cmd, mean_cmd = fourier(sig["a_cmd"], t, omega)
    accel, mean_accel = fourier(sig["a"], t, omega)
    v_state, mean_state = fourier(sig["v_tilde"], t, omega)
    speed, mean_speed = fourier(sig["v"], t, omega)
    _, mean_position = fourier(sig["p"], t, omega)
    # the integrators: zero-mean saturated acceleration and speed
    assert abs(mean_accel) < 1e-7 and abs(mean_speed) < 1e-7
    # the controller's mean: mean a_cmd = -k1 mean p (mean v = 0)
    np.testing.assert_allclose(mean_cmd, -model.k1 * mean_position, rtol=0, atol=1e-7)
    for sat, harmonic_in, harmonic_out, mean_in in (
            (model.accel_saturation, accel_cmd, accel, mean_cmd),
            (model.velocity_saturation, v_state, speed, mean_state)):
        size = abs(harmonic_in)
        bias = zero_mean_bias(sat, np.array([size]))[0]
        # the measured bias is the zero-mean bias at the measured amplitude,
        # up to the waveform's higher harmonics
        assert abs(mean_in - bias) <= bias_tolerance * max(abs(bias), size)
        measured = abs(harmonic_out / harmonic_in)
        aware = BIAS_AWARE.gain(sat, np.array([size]))[0]
        plain = PLAIN.gain(sat, size)
        assert abs(measured - aware) <= 0.04 * measured
        if not sat.is_symmetric and size > sat.linear_amplitude:
            assert abs(measured - aware) < 0.1 * abs(measured - plain)


# --------------------------------------------------------------------------
# the balance with the bias-aware rule


def test_symmetric_limits_give_the_idf_result_on_a_grid():
    w = 2 * np.pi * np.linspace(0.02, 0.5, 25)
    r = np.linspace(0, 60, 13)
    for model in (default_model(accel=True, velocity=True), misjudged_model(),
                  default_model(accel=True, actuation_delay=0.3),
                  misjudged_model().replace(velocity_limits=(-INF, INF))):
        idf = frequency_response(model, w, r, method="idf")
        didf = frequency_response(model, w, r, method="didf")
        np.testing.assert_allclose(didf.complex, idf.complex, rtol=0, atol=1e-10)
        np.testing.assert_array_equal(didf.n_candidates, idf.n_candidates)
        np.testing.assert_array_equal(didf.n_stable, idf.n_stable)
        assert np.all(didf.accel_bias[np.isfinite(didf.accel_bias)] == 0.0)
        assert np.all(didf.position_offset[np.isfinite(didf.position_offset)] == 0.0)
        for row_i, row_d in zip(idf.candidates, didf.candidates, strict=True):
            for point_i, point_d in zip(row_i, row_d, strict=True):
                assert [c.stable for c in point_i] == [c.stable for c in point_d]
                np.testing.assert_allclose([c.accel_amplitude for c in point_d],
                                           [c.accel_amplitude for c in point_i],
                                           rtol=1e-10, atol=0)


@pytest.mark.parametrize("delay", [0.0, 0.3])
def test_linear_regime_gives_the_linear_response(delay):
    model = speed_model(accel_limits=(-4, 1), actuation_delay=delay)
    w = 2 * np.pi * np.linspace(0.05, 0.5, 10)
    resp = frequency_response(model, w, 0.05, method="didf")
    np.testing.assert_allclose(resp.complex, model.linear_frequency_response(w),
                               rtol=1e-10, atol=0)
    assert not resp.saturated.any()
    assert np.all(resp.velocity_bias == 0.0) and np.all(resp.accel_bias == 0.0)


def _bias_aware_residual(model, cand):
    """Relative residual of A (1 - Nd k1/w^2 + j Nd k3/w) = R (k1 + j w k2)."""
    w, r = cand.omega, cand.amplitude
    delay = np.exp(-1j * w * model.actuation_delay)
    gain = cand.accel_gain * cand.velocity_gain * delay
    lhs = cand.accel_phasor * (1 - gain * model.k1 / w**2 + 1j * gain * model.k3 / w)
    rhs = r * (model.k1 + 1j * w * model.k2)
    return abs(lhs - rhs) / abs(rhs)


@pytest.mark.parametrize("name", ["speed", "accel", "both", "truck_both"])
def test_candidates_balance_and_carry_zero_mean_biases(name):
    model = MODELS[name]()
    rng = np.random.default_rng(8)
    sat_a, sat_v = model.accel_saturation, model.velocity_saturation
    for _ in range(12):
        w = 2 * np.pi * rng.uniform(0.02, 0.5)
        r = 10 ** rng.uniform(-0.5, 2)
        cands = oscillation_candidates(model, w, r, describing="bias_aware")
        assert len(cands) % 2 == 1
        for cand in cands:
            assert cand.describing == "bias_aware"
            assert _bias_aware_residual(model, cand) < 1e-9
            n_a, b_v, n_v = loop_gains(model, w, cand.accel_amplitude,
                                       describing="bias_aware")
            np.testing.assert_allclose([cand.accel_gain, cand.velocity_amplitude,
                                        cand.velocity_gain], [n_a, b_v, n_v],
                                       rtol=1e-14, atol=0)
            for sat, bias, size in ((sat_a, cand.accel_bias, cand.accel_amplitude),
                                    (sat_v, cand.velocity_bias, b_v)):
                dc = sat.dual_input_describing_function(bias, size).dc_output
                assert abs(dc) <= 1e-12 * (size + abs(bias) + 1)
            assert cand.position_offset == pytest.approx(-cand.accel_bias / model.k1,
                                                         rel=1e-15, abs=0)
            v0, p0 = cand.initial_state
            np.testing.assert_allclose(
                [v0, p0], [cand.velocity_phasor.imag + cand.velocity_bias,
                           cand.position_phasor.imag + cand.position_offset],
                rtol=1e-15, atol=1e-15)


def test_regimes_are_those_of_the_biased_sinusoids():
    model = speed_model()
    (cand,) = oscillation_candidates(model, 2 * np.pi * 0.1, 20.0,
                                     describing="bias_aware")
    (plain,) = oscillation_candidates(model, 2 * np.pi * 0.1, 20.0)
    # the zero-mean sinusoid of the plain DF reaches both speed limits; the
    # biased one only the upper limit 2 m/s, as the exact orbit does
    assert plain.velocity_amplitude > 18.0 and plain.velocity_regime == "both"
    top = cand.velocity_bias + cand.velocity_amplitude
    bottom = cand.velocity_bias - cand.velocity_amplitude
    assert top > 2.0 and bottom > -18.0 and cand.velocity_regime == "upper"
    (orbit,) = periodic_orbits(model, 2 * np.pi * 0.1, 20.0)
    assert orbit.velocity_regime == "upper"


def _random_asymmetric_model(rng):
    def limits():
        lower, upper = -10 ** rng.uniform(-1, 1.3), 10 ** rng.uniform(-1, 1.3)
        kind = rng.integers(3)  # two-sided, upper only, lower only
        return ((lower, upper), (-INF, upper), (lower, INF))[kind]
    model = CarFollowingModel(10 ** rng.uniform(-1, 0.5), 10 ** rng.uniform(-1, 0.5),
                              rng.uniform(0, 2), accel_limits=limits(),
                              velocity_limits=limits())
    if rng.random() < 0.3:
        model = model.replace(actuation_delay=rng.uniform(0, 0.4))
    return model


def test_no_root_is_missed_and_none_lies_outside_the_proven_range():
    """Dense scan of g from a tenth of the lower bound to ten times the upper."""
    rng = np.random.default_rng(2025)
    for _ in range(8):
        model = _random_asymmetric_model(rng)
        w = 2 * np.pi * 10 ** rng.uniform(-2, -0.3, 6)
        r = 10 ** rng.uniform(-1, 2.5, 6)
        roots, unbounded, tangent = solve_balance(model, w, r, describing="bias_aware")
        c, q = loop_coefficients(model, w)
        lower, upper, _ = _root_range(model, w, r * np.abs(q), c, BIAS_AWARE)
        assert not unbounded.any() and np.all(np.isfinite(upper))
        for i in range(w.size):
            b = np.geomspace(lower[i] / 10, upper[i] * 10, 100_000)
            n_a, _, n_v = loop_gains(model, w[i], b, describing="bias_aware")
            g = b * np.abs(1 - n_a * n_v * c[i]) - r[i] * abs(q[i])
            crossings = np.flatnonzero(g[:-1] * g[1:] < 0)
            # a root in (b[k], b[k + 1]) must overlap the proven range
            assert np.all(b[crossings + 1] >= lower[i] * (1 - 1e-9))
            assert np.all(b[crossings] <= upper[i] * (1 + 1e-9))
            found = int(np.isfinite(roots[i]).sum())
            assert found == crossings.size or (found > crossings.size
                                               and tangent[i].any())


def test_grid_path_equals_scalar_path_and_executor():
    model = MODELS["both"]()
    w = 2 * np.pi * np.array([0.05, 0.1, 0.3])
    r = np.array([5.0, 20.0])
    grid = frequency_response(model, w, r, method="didf")
    for i, amplitude in enumerate(r):
        for j, omega in enumerate(w):
            scalar = oscillation_candidates(model, omega, amplitude,
                                            describing="bias_aware")
            assert scalar == grid.candidates[i][j]
    with ThreadPoolExecutor(2) as pool:
        fanned = frequency_response(model, w, r, method="didf", executor=pool,
                                    chunk_size=2)
    np.testing.assert_array_equal(fanned.complex, grid.complex)
    np.testing.assert_array_equal(fanned.velocity_bias, grid.velocity_bias)
    for name in ("accel_bias", "velocity_bias", "position_offset"):
        assert getattr(grid, name).shape == (2, 3) and name in grid.extra
    assert "accel_bias" not in frequency_response(model, w, r, method="idf").extra


# --------------------------------------------------------------------------
# validation against exact orbits

#: (setting, f [Hz], R [m], exact |F|, angle [deg], idf |F|, angle, didf |F|,
#: angle). The default controller (kd = 1, kv = 2, tau = 1) except
#: 'truck_both' (the seed's truck gains kd = 1, kv = 0.4, tau = 0.4).
#: 'speed': v in [0, 20] m/s at v_e = 18 m/s; 'accel': a in [-4, 1] m/s^2;
#: 'both': both. The last three rows are where 'didf' is worse (see below).
VALIDATION = [
    ("speed", 0.1, 10, 0.5453, -56.1, 0.8334, -26.5, 0.5871, -85.0),
    ("speed", 0.1, 20, 0.2966, -81.1, 0.8416, -29.5, 0.3031, -107.7),
    ("speed", 0.2, 10, 0.2833, -71.9, 0.6559, -45.6, 0.2893, -87.9),
    ("speed", 0.3, 5, 0.3484, -64.2, 0.5459, -52.5, 0.3573, -73.7),
    ("speed", 0.5, 10, 0.1147, -82.5, 0.3350, -69.3, 0.1151, -89.2),
    ("accel", 0.1, 10, 0.4510, -65.4, 0.7968, -59.2, 0.4694, -95.1),
    ("accel", 0.2, 5, 0.2302, -77.0, 0.3981, -78.0, 0.2331, -92.7),
    ("accel", 0.3, 2, 0.2454, -72.7, 0.4269, -66.6, 0.2490, -83.7),
    ("accel", 0.5, 2, 0.0927, -84.6, 0.1591, -85.4, 0.0929, -91.1),
    ("both", 0.05, 40, 0.2514, -103.8, 0.5036, -124.2, 0.2474, -136.5),
    ("both", 0.1, 10, 0.3896, -71.5, 0.5974, -84.0, 0.4028, -100.3),
    ("both", 0.1, 20, 0.1965, -95.6, 0.2999, -107.9, 0.2020, -114.8),
    ("both", 0.1, 40, 0.0983, -107.9, 0.1501, -118.4, 0.1011, -121.7),
    ("truck_both", 0.3, 2, 0.2174, -125.2, 0.2940, -122.3, 0.2168, -127.8),
    ("truck_both", 0.5, 5, 0.0360, -123.4, 0.0624, -122.9, 0.0360, -125.3),
    ("accel", 0.05, 20, 0.8271, -38.5, 0.9209, -15.2, 0.9454, -98.9),
    ("both", 0.05, 10, 0.8674, -21.5, 0.9142, -14.7, 0.9875, -95.9),
    ("both", 0.1, 5, 0.7073, -37.0, 0.8315, -25.9, 0.7858, -61.3),
]
#: Rows where the bias-aware result is farther from the exact orbit: low
#: frequency, where a_cmd is far from a biased sinusoid (its bias is
#: overestimated, e.g. 26.3 against 6.2 m/s^2 in the first of them).
DIDF_WORSE = {("accel", 0.05, 20), ("both", 0.05, 10), ("both", 0.1, 5)}


def _polar(response):
    return abs(response), math.degrees(math.atan2(response.imag, response.real))


@pytest.mark.parametrize("row", VALIDATION,
                         ids=lambda row: f"{row[0]}-{row[1]}Hz-{row[2]}m")
def test_didf_against_exact_orbits(row):
    name, hz, amplitude, *expected = row
    model, omega = MODELS[name](), 2 * np.pi * hz
    (idf,) = oscillation_candidates(model, omega, amplitude)
    (didf,) = oscillation_candidates(model, omega, amplitude, describing="bias_aware")
    (exact,) = [o for o in periodic_orbits(model, omega, amplitude) if o.stable]
    measured = [*_polar(exact.response), *_polar(idf.response), *_polar(didf.response)]
    np.testing.assert_allclose(measured[0::2], expected[0::2], rtol=0, atol=6e-5)
    np.testing.assert_allclose(measured[1::2], expected[1::2], rtol=0, atol=0.06)
    idf_error = abs(idf.response - exact.response)
    didf_error = abs(didf.response - exact.response)
    if (name, hz, amplitude) in DIDF_WORSE:
        assert didf_error > idf_error
    else:
        assert didf_error < idf_error
        # the magnitude is where the bias matters most
        assert abs(didf.magnitude - exact.magnitude) < 0.2 * abs(idf.magnitude
                                                                - exact.magnitude)


#: Jump-resonance cases with asymmetric limits: verdicts of the three
#: candidates (small, middle, large), and the exact orbits' Floquet verdicts.
THREE_CANDIDATES = [
    (lambda: CarFollowingModel(2, 0.5, 0.1, accel_limits=(-5, 3)), 0.08, 7.0),
    (lambda: misjudged_model().replace(velocity_limits=(-18, 2)), 0.06, 3.9),
    (lambda: misjudged_model().replace(accel_limits=(-1.5, 1)), 0.1, 2.2),
    # here holding the bias fixed (dN/dA at constant b) would label the
    # middle candidate stable and the large one unstable
    (lambda: CarFollowingModel(1, 0.4, 0.4, accel_limits=(-4, 1)), 0.04, 16.7),
    (lambda: CarFollowingModel(0.5, 0.3, 0.5, accel_limits=(-5, 3)), 0.06, 16.7),
]


@pytest.mark.parametrize("make, hz, amplitude", THREE_CANDIDATES)
def test_didf_verdicts_agree_with_floquet_on_jump_resonances(make, hz, amplitude):
    model, omega = make(), 2 * np.pi * hz
    cands = oscillation_candidates(model, omega, amplitude, describing="bias_aware")
    orbits = periodic_orbits(model, omega, amplitude, candidates=cands)
    assert [c.stable for c in cands] == [True, False, True]
    assert not any(c.marginal for c in cands)
    pairs = match_candidates(cands, orbits)
    assert [(o.stable, o.marginal) for _, o in pairs] == [(True, False), (False, False),
                                                          (True, False)]
    # the large stable one: |F| within 1 %, closer than the plain DF's
    (cand, orbit), (other, _) = pairs[2], match_candidates(
        oscillation_candidates(model, omega, amplitude), orbits)[2]
    assert abs(cand.magnitude / orbit.magnitude - 1) < 0.01
    assert abs(cand.magnitude - orbit.magnitude) < abs(other.magnitude
                                                       - orbit.magnitude)


@pytest.mark.slow
@pytest.mark.parametrize("name, idf_median, didf_median", [
    ("speed", 0.197, 0.016), ("accel", 0.022, 0.002), ("both", 0.022, 0.002)])
def test_didf_error_map_against_exact_orbits(name, idf_median, didf_median):
    """11 x 11 points of 0.1-0.5 Hz x R = 2-40 m (the README's summary)."""
    model = MODELS[name]()
    w = 2 * np.pi * np.linspace(0.1, 0.5, 11)
    r = np.linspace(2, 40, 11)
    exact = periodic_orbit_response(model, w, r, primary="smallest")
    idf = frequency_response(model, w, r, method="idf")
    didf = frequency_response(model, w, r, method="didf")
    ok = (exact.converged & ~exact.marginal & (exact.n_stable == 1)
          & (idf.n_stable == 1) & (didf.n_stable == 1)
          & (idf.saturated | didf.saturated))
    assert ok.sum() >= 110
    idf_error = np.abs(idf.complex - exact.complex)[ok]
    didf_error = np.abs(didf.complex - exact.complex)[ok]
    np.testing.assert_allclose([np.median(idf_error), np.median(didf_error)],
                               [idf_median, didf_median], rtol=0, atol=1e-3)
    assert np.mean(didf_error < idf_error) > 0.98
