"""Tests of avsat.fastsim: the batched RK4 behind the fast backend."""

import numpy as np
import pytest
from numpy.testing import assert_array_equal
from scipy.integrate import solve_ivp

from avsat import CarFollowingModel
from avsat.fastsim import (
    DELAY_STEPS,
    BatchIntegrator,
    default_max_step,
    steps_per_period,
)
from avsat.scenarios import default_model


def _run(model, omega, amplitude, n_steps, steps, **kwargs):
    run = BatchIntegrator(model, omega, amplitude, n_steps, **kwargs)
    for _ in range(steps):
        run.advance()
    return run


def _reference(model, omega, amplitude, t_end):
    """DOP853 at rtol 1e-12 on the same evaluate(), restarted at every switch."""
    def rhs(t, x):
        s = model.evaluate(amplitude * np.sin(omega * t),
                           amplitude * omega * np.cos(omega * t), x[0], x[1])
        return [s["d_v_tilde"], s["d_p"]]
    sol = solve_ivp(rhs, (0, t_end), [0.0, 0.0], method="DOP853", rtol=1e-13,
                    atol=1e-13, max_step=0.01)
    return sol.y[:, -1]


def test_steps_per_period_bounds_and_ladder():
    model = default_model(actuation_delay=0.25)
    omega = np.geomspace(0.05, 5, 40)
    counts = steps_per_period(model, omega, minimum=100, max_step=0.05)
    period = 2 * np.pi / omega
    assert np.all(counts >= 100)
    assert np.all(period / counts <= 0.05 * (1 + 1e-12))
    assert np.all(period / counts <= model.actuation_delay / DELAY_STEPS * (1 + 1e-12))
    assert np.all(counts % 8 == 0)
    assert np.all(np.diff(counts) <= 0)            # longer periods, more steps
    # A ladder of about four values per octave, not one value per frequency.
    assert len(np.unique(counts)) <= 4 * np.log2(counts.max() / counts.min()) + 2
    # A case's count depends on its own frequency only.
    assert_array_equal(steps_per_period(model, omega[::-1], minimum=100,
                                        max_step=0.05), counts[::-1])
    assert default_max_step(default_model()) == pytest.approx(0.2 / 2.618034,
                                                              rel=1e-6)


def test_rk4_is_fourth_order_without_switching():
    model = default_model()
    omega, amplitude = 0.7, 3.0
    errors = []
    for n in (32, 64, 128):
        run = _run(model, [omega], [amplitude], n, 2 * n)
        exact = _reference(model, omega, amplitude, 4 * np.pi / omega)
        errors.append(abs(run.p[0] - exact[1]))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 12) & (ratios < 20)), ratios


@pytest.mark.parametrize("model, omega, amplitude", [
    (default_model(accel=True), 2 * np.pi * 0.2, 20.0),
    (default_model(velocity=True), 2 * np.pi * 0.1, 40.0),
    (CarFollowingModel(1, 2, 1, accel_limits=(-4, 1), velocity_limits=(-18, 2)),
     2 * np.pi * 0.1, 20.0),
])
def test_steps_split_at_switches_keep_the_order(model, omega, amplitude):
    """Without the split a kink costs O(h^2); with it the error falls ~h^4."""
    period = 2 * np.pi / omega
    exact = _reference(model, omega, amplitude, 2 * period)
    scale = np.max(np.abs(exact))
    errors = []
    for n in (256, 1024):
        run = _run(model, [omega], [amplitude], n, 2 * n)
        assert run.splits >= 4                       # switches were crossed
        errors.append(np.max(np.abs([run.v_tilde[0] - exact[0],
                                     run.p[0] - exact[1]])) / scale)
    assert errors[0] < 3e-6
    assert errors[0] / errors[1] > 50


def test_case_does_not_depend_on_its_batch():
    model = CarFollowingModel(1, 2, 1, accel_limits=(-2, 3), velocity_limits=(-5, 4),
                              actuation_delay=0.2)
    omega = np.array([0.9, 0.5, 1.3])
    amplitude = np.array([12.0, 30.0, 4.0])
    alone = _run(model, omega[:1], amplitude[:1], 512, 300)
    batch = BatchIntegrator(model, omega, amplitude, 512)
    for k in range(300):
        if k == 150:
            batch.select(np.array([True, False, True]))
        batch.advance()
    assert batch.splits > 0
    assert alone.v_tilde[0] == batch.v_tilde[0] and alone.p[0] == batch.p[0]
    assert_array_equal(alone.sample()["a"], batch.sample()["a"][:1])


def test_right_hand_side_is_model_evaluate():
    class Spy(CarFollowingModel):
        calls = 0

        def evaluate(self, *args, **kwargs):
            type(self).calls += 1
            return super().evaluate(*args, **kwargs)

    spy = Spy(1, 2, 1, accel_limits=(-1, 1))
    _run(spy, [1.0], [10.0], 32, 32)
    assert Spy.calls >= 4 * 32


def test_exact_delay_with_history_starts_on_the_orbit():
    """Started on the linear steady state (state and history), it stays there."""
    model = default_model(actuation_delay=0.3)
    omega, amplitude = 0.8, 2.0
    F = model.linear_frequency_response(omega)
    p_phasor = F * amplitude
    # p = Im(P e^{jwt}); v = dp/dt; a_cmd = k1 (p_lead - p) + k2 v_lead + k3 v.
    v_phasor = 1j * omega * p_phasor
    a_phasor = (model.k1 * (amplitude - p_phasor) + model.k2 * 1j * omega * amplitude
                + model.k3 * v_phasor)
    n = steps_per_period(model, [omega])[0]
    run = BatchIntegrator(model, [omega], [amplitude], n, v_tilde=[v_phasor.imag],
                          p=[p_phasor.imag], accel_history=[a_phasor])
    worst = 0.0
    for _ in range(3 * n):
        run.advance()
        t = run.time[0]
        exact = (p_phasor * np.exp(1j * omega * t)).imag
        worst = max(worst, abs(run.p[0] - exact))
    assert worst <= 1e-8 * abs(p_phasor)


def test_delay_needs_steps_below_a_fifth_of_it():
    model = default_model(actuation_delay=0.05)
    n = steps_per_period(model, [0.1])[0]
    assert 2 * np.pi / 0.1 / n <= 0.05 / DELAY_STEPS
    with pytest.raises(ValueError, match="too few for actuation_delay"):
        BatchIntegrator(model, [0.1], [1.0], n // 2)


def test_delay_with_speed_limit_keeps_the_order():
    """Kinks of a_cmd (speed switches, t = delay) are not interpolated across."""
    model = CarFollowingModel(1, 2, 1, velocity_limits=(-8, 8), actuation_delay=0.2)
    omega, amplitude = 2 * np.pi * 0.2, 20.0
    finals = {}
    for n in (512, 1024, 2048):
        run = _run(model, [omega], [amplitude], n, 2 * n)
        assert run.splits > 4
        finals[n] = np.array([run.v_tilde[0], run.p[0]])
    scale = np.max(np.abs(finals[2048]))
    errors = [np.max(np.abs(finals[n] - finals[2048])) / scale for n in (512, 1024)]
    # (Without the kink bookkeeping the steady state at 0.1 Hz, R = 40 m, was
    # off by 3e-5 at 256 steps per period and still by 2e-6 at 2048.)
    assert errors[0] < 1e-6
    assert errors[0] / errors[1] > 1000
