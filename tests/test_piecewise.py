"""Tests of avsat.piecewise: exact mode-wise propagation of the saturated loop."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from avsat import CarFollowingModel
from avsat.piecewise import (
    LINEAR,
    STATE_P,
    STATE_V,
    UPPER,
    PiecewiseLinearLoop,
)
from avsat.scenarios import default_model

INF = math.inf


def _reference(model, omega, amplitude, x0, t_end):
    """scipy DOP853 on model.evaluate (the block table), tight tolerances."""
    def rhs(t, x):
        signals = model.evaluate(amplitude * np.sin(omega * t),
                                 amplitude * omega * np.cos(omega * t), x[0], x[1])
        return [signals["d_v_tilde"], signals["d_p"]]

    return solve_ivp(rhs, (0.0, t_end), x0, method="DOP853", rtol=1e-12,
                     atol=1e-12, dense_output=True)


MODELS = {
    "accel": default_model(accel=True),
    "velocity": default_model(velocity=True),
    "both": default_model(accel=True, velocity=True),
    "asymmetric": CarFollowingModel.from_speed_limits(
        1.0, 2.0, 1.0, speed_limits=(0, 20), equilibrium_speed=18,
        accel_limits=(-4, 1)),
    "truck": CarFollowingModel(1.0, 0.4, 0.4, accel_limits=(-1, 1),
                               velocity_limits=(-10, 10)),
}


@pytest.mark.parametrize("name, f_hz, amplitude, x0", [
    ("accel", 0.2, 20.0, (0.0, 0.0)),
    ("velocity", 0.1, 30.0, (2.0, -3.0)),
    ("both", 0.1, 40.0, (3.0, -5.0)),
    ("both", 0.45, 30.0, (0.0, 0.0)),
    ("asymmetric", 0.15, 15.0, (-1.0, 2.0)),
    ("truck", 0.05, 60.0, (0.0, 0.0)),
])
def test_propagation_matches_tight_integration(name, f_hz, amplitude, x0):
    model, omega = MODELS[name], 2 * np.pi * f_hz
    loop = PiecewiseLinearLoop(model, omega, periods=2)
    run = loop.propagate(x0, amplitude)
    assert len(run.segment_modes) > 1          # limits are reached
    reference = _reference(model, omega, amplitude, x0, loop.horizon)
    times = np.linspace(0, loop.horizon, 41)
    exact = loop.sample(run, times)[:, [STATE_V, STATE_P]]
    # DOP853 at rtol 1e-12 loses a few digits at every kink.
    assert_allclose(exact, reference.sol(times).T, rtol=0, atol=2e-8)
    assert_allclose(run.final_state[[STATE_V, STATE_P]], exact[-1], rtol=0,
                    atol=1e-12)


def test_linear_flow_is_the_matrix_exponential():
    model, omega, amplitude = default_model(), 1.3, 2.0
    loop = PiecewiseLinearLoop(model, omega)
    x0 = np.array([0.7, -1.1])
    run = loop.propagate(x0, amplitude)
    a = model.linear_system().A
    phi = expm(a * loop.horizon)
    assert_allclose(run.transition[:2, :2], phi, rtol=0, atol=1e-13)
    # Steady state from T(jw), plus the decaying homogeneous part.
    response = complex(model.linear_frequency_response(omega)) * amplitude
    steady = np.array([omega * response.real, response.imag])
    assert_allclose(run.final_state[:2], steady + phi @ (x0 - steady), rtol=0,
                    atol=1e-12)
    assert run.segment_modes == ((LINEAR, LINEAR),)


@pytest.mark.parametrize("name, f_hz, amplitude", [
    ("accel", 0.2, 20.0), ("both", 0.1, 40.0), ("asymmetric", 0.15, 15.0)])
def test_monodromy_is_product_of_mode_transitions(name, f_hz, amplitude):
    """Saltation is the identity: the transition matches finite differences."""
    model, omega = MODELS[name], 2 * np.pi * f_hz
    loop = PiecewiseLinearLoop(model, omega)
    x0 = np.array([1.0, -2.0])
    run = loop.propagate(x0, amplitude)
    step = 1e-6
    columns = []
    for i in range(2):
        dx = np.zeros(2)
        dx[i] = step
        plus = loop.propagate(x0 + dx, amplitude).final_state[:2]
        minus = loop.propagate(x0 - dx, amplitude).final_state[:2]
        columns.append((plus - minus) / (2 * step))
    assert_allclose(run.transition[:2, :2], np.column_stack(columns), rtol=0,
                    atol=1e-7)
    # Liouville: only the fully linear mode has a nonzero trace (k3).
    linear_time = sum(
        end - start for start, end, modes in zip(
            run.segment_starts, [*run.segment_starts[1:], loop.horizon],
            run.segment_modes, strict=True) if modes == (LINEAR, LINEAR))
    assert_allclose(np.linalg.det(run.transition[:2, :2]),
                    math.exp(model.k3 * linear_time), rtol=1e-11, atol=0)


def test_switches_sit_on_the_switching_surfaces():
    model, omega, amplitude = MODELS["both"], 2 * np.pi * 0.1, 40.0
    loop = PiecewiseLinearLoop(model, omega)
    run = loop.propagate([3.0, -5.0], amplitude)
    for before, after, state in zip(run.segment_modes[:-1], run.segment_modes[1:],
                                    run.segment_states[1:], strict=True):
        changed = [i for i in range(2) if before[i] != after[i]]
        assert len(changed) == 1
        if changed[0] == 0:     # acceleration saturation
            signal = loop.accel_command_row(after[1]) @ state
            limit = 5.0
        else:
            signal = state[STATE_V]
            limit = 10.0
        assert_allclose(abs(signal), limit, rtol=0, atol=1e-9)


def test_grazing_excursion_inside_one_grid_interval():
    """A switching function that barely crosses a limit is still caught."""
    model, omega, amplitude = default_model(), 2 * np.pi * 0.2, 10.0
    response = complex(model.linear_frequency_response(omega)) * amplitude
    steady = np.array([omega * response.real, response.imag])
    phasor = ((model.k1 + 1j * omega * model.k2) * amplitude
              + (-model.k1 + 1j * omega * model.k3) * response)
    peak = abs(phasor)               # amplitude of a_cmd on the linear orbit
    finals = {}
    for factor in (1 + 1e-8, 1.0, 1 - 1e-8):
        clipped = model.replace(accel_limits=(-peak * factor, peak * factor))
        loop = PiecewiseLinearLoop(clipped, omega)
        run = loop.propagate(steady, amplitude)
        finals[factor] = (run.final_state[:2], len(run.segment_modes))
    assert finals[1 + 1e-8][1] == 1
    # Two excursions beyond the limits, each shorter than a grid interval.
    assert finals[1 - 1e-8][1] == 5
    for factor in finals:
        assert_allclose(finals[factor][0], steady, rtol=0, atol=1e-9)


def test_delay_is_refused():
    with pytest.raises(NotImplementedError, match="actuation_delay"):
        PiecewiseLinearLoop(default_model(accel=True, actuation_delay=0.2), 1.0)


@pytest.mark.parametrize("omega", [0.0, -1.0, INF, math.nan])
def test_bad_omega(omega):
    with pytest.raises(ValueError, match="omega must be finite and > 0"):
        PiecewiseLinearLoop(default_model(), omega)


# --------------------------------------------------------------------------
# any loop: modes from view.mode_system


def _lagged(**options):
    return CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2), actuator_lag=0.5,
                             **options)


def _view_reference(loop, omega, amplitude, x0, t_end):
    """DOP853 (rtol 1e-12) on loop.view.evaluate, in one piece (kinks and all)."""
    view = loop.view

    def rhs(t, x):
        s = amplitude * np.sin(omega * t)
        lead = [s, amplitude * omega * np.cos(omega * t), -omega**2 * s]
        return view.evaluate(x, lead)["dx"]

    return solve_ivp(rhs, (0.0, t_end), x0, method="DOP853", rtol=1e-12,
                     atol=1e-12, dense_output=True)


LOOPS = {
    "lag": (_lagged(), 0.1, 10.0, (0.0, 0.0, 0.0)),
    "lag, speed": (_lagged(velocity_limits=(-6, 4)), 0.1, 10.0, (1.0, -2.0, 0.5)),
    "lag, jerk, feed-forward": (_lagged(jerk_limits=(-3, 3), feedforward_gain=0.3,
                                        velocity_limits=(-6, 4)), 0.1, 10.0,
                                (0.0, 0.0, 0.0)),
}


@pytest.mark.parametrize("name", sorted(LOOPS))
def test_three_state_propagation_matches_tight_integration(name):
    model, f_hz, amplitude, x0 = LOOPS[name]
    omega = 2 * np.pi * f_hz
    loop = PiecewiseLinearLoop(model, omega)
    run = loop.propagate(x0, amplitude)
    assert len(run.segment_modes) > 2
    reference = _view_reference(model, omega, amplitude, x0, loop.horizon)
    times = np.linspace(0, loop.horizon, 41)
    exact = loop.sample(run, times)[:, :3]
    assert_allclose(exact, reference.sol(times).T, rtol=0, atol=1e-7)
    assert_allclose(run.final_state[:3], exact[-1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(LOOPS))
def test_three_state_monodromy_and_liouville(name):
    """Saltation is the identity on any loop: the transition matches finite
    differences, and det = exp(integral of the mode's trace)."""
    model, f_hz, amplitude, x0 = LOOPS[name]
    loop = PiecewiseLinearLoop(model, 2 * np.pi * f_hz)
    x0 = np.add(x0, [0.3, -0.2, 0.1])
    run = loop.propagate(x0, amplitude)
    step = 1e-6
    columns = []
    for i in range(3):
        dx = np.zeros(3)
        dx[i] = step
        plus = loop.propagate(x0 + dx, amplitude).final_state[:3]
        minus = loop.propagate(x0 - dx, amplitude).final_state[:3]
        columns.append((plus - minus) / (2 * step))
    assert_allclose(run.transition[:3, :3], np.column_stack(columns), rtol=0,
                    atol=1e-6)
    ends = [*run.segment_starts[1:], loop.horizon]
    exponent = sum((end - start) * np.trace(loop.mode_system(key)["A"])
                   for start, end, key in zip(run.segment_starts, ends,
                                              run.segment_modes, strict=True))
    assert_allclose(np.linalg.det(run.transition[:3, :3]), math.exp(exponent),
                    rtol=1e-10, atol=0)


def test_switches_of_a_jerk_loop_sit_on_the_switching_surfaces():
    model, f_hz, amplitude, x0 = LOOPS["lag, jerk, feed-forward"]
    loop = PiecewiseLinearLoop(model, 2 * np.pi * f_hz)
    run = loop.propagate(x0, amplitude)
    names = loop.saturation_names
    assert names == ("accel_saturation", "velocity_saturation", "jerk_saturation")
    inputs = {b.name: b.input for b in model.saturation_blocks}
    saturations = dict(zip(names, loop.saturations, strict=True))
    changed_saturations = set()
    for before, after, state in zip(run.segment_modes[:-1], run.segment_modes[1:],
                                    run.segment_states[1:], strict=True):
        (changed,) = [i for i in range(3) if before[i] != after[i]]
        changed_saturations.add(names[changed])
        (row,) = loop.signal_rows(after, (inputs[names[changed]],))
        sat = saturations[names[changed]]
        limit = sat.upper if UPPER in (before[changed], after[changed]) else sat.lower
        assert_allclose(row @ state, limit, rtol=0, atol=1e-9)
    assert changed_saturations == set(names)


def test_modes_are_built_when_reached_and_one_sided_limits_have_two():
    model = CarFollowingModel(1.0, 2.0, 1.0, accel_limits=(-INF, 1.0),
                              velocity_limits=(-5.0, 5.0))
    loop = PiecewiseLinearLoop(model, 1.0)
    assert loop.saturation_names == ("accel_saturation", "velocity_saturation")
    assert len(loop.reachable_modes()) == 2 * 3
    run = loop.propagate([0.0, 0.0], 20.0)
    assert set(loop._modes) == set(run.segment_modes)
    assert all(key[0] != 0 for key in run.segment_modes)   # no lower accel limit


def test_a_composed_loop_with_a_delay_is_refused():
    import control as ct

    import avsat

    loop = avsat.SaturatedLoop([
        ct.ss([], [], [], [[1.0, 2.0, -1.0, -3.0]],
              inputs=["p_lead", "v_lead", "p", "v"], outputs=["a_cmd"],
              name="controller"),
        avsat.DelayBlock(0.2, "a_cmd", "a_late", name="delay"),
        avsat.SaturationBlock(avsat.Saturation(-1, 1), "a_late", "a"),
        ct.tf([1], [1, 0], inputs="a", outputs="v", name="speed"),
        ct.tf([1], [1, 0], inputs="v", outputs="p", name="position"),
    ])
    with pytest.raises(NotImplementedError, match="delay"):
        PiecewiseLinearLoop(loop, 1.0)
