"""Tests of avsat.lti_stability: exact stability with delays, delay margins."""

import math

import control as ct
import numpy as np
import pytest

import avsat
from avsat import (
    CarFollowingModel,
    delay_margin,
    frequency_response,
    linear_stability,
    string_stability,
)
from avsat.scenarios import default_model, misjudged_model


def _seed_margin(model):
    """The seed's closed form atan2(-k3 w_c, k1) / w_c."""
    k1, k3 = model.k1, model.k3
    crossing = math.sqrt((k3**2 + math.sqrt(k3**4 + 4 * k1**2)) / 2)
    return math.atan2(-k3 * crossing, k1) / crossing


@pytest.mark.parametrize("model", [
    default_model(), default_model(accel=True, velocity=True), misjudged_model(),
    misjudged_model(actuation_delay=0.3), CarFollowingModel(0.3, 0.9, 2.0),
])
def test_delay_margin_equals_the_seed_closed_form(model):
    np.testing.assert_allclose(delay_margin(model), _seed_margin(model),
                               rtol=1e-12, atol=0)


@pytest.mark.parametrize("model", [
    default_model(), misjudged_model(), CarFollowingModel(1, 2, 1, actuator_lag=0.3),
    CarFollowingModel(1, 2, 1, feedforward_gain=0.6, actuator_lag=0.2),
])
def test_verdict_flips_at_the_delay_margin_as_the_pade_poles_say(model):
    margin = delay_margin(model)
    assert 0 < margin < math.inf
    for factor, expected in ((0.97, True), (1.03, False)):
        delayed = model.replace(actuation_delay=factor * margin)
        verdict = linear_stability(delayed)
        poles = delayed.linear_system(pade_order=10).poles()
        assert (poles.real.max() < 0) == expected == verdict.stable
        assert verdict.unstable_roots == (0 if expected else 2)
        assert not verdict.marginal


def test_delay_free_loops_use_the_eigenvalues():
    model = CarFollowingModel(1, 2, 1, actuator_lag=0.5)
    verdict = linear_stability(model)
    roots = np.linalg.eigvals(model.view.linear_matrices()[0])
    assert verdict.stable and verdict.reason.startswith("eigenvalues")
    np.testing.assert_allclose(verdict.abscissa, roots.real.max(), rtol=1e-12, atol=0)


def test_delay_margin_of_a_general_loop_with_one_delay_block():
    kd, kv, gap = 1.0, 0.4, 0.4
    blocks = [
        ct.ss([], [], [], [[kd, kv, -kd, -kv - kd * gap]],
              inputs=["p_lead", "v_lead", "p", "v"], outputs=["a_cmd"],
              name="controller"),
        avsat.DelayBlock(0.0, "a_cmd", "a_cmd_delayed"),
        avsat.SaturationBlock(avsat.Saturation(-1, 1), "a_cmd_delayed", "a"),
        ct.tf([1], [1, 0], inputs="a", outputs="v", name="speed"),
        ct.tf([1], [1, 0], inputs="v", outputs="p", name="position"),
    ]
    loop = avsat.SaturatedLoop(blocks)
    np.testing.assert_allclose(delay_margin(loop), delay_margin(misjudged_model()),
                               rtol=1e-12, atol=0)


@pytest.mark.parametrize("model", [
    CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2), actuator_lag=0.5,
                      jerk_limits=(-2, 2)),
    CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2), velocity_limits=(-6, 4),
                      actuator_lag=0.5, jerk_limits=(-3, 3), actuation_delay=0.2),
])
def test_delay_margin_of_a_loop_that_is_not_a_chain(model):
    # the jerk-limited loop: the exact verdict flips at the margin
    assert model.view.chain() is None
    margin = delay_margin(model)
    assert 0 < margin < math.inf
    for factor, stable in ((0.98, True), (1.02, False)):
        verdict = linear_stability(model.replace(actuation_delay=factor * margin))
        assert verdict.stable == stable


def test_delay_margin_needs_one_delay():
    blocks = [
        ct.ss([], [], [], [[1.0, -1.0]], inputs=["p_lead", "p"], outputs=["u"],
              name="controller"),
        avsat.DelayBlock(0.1, "u", "u1"),
        avsat.DelayBlock(0.1, "u1", "u2"),
        ct.tf([1], [1, 1, 0], inputs="u2", outputs="p", name="plant"),
    ]
    with pytest.raises(ValueError, match="exactly one DelayBlock"):
        delay_margin(avsat.SaturatedLoop(blocks))


def test_an_unstable_loop_is_never_string_stable():
    model = default_model(actuation_delay=2.0)
    assert delay_margin(model) == pytest.approx(0.484, abs=5e-4)
    verdict = linear_stability(model)
    assert not verdict and verdict.unstable_roots > 0
    w = 2 * np.pi * np.linspace(0.01, 0.5, 30)
    for method in ("linear", "df_approx"):
        resp = frequency_response(model, w, 1.0, method=method)
        assert resp.loop_stable is False
        result = string_stability(resp)
        assert not result.stable
        assert result.reason == "the loop is unstable: no steady state"
        assert "no steady state" in repr(result)
    stable = frequency_response(default_model(), w, 1.0, method="linear")
    assert stable.loop_stable is True and string_stability(stable).reason == ""
