"""The unforced m-dimensional balance (avsat.cyclebalance) and limit_cycles on
loops whose saturations do not form a chain."""

import numpy as np
import pytest

import avsat
from avsat import CarFollowingModel, limit_cycles
from avsat.cyclebalance import unforced_roots
from avsat.scenarios import default_model, misjudged_model


def jerk_loop(actuation_delay=0.0, accel_limits=(-3, 2), jerk_limits=(-2, 2)):
    return CarFollowingModel(0.8, 1.0, 1.2, accel_limits=accel_limits,
                             actuator_lag=0.5, jerk_limits=jerk_limits,
                             actuation_delay=actuation_delay)


CHAIN_MODELS = [
    default_model(accel=True, actuation_delay=0.6),
    default_model(accel=True, actuation_delay=1.2),
    default_model(accel=True, velocity=True, actuation_delay=1.2),
    misjudged_model(actuation_delay=0.7),
    default_model(accel=True, actuation_delay=0.6).replace(actuator_lag=0.2),
]


@pytest.mark.parametrize("model", CHAIN_MODELS)
def test_general_solver_agrees_with_the_chain_solver(model):
    chain = limit_cycles(model)
    general = limit_cycles(model, method="general")
    assert chain and len(general) == len(chain)
    for a, b in zip(chain, general, strict=True):
        assert a.saturation_names == b.saturation_names
        np.testing.assert_allclose(b.omega, a.omega, rtol=1e-9, atol=0)
        np.testing.assert_allclose(b.input_amplitudes, a.input_amplitudes,
                                   rtol=1e-9, atol=0)
        np.testing.assert_allclose(b.gains, a.gains, rtol=1e-9, atol=0)
        np.testing.assert_allclose(b.input_phases, a.input_phases, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.accel_amplitude, a.accel_amplitude, rtol=1e-9,
                                   atol=0)
        np.testing.assert_allclose(b.position_amplitude, a.position_amplitude,
                                   rtol=1e-9, atol=0)
        np.testing.assert_allclose(b.describing_function, a.describing_function,
                                   rtol=1e-9, atol=0)
        assert a.stable == b.stable
        np.testing.assert_allclose(b.growth_rate, a.growth_rate, rtol=1e-9, atol=0)


@pytest.mark.parametrize("model", CHAIN_MODELS)
def test_chain_cycles_carry_the_phasors_of_their_balance(model):
    view = model.view
    for cycle in limit_cycles(model):
        Y = np.array(cycle.input_amplitudes) * np.exp(1j * np.array(cycle.input_phases))
        G = view.frequency_matrices([cycle.omega]).yu[0]
        residual = Y - G @ (np.array(cycle.gains) * Y)
        assert np.linalg.norm(residual) < 1e-12 * np.linalg.norm(Y)


def _closes_the_balance(model, cycle):
    view = model.view
    Y = np.array(cycle.input_amplitudes) * np.exp(1j * np.array(cycle.input_phases))
    n = [sat.describing_function(b) for sat, b in
         zip(view.saturation_objects, cycle.input_amplitudes, strict=True)]
    np.testing.assert_allclose(cycle.gains, n, rtol=1e-12, atol=0)
    G = view.frequency_matrices([cycle.omega]).yu[0]
    assert np.linalg.norm(Y - G @ (np.array(n) * Y)) < 1e-10 * np.linalg.norm(Y)
    assert abs(np.linalg.det(np.eye(view.m) - G * np.array(n))) < 1e-10
    linear = [sat.linear_amplitude for sat in view.saturation_objects]
    assert any(b > lin for b, lin in zip(cycle.input_amplitudes, linear, strict=True))


@pytest.mark.parametrize("delay", [0.5, 1.0])
def test_jerk_loop_cycle_closes_the_unforced_balance(delay):
    model = jerk_loop(delay)
    assert model.view.chain() is None
    (cycle,) = limit_cycles(model)
    assert cycle.saturation_names == ("accel_saturation", "jerk_saturation")
    _closes_the_balance(model, cycle)
    assert cycle.accel_amplitude == cycle.input_amplitudes[0]
    assert np.isnan(cycle.velocity_amplitude)
    np.testing.assert_allclose(cycle.describing_function, np.prod(cycle.gains),
                               rtol=1e-15, atol=0)
    assert cycle.stable and cycle.growth_rate < 0


def test_three_saturations():
    model = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
                              velocity_limits=(-6, 4), actuator_lag=0.5,
                              jerk_limits=(-3, 3), actuation_delay=0.5)
    (cycle,) = limit_cycles(model)
    assert len(cycle.input_amplitudes) == 3
    _closes_the_balance(model, cycle)
    assert cycle.velocity_amplitude == cycle.input_amplitudes[0]


def test_no_cycle_without_delay():
    model = jerk_loop()
    assert avsat.linear_stability(model).stable
    assert limit_cycles(model) == []


def test_a_finer_grid_finds_the_same_cycles():
    for delay in (0.45, 0.5, 1.0):
        view = jerk_loop(delay).view
        coarse = unforced_roots(view, divisions=12)
        fine = unforced_roots(view, divisions=48)
        assert len(coarse) == len(fine) == 1
        np.testing.assert_allclose(coarse[0].omega, fine[0].omega, rtol=1e-10,
                                   atol=0)
        np.testing.assert_allclose(coarse[0].amplitudes, fine[0].amplitudes,
                                   rtol=1e-10, atol=0)


def test_a_cycle_with_one_saturation_linear():
    # the jerk limit is not reached on this cycle: the general solver finds
    # it with the jerk amplitude in its linear range
    base = jerk_loop(accel_limits=(-3, 3), jerk_limits=(-4, 4))
    model = base.replace(actuation_delay=1.05 * avsat.delay_margin(base))
    (cycle,) = limit_cycles(model)
    _closes_the_balance(model, cycle)
    assert cycle.gains[1] == 1.0 and cycle.input_amplitudes[1] < 4
    assert cycle.gains[0] < 1


def test_method_is_checked():
    with pytest.raises(ValueError, match="do not form a chain"):
        limit_cycles(jerk_loop(0.5), method="chain")
    with pytest.raises(ValueError, match="method must be"):
        limit_cycles(jerk_loop(0.5), method="newton")
    with pytest.raises(ValueError, match="omega_max"):
        limit_cycles(jerk_loop(0.5), omega_max=0.0)


def _first_harmonic(time, signal, omega):
    return 2 * abs(np.mean(signal * np.exp(-1j * omega * time)))


@pytest.mark.slow
@pytest.mark.parametrize("jerk_limit", [3.8, 4.0])
def test_jerk_loop_cycle_is_reached_in_simulation(jerk_limit):
    base = jerk_loop(accel_limits=(-3, 3), jerk_limits=(-jerk_limit, jerk_limit))
    # beyond the delay margin the linear loop is unstable: a kick grows
    model = base.replace(actuation_delay=1.05 * avsat.delay_margin(base))
    (cycle,) = limit_cycles(model)
    period = 2 * np.pi / cycle.omega
    points = 64
    t = np.linspace(0, 80 * period, 80 * points + 1)
    resp = avsat.simulate_sinusoid(model, cycle.omega, 0.0, t,
                                   initial_state=[0.0, 0.5, 0.0])
    out = dict(zip(resp.output_labels, resp.outputs, strict=True))
    last = slice(-10 * points, None)
    a_cmd = out["a_cmd"][last] - out["a_cmd"][last].mean()
    rising = resp.time[last][1:][(a_cmd[:-1] < 0) & (a_cmd[1:] >= 0)]
    omega = 2 * np.pi / np.mean(np.diff(rising))
    amplitudes = [_first_harmonic(resp.time[last], out[name][last], omega)
                  for name in ("a_cmd", "j_cmd")]
    # the first harmonic is an approximation: a few percent with both limits
    # mildly reached (the jerk limit's input sees the clipped acceleration
    # through a static gain, unfiltered)
    np.testing.assert_allclose(omega, cycle.omega, rtol=0.04, atol=0)
    np.testing.assert_allclose(amplitudes, cycle.input_amplitudes, rtol=0.05, atol=0)


@pytest.mark.parametrize("model", [
    jerk_loop(0.5),
    CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2), velocity_limits=(-6, 4),
                      actuator_lag=0.5, jerk_limits=(-3, 3), actuation_delay=0.5),
])
def test_growth_rate_is_the_slope_of_the_quasi_linear_family(model):
    """Solve Y = G_yu(sigma + jw) diag N(B) Y with B_r held at (1 +- eps) of
    the cycle's (a generic root finder, no Jacobian): the central difference
    of sigma is the growth rate."""
    from scipy.optimize import fsolve

    view = model.view
    (root,) = unforced_roots(view)
    m, r = view.m, root.reference
    fixed = int(np.argmax(root.amplitudes / [s.linear_amplitude
                                              for s in view.saturation_objects]))
    others_b = [k for k in range(m) if k != r]
    others_phi = [k for k in range(m) if k != fixed]

    def residual(x, b_r):
        sigma, omega = x[0], x[1]
        B = np.empty(m)
        B[r] = b_r
        B[others_b] = x[2:2 + len(others_b)]
        phi = np.zeros(m)
        phi[others_phi] = x[2 + len(others_b):]
        Y = B * np.exp(1j * phi)
        n = np.array([sat.describing_function(b) for sat, b in
                      zip(view.saturation_objects, B, strict=True)])
        G = view.frequency_matrices(s=[sigma + 1j * omega]).yu[0]
        R = Y - G @ (n * Y)
        return np.concatenate([R.real, R.imag])

    start = np.concatenate([[0.0, root.omega], root.amplitudes[others_b],
                            root.phases[others_phi]])
    eps = 1e-4
    sigmas = []
    for sign in (1, -1):
        solution, _, ok, _ = fsolve(residual, start,
                                    args=(root.amplitudes[r] * (1 + sign * eps),),
                                    full_output=True, xtol=1e-13)
        assert ok == 1
        sigmas.append(solution[0])
    slope = (sigmas[0] - sigmas[1]) / (2 * eps * root.amplitudes[r])
    np.testing.assert_allclose(slope, root.growth_rate, rtol=1e-4, atol=0)
