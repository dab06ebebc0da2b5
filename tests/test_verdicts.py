"""String-stability verdicts that cannot mislead (issue 13).

Every known stable branch counts and the worst one is named; a marginal
steady state is flagged; a bad tolerance or an empty grid is refused.
"""

import numpy as np
import pytest

import avsat
from avsat import (
    CarFollowingModel,
    Platoon,
    frequency_response,
    periodic_orbit_response,
    string_stability,
)
from avsat.response import MARGINAL_NOTE, NonlinearFrequencyResponse
from avsat.scenarios import default_model, misjudged_model

W = 2 * np.pi * np.array([0.1, 0.2])


@pytest.fixture(scope="module")
def linear():
    return frequency_response(default_model(), W, 1.0, method="linear")


@pytest.mark.parametrize("tolerance, message", [
    (-1, "tolerance must be finite and >= 0"),
    (-1e-12, "tolerance must be finite and >= 0"),
    (np.nan, "tolerance must be finite and >= 0"),
    (np.inf, "tolerance must be finite and >= 0"),
    ("0.1", "tolerance must be a real number"),
    (None, "tolerance must be a real number"),
    (True, "tolerance must be a real number"),
    ([0.1], "tolerance must be a real number"),
])
def test_bad_tolerance_is_refused(linear, tolerance, message):
    with pytest.raises(ValueError, match=message):
        string_stability(linear, tolerance=tolerance)
    with pytest.raises(ValueError, match=message):
        linear.string_stability(tolerance=tolerance)


def test_valid_tolerance_keeps_the_verdict(linear):
    for tolerance in (0, 0.0, 1e-9, np.float64(1e-6), 1):
        assert string_stability(linear, tolerance=tolerance).stable


def _seed(accel=True):
    return default_model(accel=accel)


@pytest.mark.parametrize("call, message", [
    (lambda: frequency_response(_seed(), [], 1.0), "omega must not be empty"),
    (lambda: frequency_response(_seed(), [0.3], []), "amplitude must not be empty"),
    (lambda: frequency_response(_seed(), [], 1.0, method="linear"),
     "omega must not be empty"),
    (lambda: frequency_response(_seed(), [0.3], [], method="didf"),
     "amplitude must not be empty"),
    (lambda: periodic_orbit_response(_seed(), [], 1.0), "omega must not be empty"),
    (lambda: periodic_orbit_response(_seed(), [0.3], []),
     "amplitude must not be empty"),
    (lambda: avsat.simulated_frequency_response(_seed(), [], 1.0),
     "omega must not be empty"),
    (lambda: avsat.simulated_frequency_response(_seed(), [0.3], []),
     "amplitude must not be empty"),
    (lambda: avsat.frequency_sweep(_seed(), [], 1.0), "omega must not be empty"),
    (lambda: avsat.frequency_sweep(_seed(), [0.3], []),
     "amplitude must not be empty"),
    (lambda: avsat.simulate_sinusoid(_seed(), [], 1.0), "omega must not be empty"),
    (lambda: avsat.simulate_sinusoid(_seed(), 0.3, []),
     "amplitude must not be empty"),
])
def test_empty_grids_are_refused(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_a_response_without_values_has_no_verdict():
    empty = NonlinearFrequencyResponse(W, 1.0, [np.nan, np.nan], method="idf")
    with pytest.raises(ValueError, match="no finite value"):
        string_stability(empty)


# -- every branch -----------------------------------------------------------------

JUMP_W = 2 * np.pi * np.array([0.08, 0.1, 0.12])
JUMP_R = 1.8      # the misjudged truck in its jump resonance (avsat response misjudged)


@pytest.fixture(scope="module")
def jump():
    return frequency_response(misjudged_model(), JUMP_W, JUMP_R)


def test_idf_verdict_covers_every_stable_candidate(jump):
    verdict = string_stability(jump)
    stable = [np.abs(c.response) for point in jump.candidates for c in point
              if c.stable]
    assert verdict.max_magnitude == max(stable)
    assert verdict.max_magnitude > np.nanmax(jump.magnitude) + 0.4
    # the value a downward sweep follows there (|F| = 1.77 at 0.1 Hz)
    np.testing.assert_allclose(verdict.max_magnitude, 1.774, rtol=0, atol=5e-4)
    assert verdict.worst_omega == JUMP_W[1] and verdict.worst_amplitude == JUMP_R
    # ... and it names the branch: not the value shown
    assert not verdict.shown
    worst = jump.candidates[1][verdict.branch]
    assert worst.stable and np.abs(worst.response) == verdict.max_magnitude
    assert f"worst branch: candidates[{verdict.branch}], not the value shown" in (
        repr(verdict))
    assert not verdict


def test_the_value_shown_is_named_when_it_is_the_worst():
    resp = frequency_response(default_model(accel=True), W, 20.0)
    verdict = string_stability(resp)
    assert verdict.shown and verdict.branch == 0
    assert verdict.max_magnitude == np.nanmax(resp.magnitude)
    assert "worst branch" not in repr(verdict)


def test_single_vehicle_and_platoon_verdicts_agree(jump):
    model = misjudged_model()
    for w, amplitude in ((JUMP_W, JUMP_R), (2 * np.pi * np.linspace(0.01, 0.5, 12),
                                            190.0)):
        single = frequency_response(model, w, amplitude).string_stability()
        platoon = Platoon([model]).amplitude_profile(
            w, amplitude, method="idf").string_stability()
        assert single.stable == platoon.stable
        np.testing.assert_allclose(single.max_magnitude, platoon.max_amplification,
                                   rtol=1e-12, atol=0)
        assert single.worst_omega == platoon.worst_omega


def test_simulated_steady_states_count_as_branches():
    model = misjudged_model()
    w = 2 * np.pi * np.array([0.1])
    sim = avsat.simulated_frequency_response(model, w, JUMP_R,
                                             initial_state="candidates",
                                             max_periods=300)
    states = [s for s in sim.candidates[0] if np.isfinite(s.response)]
    verdict = string_stability(sim)
    assert verdict.max_magnitude == max(np.abs(s.response) for s in states)
    if len(states) > 1:
        assert verdict.max_magnitude >= np.nanmax(sim.magnitude)


def test_verdict_on_a_grid_of_amplitudes_names_the_worst_point(jump):
    model = misjudged_model()
    resp = frequency_response(model, JUMP_W, [1.0, JUMP_R])
    verdict = string_stability(resp)
    assert verdict.worst_amplitude == JUMP_R
    assert verdict.max_magnitude == string_stability(jump).max_magnitude


# -- marginal orbits -----------------------------------------------------------------

#: A marginal exact orbit (|mu| = 1) that simulation does not settle on (issue 13).
MARGINAL = dict(kd=0.888, kv=1.146, time_gap=0.745, accel_limits=(-4.306, 4.306),
                velocity_limits=(-3.024, 3.024))
MARGINAL_W, MARGINAL_R = 2 * np.pi * 0.140, 11.07


def test_a_marginal_orbit_is_flagged_in_the_verdict():
    model = CarFollowingModel(**MARGINAL)
    exact = periodic_orbit_response(model, [MARGINAL_W], MARGINAL_R)
    assert exact.marginal.tolist() == [True]
    verdict = string_stability(exact)
    np.testing.assert_allclose(verdict.max_magnitude, 0.3707, rtol=0, atol=1e-4)
    assert verdict.marginal and verdict.marginal_points == 1
    assert MARGINAL_NOTE in repr(verdict)
    assert MARGINAL_NOTE == "marginal: the loop need not settle here"


def test_a_marginal_point_that_is_not_the_worst_is_counted():
    model = CarFollowingModel(**MARGINAL)
    # at R = 0.5 m the loop is linear there, and amplifies more
    exact = periodic_orbit_response(model, [MARGINAL_W], [0.5, MARGINAL_R])
    assert exact.marginal.tolist() == [[False], [True]]
    verdict = string_stability(exact)
    assert verdict.worst_amplitude == 0.5 and verdict.shown
    assert not verdict.marginal and verdict.marginal_points == 1
    assert "marginal at 1 point(s): the loop need not settle there" in repr(verdict)


def test_a_marginal_orbit_besides_the_value_shown_counts_flagged():
    # At 0.05 Hz the orbit from rest is plain (|F| = 1.011), and a marginal
    # orbit with |F| = 1.098 coexists: the verdict takes it and says so.
    model = CarFollowingModel(**MARGINAL)
    exact = periodic_orbit_response(model, [2 * np.pi * 0.05], MARGINAL_R)
    assert exact.marginal.tolist() == [False]
    verdict = string_stability(exact)
    orbit = exact.candidates[0][verdict.branch]
    assert orbit.marginal and not orbit.stable and not verdict.shown
    assert verdict.max_magnitude == np.abs(orbit.response) > exact.magnitude[0]
    assert verdict.marginal and MARGINAL_NOTE in repr(verdict)


def test_a_plain_steady_state_carries_no_marginal_note(linear):
    verdict = string_stability(linear)
    assert not verdict.marginal and verdict.marginal_points == 0
    assert "marginal" not in repr(verdict)


def test_the_plot_marks_a_marginal_point():
    model = CarFollowingModel(**MARGINAL)
    exact = periodic_orbit_response(model, [MARGINAL_W, 2 * np.pi * 0.05], MARGINAL_R)
    cplt = exact.plot()
    labels = [line.get_label() for line in cplt.lines[0, 0]]
    assert "marginal (need not settle)" in labels
    (marked,) = [line for line in cplt.lines[0, 0]
                 if line.get_label() == "marginal (need not settle)"]
    np.testing.assert_allclose(marked.get_ydata(), exact.magnitude[:1], rtol=0,
                               atol=0)
