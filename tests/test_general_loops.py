"""Every method on loops beyond the seed's: lag, lag with speed limits, feed-forward,
jerk limits, delays in series. Simulation (fast backend) against the exact orbits,
and the DF against both, on the issue's composed loops and their CarFollowingModel
twins.
"""

import math

import control as ct
import numpy as np
import pytest
from loop_cases import (
    chained_delay_loop,
    sensor_and_actuation_delay_loop,
    summed_delay_loop,
)
from test_loop import CASES, model_for, seed_blocks

import avsat
from avsat import CarFollowingModel, SaturatedLoop

INF = math.inf

# Saturated points where a Floquet-stable orbit is reached from rest and the
# simulation settles: (case, frequency [Hz], R [m]).
POINTS = [
    ("lag", 0.1, 10.0),
    ("lag", 0.2, 5.0),
    ("lag_speed", 0.15, 10.0),
    ("feedforward_lag", 0.1, 10.0),
    ("lag_jerk", 0.2, 3.0),
    ("lag_jerk", 0.3, 2.0),
]


@pytest.mark.parametrize("case, hz, amplitude", POINTS)
def test_simulation_equals_exact_orbit(case, hz, amplitude):
    """Fast simulation from rest and the exact orbit: 1e-4 in |F|, 0.05 deg."""
    model = model_for(case)
    omega = 2 * np.pi * hz
    orbits = avsat.periodic_orbits(model, omega, amplitude)
    rest = [o for o in orbits if "rest" in o.seeds]
    assert rest and rest[0].stable and not rest[0].marginal
    orbit = rest[0]
    assert orbit.regimes != ("linear",) * len(orbit.regimes)   # limits reached
    sim = avsat.simulated_frequency_response(model, [omega], amplitude,
                                             rtol=1e-7, max_periods=2000)
    assert sim.converged[0]
    F = complex(sim.complex[0])
    assert abs(abs(F) - orbit.magnitude) < 1e-4
    assert abs(math.degrees(np.angle(F / orbit.response))) < 0.05


@pytest.mark.parametrize("case", ["lag_speed", "lag_jerk"])
def test_composed_loop_simulates_like_the_model(case):
    loop = SaturatedLoop(seed_blocks(**CASES[case]))
    model = model_for(case)
    omega = 2 * np.pi * np.array([0.1, 0.25])
    a = avsat.simulated_frequency_response(loop, omega, 8.0)
    b = avsat.simulated_frequency_response(model, omega, 8.0)
    assert np.array_equal(a.converged, b.converged)
    np.testing.assert_allclose(a.complex, b.complex, rtol=1e-10, atol=0)


def test_idf_close_to_exact_where_a_limit_is_reached():
    """The DF's error on a lagged loop, well inside the saturated region."""
    model = model_for("lag")
    omega = 2 * np.pi * np.array([0.15, 0.25, 0.4])
    amplitude = np.array([10.0, 20.0])
    idf = avsat.frequency_response(model, omega, amplitude, method="idf")
    exact = avsat.periodic_orbit_response(model, omega, amplitude, primary="smallest")
    ok = np.isfinite(exact.complex) & ~exact.marginal
    assert ok.all()
    error = np.abs(idf.magnitude - exact.magnitude)
    assert error.max() < 0.02
    phase = np.degrees(np.abs(np.angle(idf.complex / exact.complex)))
    assert phase.max() < 10


def test_saturation_amplifies_with_a_lag():
    """The issue's finding: |F| > 1 from rest where the linear |T| < 1."""
    model, omega, amplitude = avsat.scenarios.coexisting_orbits()
    T = abs(model.linear_frequency_response(omega))
    assert T < 1
    orbits = avsat.periodic_orbits(model, omega, amplitude)
    stable = [o for o in orbits if o.stable]
    assert len(stable) == 2
    from_rest = next(o for o in orbits if "rest" in o.seeds)
    assert from_rest.stable and from_rest.magnitude > 1.05
    sim = avsat.simulated_frequency_response(model, [omega], amplitude, rtol=1e-7,
                                             max_periods=2000)
    assert sim.converged[0]
    assert abs(abs(complex(sim.complex[0])) - from_rest.magnitude) < 1e-4


def test_determinant_verdicts_against_floquet_on_the_jerk_loop():
    """Where the DF and the exact orbits match, their verdicts agree.

    The determinant test sees a multiplier leaving through +1 only; the
    points listed are those whose unstable orbits have a real multiplier
    above 1 (saddles), so the verdicts must agree there as well.
    """
    model = model_for("lag_jerk")
    agree = total = 0
    for hz in (0.1, 0.2, 0.3):
        for amplitude in (2.0, 5.0, 10.0):
            omega = 2 * np.pi * hz
            candidates = avsat.oscillation_candidates(model, omega, amplitude)
            orbits = avsat.periodic_orbits(model, omega, amplitude,
                                           candidates=candidates)
            for cand, orbit in avsat.match_candidates(candidates, orbits):
                if orbit is None or orbit.marginal:
                    continue
                total += 1
                agree += cand.stable == orbit.stable
    assert total >= 9
    assert agree == total


def test_model_parameters_are_refused_with_their_names():
    with pytest.raises(ValueError, match="jerk_limits need actuator_lag > 0"):
        CarFollowingModel(1, 2, 1, jerk_limits=(-1, 1))
    with pytest.raises(ValueError, match="actuator_lag must be >= 0"):
        CarFollowingModel(1, 2, 1, actuator_lag=-0.1)
    with pytest.raises(ValueError, match="feedforward_gain must be finite"):
        CarFollowingModel(1, 2, 1, feedforward_gain=INF)
    with pytest.raises(ValueError, match="jerk_limits: lower must be < 0"):
        CarFollowingModel(1, 2, 1, actuator_lag=0.5, jerk_limits=(1, 2))


# --------------------------------------------------------------------------
# delays in series through static blocks


def test_delays_in_series_are_one_delay_of_their_sum():
    """A delay, a static gain, a delay: in the frequency domain (delays closed
    exactly) the loop is one delay of the summed length with the gain moved
    before it, so every frequency-domain method agrees to rounding."""
    chain, summed = chained_delay_loop(), summed_delay_loop()
    assert chain.view.q == 2 and chain.view.delay_order == (0, 1)
    assert chain.view.delay_graph.tolist() == [[False, False], [True, False]]
    w = 2 * np.pi * np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(chain.linear_frequency_response(w),
                               summed.linear_frequency_response(w), rtol=1e-12,
                               atol=0)
    for method in ("idf", "didf"):
        ours = avsat.frequency_response(chain, w, 10.0, method=method)
        theirs = avsat.frequency_response(summed, w, 10.0, method=method)
        np.testing.assert_allclose(ours.complex, theirs.complex, rtol=1e-12, atol=0,
                                   err_msg=method)
        assert np.all(np.abs(ours.complex - chain.linear_frequency_response(w))
                      > 1e-3), method           # the limits are reached
    # the harmonic balance's candidates: the same orbits, in |F| and in the
    # phasor of the saturation input (the second delay's output)
    for omega in w:
        ours = avsat.oscillation_candidates(chain, omega, 10.0)
        theirs = avsat.oscillation_candidates(summed, omega, 10.0)
        assert len(ours) == len(theirs) >= 1
        for a, b in zip(ours, theirs, strict=True):
            np.testing.assert_allclose(a.response, b.response, rtol=1e-12, atol=0)
            np.testing.assert_allclose(a.input_amplitudes, b.input_amplitudes,
                                       rtol=1e-12, atol=0)
            np.testing.assert_allclose(a.state_phasors, b.state_phasors,
                                       rtol=1e-12, atol=1e-12)
            assert a.stable == b.stable
            # the chain's delay inputs: the command, its scaled copy one
            # first delay (0.1 s) later; the single delay's, the scaled command
            np.testing.assert_allclose(2.0 * a.delay_phasors[0], b.delay_phasors[0],
                                       rtol=1e-12, atol=0)
            np.testing.assert_allclose(a.delay_phasors[1],
                                       b.delay_phasors[0] * np.exp(-0.1j * omega),
                                       rtol=1e-12, atol=0)
    # the linear mode's stability: the argument principle on the chain
    ours, theirs = avsat.linear_stability(chain), avsat.linear_stability(summed)
    assert (ours.stable, ours.unstable_roots) == (theirs.stable, theirs.unstable_roots)
    unstable = avsat.linear_stability(chained_delay_loop(first=0.2, second=0.3))
    assert unstable.unstable_roots == avsat.linear_stability(
        summed_delay_loop(first=0.2, second=0.3)).unstable_roots == 2


def test_pade_system_of_a_chain_of_delays():
    """nonlinear_system() puts a Padé block on each delay of the chain; its
    linear transfer function is the exact response to Padé accuracy."""
    loop = sensor_and_actuation_delay_loop()
    assert loop.view.delay_graph.tolist() == [[False, False], [True, False]]
    system = loop.nonlinear_system(pade_order=6)
    assert system.nstates == loop.view.n_states + 12
    w = 2 * np.pi * np.array([0.05, 0.2])
    np.testing.assert_allclose(loop.transfer_function(pade_order=6)(1j * w),
                               loop.linear_frequency_response(w), rtol=1e-9, atol=0)


def test_a_static_cycle_of_delays_is_refused_with_its_blocks():
    """Delays whose inputs depend on each other's outputs without dynamics
    form a neutral loop, refused with the delay blocks of the cycle (also
    by the Padé system, which would make it an algebraic loop)."""
    blocks = [
        ct.tf([1], [1, 0], inputs="a", outputs="v", name="speed"),
        ct.tf([1], [1, 0], inputs="v", outputs="p", name="position"),
        ct.ss([], [], [], [[1, -1, 0.5]], inputs=["p_lead", "p", "echo_late"],
              outputs=["a"], name="controller"),
        avsat.DelayBlock(0.2, "a", "a_late", name="out_delay"),
        ct.ss([], [], [], [[0.8]], inputs=["a_late"], outputs=["echo"], name="echo"),
        avsat.DelayBlock(0.1, "echo", "echo_late", name="back_delay"),
    ]
    loop = SaturatedLoop(blocks)
    message = (r"neutral delay loop through the delay blocks 'out_delay' -> "
               r"'back_delay' -> 'out_delay'")
    with pytest.raises(ValueError, match=message):
        loop.view  # noqa: B018
    with pytest.raises(ValueError, match=message):
        loop.nonlinear_system()
    # with a first-order echo the cycle passes through dynamics: what is left
    # is a chain (the echo's delay feeds the other statically), accepted
    blocks[4] = ct.tf([0.8], [0.1, 1], inputs="a_late", outputs="echo", name="echo")
    view = SaturatedLoop(blocks).view
    assert view.delay_graph.tolist() == [[False, True], [False, False]]
    assert view.delay_order == (1, 0)


def test_exact_orbits_refuse_a_chain_of_delays_as_any_delay():
    with pytest.raises(NotImplementedError, match="delay"):
        avsat.periodic_orbits(chained_delay_loop(), 1.0, 5.0)
