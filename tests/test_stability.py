"""Tests of avsat.stability: incremental loci, verdicts, limit cycles."""

import math

import control as ct
import numpy as np
import pytest

from avsat import (
    CarFollowingModel,
    delay_margin,
    incremental_locus,
    limit_cycles,
    locus_plot,
    oscillation_candidates,
    winding_number,
)
from avsat.balance import loop_coefficients
from avsat.scenarios import default_model, misjudged_model
from avsat.stability import MARGINAL_TOLERANCE, candidate_verdicts, open_loop

INF = math.inf
#: The jump-resonance case of tests/test_balance.py: the seed's misjudged
#: truck at 0.1 Hz with a leader amplitude of 1.8 m.
JUMP_OMEGA = 2 * np.pi * 0.1
JUMP_AMPLITUDE = 1.8


def _circle_through(z):
    """Centre of the circle through three complex points."""
    a, b, c = z
    d = 2 * (a.real * (b.imag - c.imag) + b.real * (c.imag - a.imag)
             + c.real * (a.imag - b.imag))
    ux = ((abs(a)**2) * (b.imag - c.imag) + (abs(b)**2) * (c.imag - a.imag)
          + (abs(c)**2) * (a.imag - b.imag)) / d
    uy = ((abs(a)**2) * (c.real - b.real) + (abs(b)**2) * (a.real - c.real)
          + (abs(c)**2) * (b.real - a.real)) / d
    return ux + 1j * uy


@pytest.mark.parametrize("delay", [0.0, 0.3])
def test_unit_incremental_gain_closes_to_the_linear_response(delay):
    model = default_model(actuation_delay=delay)
    w = 2 * np.pi * np.linspace(0.01, 0.5, 30)
    t_o = open_loop(model, w, np.exp(-1j * w * delay))
    np.testing.assert_allclose(t_o / (1 + t_o), model.linear_frequency_response(w),
                               rtol=1e-12, atol=0)
    # the seed's printed inner gain (k3 - k2) does not close to T
    s = 1j * w
    printed = ((model.k1 + model.k2 * s) * np.exp(-s * delay)
               / (s * (s - (model.k3 - model.k2) * np.exp(-s * delay))))
    assert np.max(np.abs(printed / (1 + printed)
                         - model.linear_frequency_response(w))) > 0.1


def test_linear_candidate_locus_is_the_linear_loop():
    model = default_model(accel=True, velocity=True)
    w = 2 * np.pi * 0.2
    (cand,) = oscillation_candidates(model, w, 0.5)
    assert cand.accel_regime == "linear"
    locus = incremental_locus(model, cand)
    np.testing.assert_allclose(locus / (1 + locus), model.linear_frequency_response(w),
                               rtol=1e-12, atol=0)


@pytest.mark.parametrize("model", [
    default_model(accel=True),
    default_model(velocity=True),
    CarFollowingModel(1, 0.4, 0.4, accel_limits=(-1, 2), actuation_delay=0.2),
], ids=["accel", "velocity", "asymmetric accel, delay"])
def test_single_saturation_locus_is_a_circle(model):
    w = 2 * np.pi * 0.15
    (cand,) = oscillation_candidates(model, w, 60.0)
    assert (cand.accel_regime, cand.velocity_regime) != ("linear", "linear")
    locus = incremental_locus(model, cand, np.linspace(0, np.pi, 200))
    centre = _circle_through(locus[[0, 60, 130]])
    radius = np.abs(locus - centre)
    assert radius.max() > 1e-3  # a real circle, not a point
    np.testing.assert_allclose(radius, radius[0], rtol=1e-9, atol=0)
    # period pi in theta
    np.testing.assert_allclose(incremental_locus(model, cand, [0.3 + np.pi]),
                               incremental_locus(model, cand, [0.3]),
                               rtol=1e-12, atol=0)


def test_three_candidates_are_stable_unstable_stable():
    model = misjudged_model()
    cands = oscillation_candidates(model, JUMP_OMEGA, JUMP_AMPLITUDE)
    assert [c.stable for c in cands] == [True, False, True]
    assert [abs(c.winding_number) for c in cands] == [0, 1, 0]
    assert not any(c.marginal for c in cands)
    assert winding_number(1 + incremental_locus(model, cands[1])[:-1]) != 0


def _printed_winding(model, cand):
    """Winding number with the seed's printed theta_v = theta + angle N_a,inc - pi/2."""
    sat_a, sat_v = model.accel_saturation, model.velocity_saturation
    theta = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    accel_inc = sat_a.incremental_describing_function(cand.accel_amplitude, theta)
    velocity_inc = sat_v.incremental_describing_function(
        cand.velocity_amplitude, theta + np.angle(accel_inc) - np.pi / 2)
    return winding_number(1 + open_loop(model, cand.omega, accel_inc * velocity_inc))


def test_printed_speed_phase_labels_every_candidate_stable():
    # Both saturations active on the upper pair: only the corrected
    # theta_v finds the middle candidate unstable (docs/theory.md, "errata").
    model = misjudged_model().replace(velocity_limits=(-2.0, 2.0))
    cands = oscillation_candidates(model, 2 * np.pi * 0.07, 3.364)
    assert [c.velocity_regime for c in cands] == ["linear", "both", "both"]
    assert [c.stable for c in cands] == [True, False, True]
    assert [_printed_winding(model, c) for c in cands] == [0, 0, 0]


def _first_harmonic_gain(t, p, omega, amplitude, periods, samples):
    """|F| of p over each period (p = Im(P e^{jwt}), |F| = |P| / R)."""
    out = []
    for k in range(periods):
        part = slice(k * samples, (k + 1) * samples)
        out.append(abs(2 * np.mean(p[part] * np.exp(-1j * omega * t[part])))
                   / amplitude)
    return np.array(out)


def test_simulation_from_each_candidate_agrees_with_the_verdicts():
    """python-control simulation, independent of the IDF, from each orbit."""
    model = misjudged_model()
    w, r = JUMP_OMEGA, JUMP_AMPLITUDE
    cands = oscillation_candidates(model, w, r)
    system = model.nonlinear_system()
    period, periods, samples = 2 * np.pi / w, 6, 100
    t = np.linspace(0, periods * period, periods * samples + 1)
    leader = [r * np.sin(w * t), r * w * np.cos(w * t)]
    gains = []
    for cand in cands:
        resp = ct.input_output_response(
            system, t, leader, X0=list(cand.initial_state),
            solve_ivp_kwargs=dict(rtol=1e-8, atol=1e-10, max_step=period / 25))
        gains.append(_first_harmonic_gain(t, resp.outputs[0], w, r, periods, samples))
    low, middle, high = (c.magnitude for c in cands)
    # the linear candidate is exact: it stays on its orbit
    np.testing.assert_allclose(gains[0], low, rtol=1e-3, atol=0)
    # the saturated stable one stays near its (approximate) orbit
    np.testing.assert_allclose(gains[2], high, rtol=0.1, atol=0)
    # the unstable one leaves it, for the linear orbit
    assert abs(gains[1][-1] - middle) > 0.2 * middle
    np.testing.assert_allclose(gains[1][-1], low, rtol=1e-2, atol=0)


def test_winding_number_is_robust_and_marginal_is_flagged():
    t = np.linspace(0, 2 * np.pi, 7, endpoint=False)
    # coarse samples of a circle around 0 still wind once
    assert winding_number(2 * np.exp(1j * t)) == 1
    assert winding_number(2 * np.exp(-1j * t), point=0.5) == -1
    assert winding_number(np.exp(1j * t), point=3) == 0
    # candidates: verdicts on a locus that passes very near -1
    model = misjudged_model()
    cands = oscillation_candidates(model, JUMP_OMEGA, JUMP_AMPLITUDE)
    b = np.array([c.accel_amplitude for c in cands])
    verdicts = candidate_verdicts(model, np.full(3, JUMP_OMEGA), b,
                                  marginal_tolerance=10.0)
    assert verdicts["marginal"].all()
    assert list(verdicts["stable"]) == [True, False, True]
    assert MARGINAL_TOLERANCE == 1e-6


def test_linear_candidate_beyond_the_delay_margin_is_unstable():
    margin = delay_margin(default_model())
    for delay, expected in ((0.9 * margin, True), (1.1 * margin, False)):
        model = default_model(accel=True, actuation_delay=delay)
        poles = model.linear_system(pade_order=8).poles()
        assert (poles.real.max() < 0) == expected
        (cand, *_) = oscillation_candidates(model, 2 * np.pi * 0.05, 0.1)
        assert cand.accel_regime == "linear" and cand.stable == expected


# -- limit cycles -------------------------------------------------------------

@pytest.mark.parametrize("accel, velocity", [(False, False), (True, False),
                                             (False, True), (True, True)])
def test_no_limit_cycle_without_delay(accel, velocity):
    assert limit_cycles(default_model(accel=accel, velocity=velocity)) == []
    assert limit_cycles(misjudged_model()) == []


@pytest.mark.parametrize("model", [
    default_model(accel=True, actuation_delay=0.6),
    default_model(accel=True, velocity=True, actuation_delay=1.2),
    misjudged_model(actuation_delay=0.7),
])
def test_limit_cycles_close_the_unforced_balance(model):
    cycles = limit_cycles(model)
    assert cycles
    for cycle in cycles:
        c, _ = loop_coefficients(model, cycle.omega)
        assert abs(1 - cycle.describing_function * c) < 1e-12
        sat_a, sat_v = model.accel_saturation, model.velocity_saturation
        n = (sat_a.describing_function(cycle.accel_amplitude)
             * sat_v.describing_function(cycle.velocity_amplitude))
        np.testing.assert_allclose(n, cycle.describing_function, rtol=1e-10, atol=0)
        # the IDF locus passes through -1 at theta = pi/2 (a time shift)
        locus = open_loop(model, cycle.omega, n * np.exp(
            -1j * cycle.omega * model.actuation_delay))
        assert abs(1 + locus) < 1e-10


def test_limit_cycle_matches_python_control_describing_function_response():
    model = default_model(accel=True, actuation_delay=1.2)
    (cycle,) = limit_cycles(model)
    num, den = ct.pade(model.actuation_delay, 8)
    # python-control finds H(jw) N(A) = -1: H is the loop seen by sat_a
    loop = ct.tf(num, den) * ct.tf([-model.k3, model.k1], [1, 0, 0])
    resp = ct.describing_function_response(
        loop, model.accel_saturation, np.linspace(5.5, 60, 400),
        omega=np.linspace(0.3, 3, 3000))
    ((amplitude, omega),) = resp.intersections
    np.testing.assert_allclose([amplitude, omega],
                               [cycle.accel_amplitude, cycle.omega],
                               rtol=1e-6, atol=0)
    assert cycle.stable and cycle.growth_rate < 0


@pytest.mark.slow
def test_limit_cycle_is_reached_in_simulation():
    model = default_model(accel=True, actuation_delay=0.6)
    (cycle,) = limit_cycles(model)
    system = model.nonlinear_system(pade_order=6)
    period = 2 * np.pi / cycle.omega
    t = np.linspace(0, 20 * period, 2001)
    x0 = np.zeros(system.nstates)
    x0[1] = 0.5  # a small position offset; the linear loop is unstable
    resp = ct.input_output_response(
        system, t, np.zeros((2, t.size)), X0=x0,
        solve_ivp_kwargs=dict(rtol=1e-8, atol=1e-10, max_step=period / 40))
    a_cmd = resp.outputs[2][-100:]
    # the describing function is a first-harmonic approximation: a few percent
    np.testing.assert_allclose((a_cmd.max() - a_cmd.min()) / 2, cycle.accel_amplitude,
                               rtol=0.05, atol=0)


def test_no_balance_beyond_the_damping_delay():
    # d >= -k3/k1: the quasi-linear loop is unstable for every N, and the
    # cycle's frequency has gone to 0 (its amplitude to infinity)
    model = misjudged_model()
    d_zero = -model.k3 / model.k1
    assert delay_margin(model) < d_zero
    near = limit_cycles(model.replace(actuation_delay=0.99 * d_zero))
    assert near and near[0].omega < 0.25 and near[0].accel_amplitude > 20
    assert limit_cycles(model.replace(actuation_delay=d_zero)) == []


def test_limit_cycles_rejects_bad_range():
    with pytest.raises(ValueError, match="omega_max"):
        limit_cycles(default_model(actuation_delay=1.0), omega_max=-1.0)


def test_delay_margin_matches_the_pade_poles():
    for model in (default_model(), misjudged_model()):
        margin = delay_margin(model)
        for factor, stable in ((0.98, True), (1.02, False)):
            poles = model.replace(actuation_delay=factor * margin).linear_system(
                pade_order=10).poles()
            assert (poles.real.max() < 0) == stable


def test_locus_plot():
    model = misjudged_model()
    cands = oscillation_candidates(model, JUMP_OMEGA, JUMP_AMPLITUDE)
    cplt = locus_plot(model, cands[1])
    assert isinstance(cplt, ct.ControlPlot)
    assert "unstable" in cplt.axes[0, 0].get_title()
    line = cplt.lines[0, 0][0]
    np.testing.assert_allclose(line.get_xdata() + 1j * line.get_ydata(),
                               incremental_locus(model, cands[1]), rtol=1e-12, atol=0)


# -- the general view (added with the redesign on LoopView) -------------------

def test_winding_number_refuses_non_finite_samples():
    for bad in ([1, np.nan, 1j], [1, np.inf, -1]):
        with pytest.raises(ValueError, match="curve has non-finite samples"):
            winding_number(bad)


@pytest.mark.parametrize("model", [
    misjudged_model(), misjudged_model(actuation_delay=0.2),
    default_model(accel=True, velocity=True),
])
def test_seed_closed_form_equals_the_general_locus(model):
    cands = oscillation_candidates(model, JUMP_OMEGA, 30.0)
    theta = np.linspace(0, np.pi, 57)
    for cand in cands:
        sat_a, sat_v = model.accel_saturation, model.velocity_saturation
        accel_inc = sat_a.incremental_describing_function(cand.accel_amplitude, theta)
        velocity_inc = sat_v.incremental_describing_function(
            cand.velocity_amplitude, theta + np.angle(accel_inc))
        gain = accel_inc * velocity_inc * np.exp(-1j * cand.omega
                                                 * model.actuation_delay)
        np.testing.assert_allclose(incremental_locus(model, cand, theta),
                                   open_loop(model, cand.omega, gain),
                                   rtol=1e-10, atol=1e-12)


def test_huge_amplitudes_store_finite_verdicts():
    jerk = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
                             velocity_limits=(-6, 4), actuator_lag=0.5,
                             jerk_limits=(-3, 3))
    for model in (default_model(accel=True), misjudged_model(), jerk,
                  CarFollowingModel(1, 2, 1, accel_limits=(-5, 5),
                                    velocity_limits=(-10, 10), actuator_lag=0.3)):
        for cand in oscillation_candidates(model, 1.0, 1e9):
            assert cand.winding_number in (0, 1, -1)
            assert isinstance(cand.stable, bool)


def test_non_chain_loops_have_a_reduced_locus_and_limit_cycles():
    jerk = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
                             velocity_limits=(-6, 4), actuator_lag=0.5,
                             jerk_limits=(-3, 3))
    (cand, *_) = oscillation_candidates(jerk, 1.0, 5.0)
    locus = incremental_locus(jerk, cand)
    assert locus.shape == (361,) and abs(locus[0] - locus[-1]) < 1e-12
    assert (winding_number(1 + locus) != 0) == (cand.winding_number != 0)
    assert limit_cycles(jerk) == []


@pytest.mark.parametrize("delay", [0.0, 0.3, 0.5])
def test_reduced_locus_verdict_equals_the_determinant_verdict(delay):
    """On the jerk loop (not a chain) the locus reduced onto the acceleration
    saturation encircles -1 exactly when det_R(I - K) < 0."""
    jerk = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
                             actuator_lag=0.5, jerk_limits=(-2, 2),
                             actuation_delay=delay)
    cands = [cand for omega in np.linspace(0.2, 3.0, 15)
             for amplitude in (0.5, 2.0, 5.0, 10.0, 30.0, 100.0)
             for cand in oscillation_candidates(jerk, omega, amplitude)]
    theta = np.linspace(0, np.pi, 721)
    encircled = 0
    for cand in cands:
        locus = incremental_locus(jerk, cand, theta)
        # winding -1 (clockwise, like the chain's unstable loci) or 0
        assert winding_number(1 + locus) == -cand.winding_number
        assert np.min(np.abs(1 + locus)) > 1e-6
        encircled += cand.winding_number != 0
    assert encircled  # both verdicts occur in the grid
    assert len(cands) > encircled


def test_reduced_locus_is_the_circle_of_the_schur_complement():
    """z = 1 + locus: |z|'s extremes are |a| +- |b|, and |a|^2 - |b|^2 is
    det_R(I - K) / det M_oo (M_oo the jerk limit's own incremental loop)."""
    from avsat.didf import PLAIN
    from avsat.stability import incremental_matrix

    jerk = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
                             actuator_lag=0.5, jerk_limits=(-2, 2))
    (cand, *_) = oscillation_candidates(jerk, 1.0, 5.0)
    z = 1 + incremental_locus(jerk, cand, np.linspace(0, np.pi, 20001))
    matrix = incremental_matrix(jerk.view, np.array([cand.omega]),
                                np.array(cand.input_amplitudes)[None],
                                np.array(cand.input_phases)[None],
                                np.array(cand.gains)[None], PLAIN)[0]
    rest = matrix[np.ix_([1, 3], [1, 3])]
    big, small = np.abs(z).max(), np.abs(z).min()
    np.testing.assert_allclose(big * small,
                               abs(np.linalg.det(matrix) / np.linalg.det(rest)),
                               rtol=1e-6, atol=0)


def test_determinant_verdict_of_one_saturation_is_the_circle_test():
    """det_R(I - K) = |1 - G alpha|^2 - |G beta|^2 for m = 1."""
    from avsat.stability import incremental_matrix

    model = default_model(accel=True)
    (cand,) = oscillation_candidates(model, 2 * np.pi * 0.15, 60.0)
    view = model.view
    G = view.frequency_matrices([cand.omega]).yu[0, 0, 0]
    b, n = cand.input_amplitudes[0], cand.gains[0]
    beta = 0.5 * b * model.accel_saturation.describing_function_derivative(b)
    matrix = incremental_matrix(view, np.array([cand.omega]), np.array([[b]]),
                                np.array(cand.input_phases)[None, :],
                                np.array([[n]]))[0]
    np.testing.assert_allclose(np.linalg.det(matrix),
                               abs(1 - G * (n + beta))**2 - abs(G * beta)**2,
                               rtol=1e-12, atol=0)
    sigma = np.linalg.svd(matrix, compute_uv=False)[-1]
    theta = np.linspace(0, np.pi, 20001)
    np.testing.assert_allclose(
        sigma, np.min(np.abs(1 - G * (n + beta + beta * np.exp(-2j * theta)))),
        rtol=1e-6, atol=0)


def test_limit_cycles_of_a_lag_loop_close_its_balance():
    model = default_model(accel=True, actuation_delay=0.6).replace(actuator_lag=0.2)
    cycles = limit_cycles(model)
    assert cycles
    for cycle in cycles:
        c, _ = loop_coefficients(model, cycle.omega)
        assert abs(1 - cycle.describing_function * c) < 1e-12
