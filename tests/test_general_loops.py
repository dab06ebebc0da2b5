"""Every method on loops beyond the seed's: lag, lag with speed limits, feed-forward,
jerk limits. Simulation (fast backend) against the exact orbits, and the DF
against both, on the issue's composed loops and their CarFollowingModel twins.
"""

import math

import numpy as np
import pytest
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
