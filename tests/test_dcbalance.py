"""Tests of avsat.dcbalance: the coupled DC balance of the bias-aware balance.

The ground truth is the DC system itself (its residual) and the exact
periodic orbits (`avsat.periodic_orbits`) of jerk-limited loops, where the
integrators do not force the mean of the acceleration saturation's output
to zero.
"""

import numpy as np
import pytest

from avsat import (
    CarFollowingModel,
    frequency_response,
    oscillation_candidates,
    periodic_orbits,
)
from avsat.dcbalance import (
    CoupledBiases,
    _coupling,
    coupled_biases,
    dc_structure,
    forced_zero_means,
)
from avsat.didf import BIAS_AWARE, dual_input_partials, zero_mean_bias
from avsat.stability import incremental_matrix

LAG = 0.5


def jerk_model(jerk_limits=(-2, 2), **kwargs):
    """The brief's jerk-limited loop (accel in [-3, 2] m/s^2, tau_a = 0.5 s)."""
    return CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2), actuator_lag=LAG,
                             jerk_limits=jerk_limits, **kwargs)


def fourier(signal, t, omega):
    """(first-harmonic phasor X with x = Im(X e^{jwt}), mean) over one period."""
    period = 2 * np.pi / omega
    sine = np.trapezoid(signal * np.sin(omega * t), t) * 2 / period
    cosine = np.trapezoid(signal * np.cos(omega * t), t) * 2 / period
    return sine + 1j * cosine, np.trapezoid(signal, t) / period


def test_jerk_loop_couples_the_acceleration_mean_to_the_jerk_bias():
    view = jerk_model().view
    assert view.saturation_names == ("accel_saturation", "jerk_saturation")
    assert not forced_zero_means(view)
    dc = dc_structure(view)
    # mean sat_a(a_cmd) = tau_a mean j_cmd; mean sat_j = 0 (a' = j)
    np.testing.assert_allclose(dc["T"], [[0.0, LAG], [0.0, 0.0]], rtol=0, atol=1e-14)
    assert dc["unique"]


def test_forced_loops_have_no_coupling_and_the_solver_gives_zero_mean_biases():
    model = CarFollowingModel(1, 0.4, 0.4, accel_limits=(-4, 1), actuator_lag=0.3,
                              velocity_limits=(-6, 3))
    assert forced_zero_means(model.view)
    assert not np.any(dc_structure(model.view)["T"])
    rng = np.random.default_rng(1)
    B = rng.uniform(0, 20, size=(200, 2))
    solution = CoupledBiases(model.view).solve(B)
    assert solution.solved.all()
    for i, sat in enumerate(model.view.saturation_objects):
        np.testing.assert_allclose(solution.biases[:, i], zero_mean_bias(sat, B[:, i]),
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(solution.gains[:, i], BIAS_AWARE.gain(sat, B[:, i]),
                                   rtol=1e-12, atol=1e-12)


def test_symmetric_jerk_limits_give_the_zero_mean_rule():
    # b_j = 0 zeroes the symmetric jerk saturation's mean, so mean sat_a = 0
    view = jerk_model((-2, 2)).view
    B = np.random.default_rng(2).uniform(0, 15, size=(300, 2))
    solution = coupled_biases(view).solve(B)
    assert solution.solved.all()
    sat_a = view.saturation_objects[0]
    np.testing.assert_allclose(solution.biases[:, 0], zero_mean_bias(sat_a, B[:, 0]),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(solution.biases[:, 1], 0.0)
    np.testing.assert_allclose(solution.gains[:, 0], BIAS_AWARE.gain(sat_a, B[:, 0]),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("jerk_limits", [(-4, 1.5), (-1.5, 4)])
def test_dc_balance_holds_at_the_candidates(jerk_limits):
    model = jerk_model(jerk_limits, velocity_limits=(-6, 4))
    view = model.view
    dc = dc_structure(view)
    sat = view.saturation_slice
    count = 0
    for hz, amplitude in ((0.1, 20.0), (0.2, 3.0), (0.3, 8.0)):
        for cand in oscillation_candidates(model, 2 * np.pi * hz, amplitude,
                                           describing="bias_aware"):
            b, B = np.asarray(cand.input_biases), np.asarray(cand.input_amplitudes)
            x0 = np.asarray(cand.state_offsets)
            U0 = np.array([dual_input_partials(s, b[i], B[i])[0]
                           for i, s in enumerate(view.saturation_objects)])
            scale = 1 + np.abs(b).max() + np.abs(x0).max()
            # A_bar x0 + B_bar U0 = 0 and b = C_y x0 + D_yu U0 (no delays here)
            assert np.abs(dc["A"] @ x0 + dc["Bu"] @ U0).max() <= 1e-12 * scale
            np.testing.assert_allclose(view.C_y @ x0 + view.D_y[:, sat] @ U0, b,
                                       rtol=0, atol=1e-12 * scale)
            count += 1
    assert count >= 3


def test_gain_jacobian_matches_finite_differences():
    coupled = coupled_biases(jerk_model((-4, 1.5)).view)
    rng = np.random.default_rng(3)
    B = rng.uniform(1, 6, size=(40, 2))
    solution = coupled.solve(B)
    B, jacobian = B[solution.solved], solution.jacobian[solution.solved]
    assert B.shape[0] >= 20
    assert np.abs(jacobian[:, 0, 1]).max() > 1e-3      # the coupling is there
    h = 1e-6
    for j in range(2):
        step = np.zeros(2)
        step[j] = h
        upper, lower = coupled.solve(B + step).gains, coupled.solve(B - step).gains
        numeric = (upper - lower) / (2 * h)
        np.testing.assert_allclose(jacobian[:, :, j], numeric, rtol=1e-5, atol=1e-7)


def test_amplitudes_without_a_dc_balance_are_flagged():
    view = jerk_model((-4, 1.5)).view
    sat_a, sat_j = view.saturation_objects
    B_j = np.array([1.0, 3.0, 10.0, 50.0])
    # the balance needs mean sat_a = tau_a b_j inside (-3, 2) m/s^2
    needed = LAG * zero_mean_bias(sat_j, B_j)
    solution = coupled_biases(view).solve(np.stack([np.full(4, 2.0), B_j], axis=1))
    possible = (needed > sat_a.lower) & (needed < sat_a.upper)
    assert possible.any() and not possible.all()
    np.testing.assert_array_equal(solution.solved, possible)
    assert np.isnan(solution.gains[~possible]).all()
    assert (solution.residual[possible] <= 1e-12).all()


def test_refuses_dc_balances_that_do_not_fix_unique_biases():
    one = np.ones((1, 1))
    # x' = -x + u, b = 0.5 x: positive DC feedback, T = 2, -T not P0
    positive = _coupling(-one, one, 0.5 * one, 0 * one, 1, 1, 1e-10)
    assert positive["T"] is not None and not positive["unique"]
    negative = _coupling(-one, one, -0.5 * one, 0 * one, 1, 1, 1e-10)
    assert negative["unique"]
    # x' = u, b = 0: the bias is left free by the DC balance
    free = _coupling(0 * one, one, 0 * one, 0 * one, 1, 1, 1e-10)
    assert free["T"] is None and "degrees of freedom" in free["reason"]


def test_incremental_matrix_with_a_diagonal_jacobian_is_the_rules():
    model = CarFollowingModel(1, 0.4, 0.4, accel_limits=(-4, 1), actuator_lag=0.3,
                              velocity_limits=(-6, 3))
    view = model.view
    rng = np.random.default_rng(4)
    M = 50
    omega = rng.uniform(0.2, 3, M)
    amplitudes = rng.uniform(0.5, 20, (M, 2))
    phases = rng.uniform(-np.pi, np.pi, (M, 2))
    gains = np.stack([BIAS_AWARE.gain(s, amplitudes[:, i])
                      for i, s in enumerate(view.saturation_objects)], axis=1)
    slopes = np.stack([BIAS_AWARE.gain_derivative(s, amplitudes[:, i])
                       for i, s in enumerate(view.saturation_objects)], axis=1)
    diagonal = slopes[:, :, None] * np.eye(2)
    plain = incremental_matrix(view, omega, amplitudes, phases, gains, BIAS_AWARE)
    coupled = incremental_matrix(view, omega, amplitudes, phases, gains, BIAS_AWARE,
                                 gain_jacobian=diagonal)
    np.testing.assert_allclose(coupled, plain, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------
# against exact orbits

# (jerk limits, f [Hz], R [m], tolerance on |F| relative, on the means of
# j_cmd and a_cmd relative): points where the jerk limit dominates and the
# inputs are close to biased sinusoids. At 0.1 Hz the acceleration command is
# far from one and its bias is off by more than its size (README).
ORBIT_POINTS = [
    ((-1.5, 4), 0.2, 3.0, 0.01, 0.08, 0.12),
    ((-1.5, 4), 0.3, 3.0, 0.04, 0.15, 0.20),
    ((-4, 1.5), 0.3, 8.0, 0.13, 0.06, 0.04),
]


@pytest.mark.parametrize("jerk_limits, hz, amplitude, f_tol, j_tol, a_tol",
                         ORBIT_POINTS)
def test_didf_against_exact_orbits_on_jerk_loops(jerk_limits, hz, amplitude, f_tol,
                                                 j_tol, a_tol):
    model = jerk_model(jerk_limits)
    omega = 2 * np.pi * hz
    didf = frequency_response(model, omega, amplitude, method="didf")
    idf = frequency_response(model, omega, amplitude, method="idf")
    orbit = next(o for o in periodic_orbits(model, omega, amplitude) if o.stable)
    t = np.linspace(0, 2 * np.pi / omega, 20001)
    sig = orbit.trajectory(t)
    mean_cmd = fourier(sig["a_cmd"], t, omega)[1]
    mean_jerk = fourier(sig["j_cmd"], t, omega)[1]
    mean_sat = fourier(sig["a_sat"], t, omega)[1]
    # what the DC balance says, exactly on the orbit: mean sat_a = tau_a mean j_cmd
    np.testing.assert_allclose(mean_sat, LAG * mean_jerk, rtol=1e-6, atol=1e-9)
    assert abs(mean_sat) > 0.5
    exact = abs(orbit.response)
    magnitude = didf.magnitude[0]
    assert abs(magnitude - exact) <= f_tol * exact
    assert abs(magnitude - exact) < abs(idf.magnitude[0] - exact)
    cand = next(c for c in didf.candidates[0] if c.stable)
    b_a, b_j = cand.input_biases
    assert abs(b_j - mean_jerk) <= j_tol * abs(mean_jerk)
    assert abs(b_a - mean_cmd) <= a_tol * abs(mean_cmd)
    assert didf.accel_bias[0] == b_a
