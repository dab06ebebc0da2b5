"""Tests of avsat.model: CarFollowingModel, one definition for every consumer."""

import math

import control as ct
import numpy as np
import pytest

from avsat import CarFollowingModel, Saturation
from avsat.scenarios import default_model

INF = math.inf


@pytest.mark.parametrize("args, kwargs, message", [
    ((0, 2, 1), {}, "kd must be > 0"),
    ((-1, 2, 1), {}, "kd must be > 0"),
    ((INF, 2, 1), {}, "kd must be finite"),
    ((math.nan, 2, 1), {}, "kd must be finite"),
    ((1, 0, 1), {}, "kv must be > 0"),
    ((1, "x", 1), {}, "kv must be a real number"),
    ((1, 2, -0.1), {}, "time_gap must be >= 0"),
    ((1, 2, INF), {}, "time_gap must be finite"),
    ((1, 2, 1), {"actuation_delay": -1}, "actuation_delay must be >= 0"),
    ((1, 2, 1), {"actuation_delay": INF}, "actuation_delay must be finite"),
    ((1, 2, 1), {"accel_limits": (1, 2)}, "accel_limits: lower must be < 0"),
    ((1, 2, 1), {"accel_limits": (-1, 0)}, "accel_limits: upper must be > 0"),
    ((1, 2, 1), {"accel_limits": 5}, "accel_limits must be a pair"),
    ((1, 2, 1), {"velocity_limits": (-1, math.nan)},
     "velocity_limits: upper must not be NaN"),
    ((1, 2, 1), {"velocity_limits": (-1, 2, 3)}, "velocity_limits must be a pair"),
    ((1, 2, 1), {"name": 3}, "name must be a string"),
])
def test_bad_parameters(args, kwargs, message):
    with pytest.raises(ValueError, match=message):
        CarFollowingModel(*args, **kwargs)


def test_unknown_keyword_is_type_error():
    with pytest.raises(TypeError):
        CarFollowingModel(1, 2, 1, accel_limit=(-1, 1))
    with pytest.raises(TypeError):
        CarFollowingModel(1, 2, 1).replace(foo=1)


@pytest.mark.parametrize("speed_limits, v_e, message", [
    ((0, 20), 0, "equilibrium_speed must lie strictly inside"),
    ((0, 20), 20, "equilibrium_speed must lie strictly inside"),
    ((0, 20), 25, "equilibrium_speed must lie strictly inside"),
    ((0, INF), INF, "equilibrium_speed must be finite"),
    ((0, 20), math.nan, "equilibrium_speed must be finite"),
    ((0, 20), "abc", "equilibrium_speed must be a real number"),
    ((0, 20), None, "equilibrium_speed must be a real number"),
    ((0, 20), [1], "equilibrium_speed must be a real number"),
    (5, 10, "speed_limits must be a pair"),
    ((0, 20, 30), 10, "speed_limits must be a pair"),
    (("a", 20), 10, "speed_limits must be a pair"),
    ((math.nan, 20), 10, "speed_limits must not be NaN"),
    ((0, math.nan), 10, "speed_limits must not be NaN"),
    ((5, 3), 4, r"speed_limits must have v_min < v_max"),
    ((5, 5), 5, r"speed_limits must have v_min < v_max"),
])
def test_from_speed_limits_rejects(speed_limits, v_e, message):
    with pytest.raises(ValueError, match=message):
        CarFollowingModel.from_speed_limits(1, 2, 1, speed_limits=speed_limits,
                                            equilibrium_speed=v_e)


def test_from_speed_limits_and_gains():
    m = CarFollowingModel.from_speed_limits(
        1, 0.4, 0.4, speed_limits=(0, 20), equilibrium_speed=10,
        accel_limits=(-1, 1))
    assert m.velocity_saturation == Saturation(-10, 10)
    assert m.accel_saturation == Saturation(-1, 1)
    assert (m.k1, m.k2) == (1.0, 0.4)
    assert m.k3 == pytest.approx(-0.8, abs=1e-15)
    m = CarFollowingModel(1, 2, 0)
    assert m.k3 == -2.0
    free = CarFollowingModel(1, 2, 1)
    assert not free.accel_saturation.is_bounded
    assert not free.velocity_saturation.is_bounded
    assert free.replace(time_gap=0.5).k3 == -2.5


@pytest.mark.parametrize("kd, kv, gap", [(1, 2, 1), (1, 0.4, 0.4), (0.3, 1.1, 0)])
def test_transfer_function_formula(kd, kv, gap):
    m = CarFollowingModel(kd, kv, gap)
    T = m.transfer_function()
    k1, k2, k3 = m.k1, m.k2, m.k3
    np.testing.assert_allclose(T.num[0][0], [k2, k1], rtol=1e-12, atol=0)
    np.testing.assert_allclose(T.den[0][0], [1, -k3, k1], rtol=1e-12, atol=0)
    assert T.input_labels == ["p_lead"] and T.output_labels == ["p"]
    w = np.linspace(0.01, 5, 30)
    np.testing.assert_allclose(T(1j * w), m.linear_frequency_response(w),
                               rtol=1e-12, atol=0)


def test_transfer_function_with_delay_uses_pade():
    m = CarFollowingModel(1, 2, 1, actuation_delay=0.2)
    w = np.linspace(0.01, 3.2, 40)
    exact = m.linear_frequency_response(w)
    for order, tol in ((2, 2e-3), (6, 1e-9)):
        T = m.transfer_function(pade_order=order)
        assert T.den[0][0].size == 3 + order
        np.testing.assert_allclose(T(1j * w), exact, rtol=tol, atol=0)
    with pytest.raises(ValueError, match="pade_order"):
        m.transfer_function(pade_order=0)


def test_linear_frequency_response_delay_and_validation():
    m = CarFollowingModel(1, 2, 1, actuation_delay=0.3)
    w = np.array([0.0, 0.5, 2.0])
    D = np.exp(-1j * w * 0.3)
    expected = D * (1 + 2j * w) / (-w**2 + D * (1 + 3j * w))
    np.testing.assert_allclose(m.linear_frequency_response(w), expected,
                               rtol=1e-14, atol=0)
    assert isinstance(m.linear_frequency_response(1.0), complex)
    for bad in (-1.0, math.nan, INF):
        with pytest.raises(ValueError, match="omega"):
            m.linear_frequency_response(bad)


def test_systems_have_named_signals():
    m = default_model(accel=True, velocity=True, actuation_delay=0.1)
    sys = m.nonlinear_system(pade_order=3)
    assert isinstance(sys, ct.InterconnectedSystem)
    assert sys.input_labels == ["p_lead", "v_lead"]
    assert sys.output_labels == ["p", "v", "a_cmd", "a", "v_tilde"]
    assert sys.state_labels == ["v_tilde", "p", "delay[0]", "delay[1]", "delay[2]"]
    names = {s.name for s in sys.syslist}
    assert names == {"speed_integrator", "position_integrator", "controller",
                     "velocity_saturation", "accel_saturation", "delay"}
    lin = m.linear_system(pade_order=3)
    assert isinstance(lin, ct.StateSpace)
    assert lin.state_labels == sys.state_labels


@pytest.mark.parametrize("delay", [0.0, 0.15])
def test_evaluate_matches_nonlinear_system(delay):
    """The numpy block walk and the python-control system are one definition."""
    m = CarFollowingModel(1, 2, 1, accel_limits=(-2, 1), velocity_limits=(-3, 4),
                          actuation_delay=delay)
    sys = m.nonlinear_system(pade_order=2)
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.normal(scale=5, size=sys.nstates)
        u = rng.normal(scale=5, size=2)
        dx = sys.dynamics(0.0, x, u)
        y = sys.output(0.0, x, u)
        extra = {}
        if delay:
            pade = next(s for s in sys.syslist if s.name == "delay")
            a_cmd = y[2]
            extra["a_cmd_delayed"] = (pade.C @ x[2:] + pade.D[0, 0] * a_cmd).item()
        sig = m.evaluate(u[0], u[1], x[0], x[1], **extra)
        np.testing.assert_allclose(
            [sig["p"], sig["v"], sig["a_cmd"], sig["a"], sig["v_tilde"]], y,
            rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose([sig["d_v_tilde"], sig["d_p"]], dx[:2],
                                   rtol=1e-14, atol=1e-14)
    if delay:
        with pytest.raises(ValueError, match="a_cmd_delayed"):
            m.evaluate(0.0, 0.0, 0.0, 0.0)


class _SofterOnSpeed(CarFollowingModel):
    """A different linear law, redefined in one place only."""

    def controller(self, p_lead, v_lead, p, v):
        return 0.5 * self.kd * (p_lead - p) + 3 * self.kv * v_lead - 7 * v


def test_controller_gains_are_read_off_the_controller():
    """The law is written once; every view takes its gains from it."""
    m = CarFollowingModel(1.3, 0.7, 0.9, accel_limits=(-2, 1))
    x = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    evaluated = tuple(float(m.controller(*row)) for row in x)
    assert m.controller_gains == evaluated
    assert m.controller_gains == (m.k1, m.k2, -m.k1, m.k3)
    (controller,) = (b for b in m.blocks if b.name == "controller")
    assert controller.linear_gain == evaluated
    np.testing.assert_allclose((m.k1, m.k2, m.k3), (1.3, 0.7, -0.7 - 1.3 * 0.9),
                               rtol=1e-15, atol=0)


def test_a_new_controller_changes_every_view():
    m = _SofterOnSpeed(2.0, 1.0, 1.0, accel_limits=(-2, 1), velocity_limits=(-3, 4))
    k1, k2, k3 = 1.0, 3.0, -7.0
    assert (m.k1, m.k2, m.k3) == (k1, k2, k3)
    # transfer function and exact response: the closed form of the new law
    T = m.transfer_function()
    np.testing.assert_allclose(T.num[0][0], [k2, k1], rtol=1e-12, atol=0)
    np.testing.assert_allclose(T.den[0][0], [1, -k3, k1], rtol=1e-12, atol=0)
    w = np.array([0.2, 1.0, 3.0])
    np.testing.assert_allclose(m.linear_frequency_response(w),
                               T(1j * w), rtol=1e-12, atol=0)
    # nonlinear system and the numpy block walk
    sys = m.nonlinear_system()
    rng = np.random.default_rng(1)
    for _ in range(5):
        x, u = rng.normal(scale=3, size=2), rng.normal(scale=3, size=2)
        sig = m.evaluate(u[0], u[1], x[0], x[1])
        np.testing.assert_allclose(sys.output(0.0, x, u)[2], sig["a_cmd"],
                                   rtol=1e-14, atol=1e-14)
        expected = k1 * (u[0] - x[1]) + k2 * u[1] + k3 * sig["v"]
        np.testing.assert_allclose(sig["a_cmd"], expected, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("law, message", [
    (lambda self, p_lead, v_lead, p, v: p_lead - p + 1.0, "must be linear"),
    (lambda self, p_lead, v_lead, p, v: (p_lead - p) ** 3 + v_lead, "must be linear"),
    (lambda self, p_lead, v_lead, p, v: p_lead - 2 * p, "act on the spacing"),
])
def test_controller_must_be_linear_in_the_spacing(law, message):
    odd = type("Odd", (CarFollowingModel,), {"controller": law})(1, 2, 1)
    with pytest.raises(ValueError, match=message):
        odd.transfer_function()


def test_evaluate_broadcasts():
    m = default_model(accel=True)
    sig = m.evaluate(np.linspace(0, 20, 5)[:, None], 0.0, np.zeros(3), 0.0)
    assert sig["a"].shape == (5, 3)
    assert np.all(np.abs(sig["a"]) <= 5)


def _leaders(t):
    # A sinusoid, and a smooth non-sinusoidal leader (sum of a Gaussian bump
    # and a chirp-like term), each with its exact derivative.
    w = 0.7
    sine = (3 * np.sin(w * t), 3 * w * np.cos(w * t))
    bump = np.exp(-((t - 8) / 2) ** 2)
    smooth = (5 * bump + np.sin(0.02 * t**2),
              5 * bump * (-(t - 8) / 2) + 0.04 * t * np.cos(0.02 * t**2))
    return {"sine": sine, "smooth": smooth}


@pytest.mark.parametrize("leader", ["sine", "smooth"])
def test_unsaturated_nonlinear_system_matches_transfer_function(leader):
    m = default_model()
    t = np.linspace(0, 20, 2001)
    p_lead, v_lead = _leaders(t)[leader]
    sim = ct.input_output_response(m.nonlinear_system(), t, [p_lead, v_lead],
                                   solve_ivp_method="RK45",
                                   solve_ivp_kwargs=dict(rtol=1e-10, atol=1e-12))
    lin = ct.forced_response(m.transfer_function(), t, p_lead)
    # forced_response interpolates p_lead linearly between samples; at this
    # step its error is ~1e-8 of the response, well inside the tolerance.
    scale = np.max(np.abs(lin.outputs))
    np.testing.assert_allclose(sim.outputs[0], lin.outputs, rtol=0,
                               atol=1e-6 * scale)


@pytest.mark.parametrize("model", [
    default_model(accel=True, velocity=True),
    CarFollowingModel(1, 2, 1, accel_limits=(-4, 1), velocity_limits=(-18, 2)),
    CarFollowingModel(1, 2, 1, accel_limits=(-1, 1), actuation_delay=0.3),
])
def test_saturated_signals_stay_within_limits(model):
    t = np.linspace(0, 25, 251)
    w, R = 0.5, 60.0
    sim = ct.input_output_response(model.nonlinear_system(), t,
                                   [R * np.sin(w * t), R * w * np.cos(w * t)],
                                   solve_ivp_method="LSODA",
                                   solve_ivp_kwargs=dict(rtol=1e-8, atol=1e-9))
    a = sim.outputs[sim.output_labels.index("a")]
    v = sim.outputs[sim.output_labels.index("v")]
    a_sat, v_sat = model.accel_saturation, model.velocity_saturation
    assert np.all((a >= a_sat.lower) & (a <= a_sat.upper))
    assert np.all((v >= v_sat.lower) & (v <= v_sat.upper))
    a_cmd = sim.outputs[sim.output_labels.index("a_cmd")]
    assert np.max(np.abs(a_cmd)) > a_sat.linear_amplitude  # limits were reached
