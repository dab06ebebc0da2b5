"""Early verdicts of steady-state runs (avsat.early_stop): proved, never guessed.

A run held by a neutral exact orbit stops within 100 periods with kind
'neutral'; one turning about an unstable orbit as 'quasi-periodic'; one
contracting onto an attracting orbit too slowly for the budget as 'slow';
every run that settles gives the same result, bit for bit, with and without
early verdicts, including runs that lock onto a subharmonic orbit late;
loops with delays are never stopped early.
"""

import numpy as np
import pytest

from avsat import CarFollowingModel, periodic_orbits
from avsat import steady_state as ss
from avsat.early_stop import (
    FIRST_CHECK,
    LAST_CHECK,
    MAX_EXAMINATIONS,
    NEUTRAL_TOLERANCE,
    SUBHARMONIC_ANGLE,
    EarlyVerdicts,
    first_check,
)
from avsat.scenarios import default_model
from avsat.simulate import frequency_sweep, simulated_frequency_response

BOTH = default_model(accel=True, velocity=True)
#: 0.1 Hz and 0.105 Hz wind up at 20 and 30 m; 0.3 Hz settles everywhere.
OMEGA = 2 * np.pi * np.array([0.1, 0.105, 0.3])
AMPLITUDE = np.array([5.0, 20.0, 30.0])
ARRAYS = ("thd", "periods", "dc_offset", "change", "final_state",
          "final_accel_history", "subharmonic_order")


@pytest.fixture(scope="module")
def both_ways():
    early = simulated_frequency_response(BOTH, OMEGA, AMPLITUDE)
    full = simulated_frequency_response(BOTH, OMEGA, AMPLITUDE, early_stop=False)
    return early, full


def test_windup_points_get_a_neutral_verdict_within_100_periods(both_ways):
    early, full = both_ways
    neutral = early.kind == "neutral"
    assert neutral.sum() >= 3
    assert np.all(full.kind[neutral] == "not settled")
    assert np.all(full.periods[neutral] == 400)
    assert np.all(early.periods[neutral] <= LAST_CHECK)
    assert np.all(np.isnan(early.complex[neutral]))
    assert not early.converged[neutral].any()
    assert np.all(np.abs(np.abs(early.verdict_multiplier[neutral]) - 1)
                  <= NEUTRAL_TOLERANCE)
    assert np.all(np.isnan(early.verdict_multiplier[~neutral]))


def test_every_other_point_is_identical_with_and_without_early_verdicts(both_ways):
    early, full = both_ways
    other = early.kind != "neutral"
    assert other.sum() >= 4
    assert np.array_equal(early.kind[other], full.kind[other])
    assert np.array_equal(early.complex[other], full.complex[other], equal_nan=True)
    for name in ARRAYS:
        assert np.array_equal(getattr(early, name)[other], getattr(full, name)[other],
                              equal_nan=True), name


def test_the_verdict_matches_the_exact_orbit_of_the_point():
    resp = simulated_frequency_response(BOTH, OMEGA[0], 20.0)
    assert resp.kind.tolist() == ["neutral"]
    orbits = periodic_orbits(BOTH, OMEGA[0], 20.0)
    assert orbits
    moduli = [orbit.max_multiplier for orbit in orbits]
    assert min(abs(m - 1) for m in moduli) <= NEUTRAL_TOLERANCE


def test_the_control_backend_gives_the_same_verdict():
    fast = simulated_frequency_response(BOTH, OMEGA[0], 20.0)
    control = simulated_frequency_response(BOTH, OMEGA[0], 20.0, backend="control")
    assert control.kind.tolist() == fast.kind.tolist() == ["neutral"]
    assert control.periods.max() <= LAST_CHECK


def test_a_frequency_sweep_stops_early_too():
    sweep = frequency_sweep(BOTH, OMEGA[:2], 20.0)
    assert sweep.kind.tolist() == ["neutral", "neutral"]
    assert np.all(sweep.periods <= LAST_CHECK)
    assert np.all(np.abs(np.abs(sweep.verdict_multiplier) - 1) <= NEUTRAL_TOLERANCE)


LAGGED = CarFollowingModel(1, 2, 1, accel_limits=(-5, 5), velocity_limits=(-10, 10),
                           actuator_lag=0.3)
#: Points of the 200 x 200 maps of benchmarks/bench_scale.py (0.1-0.5 Hz):
#: (loop, frequency index, R [m]) -> kind with early verdicts, and periods.
MAP_HZ = np.linspace(0.1, 0.5, 200)
POINTS = {
    # turning about a neutral orbit whose multipliers sit 1.2 degrees from
    # exp(2 pi j / 3): no attracting period-3 orbit near the run
    ("seed", 8, 28.4): ("neutral", 75),
    # beside such an orbit, locks onto an attracting period-3 orbit
    ("seed", 7, 29.4): ("subharmonic", 173),
    # contracts by 0.990 per period onto an attracting orbit
    ("seed", 2, 18.8): ("slow", 100),
    # turns about an unstable orbit (|mu| = 1.010)
    ("lagged", 0, 23.0): ("quasi-periodic", 75),
    ("lagged", 0, 34.4): ("subharmonic", 233),
    ("lagged", 0, 22.0): ("slow", 75),
}


@pytest.fixture(scope="module")
def map_points():
    runs = {}
    for point in POINTS:
        loop, index, amplitude = point
        model = BOTH if loop == "seed" else LAGGED
        omega = 2 * np.pi * MAP_HZ[index]
        runs[point] = (simulated_frequency_response(model, omega, amplitude),
                       simulated_frequency_response(model, omega, amplitude,
                                                    early_stop=False))
    return runs


@pytest.mark.parametrize("point", list(POINTS), ids=lambda p: f"{p[0]}-{p[1]}-{p[2]}")
def test_each_kind_of_verdict_on_the_maps(map_points, point):
    early, full = map_points[point]
    kind, periods = POINTS[point]
    assert early.kind.tolist() == [kind]
    assert early.periods.tolist() == [periods]
    if kind == "subharmonic":
        # settles under either setting, with the same result
        assert full.kind.tolist() == [kind]
        assert np.array_equal(early.final_state, full.final_state)
        assert np.isnan(early.verdict_multiplier).all()
        return
    assert full.kind.tolist() == ["not settled"]
    assert full.periods.tolist() == [400]
    modulus = abs(early.verdict_multiplier[0])
    if kind == "neutral":
        assert abs(modulus - 1) <= NEUTRAL_TOLERANCE
        angle = abs(np.angle(early.verdict_multiplier[0]))
        assert abs(angle - 2 * np.pi / 3) <= SUBHARMONIC_ANGLE
    elif kind == "quasi-periodic":
        assert modulus > 1 + NEUTRAL_TOLERANCE
        assert early.verdict_multiplier[0].imag != 0
    else:
        assert modulus < 1 - NEUTRAL_TOLERANCE


def test_the_subharmonic_check_is_what_keeps_a_locking_run_going(monkeypatch):
    # The run that locks onto a period-3 orbit at period 173 turns, at period
    # 75, about a neutral orbit near exp(2 pi j / 3): without the search for
    # an attracting period-3 orbit near it, it would be called neutral.
    omega = 2 * np.pi * MAP_HZ[7]
    monkeypatch.setattr(EarlyVerdicts, "_lock", lambda *args: False)
    blind = simulated_frequency_response(BOTH, omega, 29.4)
    assert blind.kind.tolist() == ["neutral"]
    assert abs(abs(np.angle(blind.verdict_multiplier[0])) - 2 * np.pi / 3) \
        <= SUBHARMONIC_ANGLE


def test_a_loop_with_a_delay_is_never_stopped_early():
    delayed = CarFollowingModel(1, 2, 1, accel_limits=(-5, 5),
                                velocity_limits=(-10, 10), actuation_delay=0.2)
    assert not EarlyVerdicts(delayed, 1, rtol=1e-5, max_periods=400).active
    early = simulated_frequency_response(delayed, OMEGA[0], 20.0, max_periods=40)
    full = simulated_frequency_response(delayed, OMEGA[0], 20.0, max_periods=40,
                                        early_stop=False)
    assert early.kind.tolist() == full.kind.tolist()
    assert np.array_equal(early.final_state, full.final_state)


def test_a_contracting_run_is_not_examined():
    monitor = ss.SteadyStateMonitor(np.array([1.0]), np.array([1.0]), rtol=1e-5)
    verdicts = EarlyVerdicts(BOTH, 1, rtol=1e-5, max_periods=400)
    state = np.zeros((2, 1))
    for period in range(1, 26):
        monitor.periods = period
        monitor.age[:] = period
        monitor.last_change = np.array([0.9 ** period])
        marked = verdicts.mark(monitor, np.array([1.0]), np.array([1.0]), state)
        assert not marked.any()
    assert verdicts.examined == 0


def test_early_stop_must_be_a_bool():
    with pytest.raises(TypeError, match="early_stop must be True or False"):
        simulated_frequency_response(BOTH, OMEGA[2], 5.0, early_stop="yes")


def _stuck_checks(verdicts, omega, amplitude, state, checks):
    """Run `checks` checks on one case whose change never shrinks."""
    monitor = ss.SteadyStateMonitor(np.array([omega]), np.array([amplitude]),
                                    rtol=1e-5)
    marked = []
    for period in range(1, 25 * checks + 1):
        monitor.periods = period
        monitor.age[:] = period
        monitor.last_change = np.array([1.0])
        marked.append(bool(verdicts.mark(monitor, np.array([omega]),
                                         np.array([amplitude]), state)[0]))
    return marked


def test_a_case_near_an_orbit_that_is_not_neutral_is_examined_once():
    # At 0.3 Hz, R = 5 m the orbit reached from rest attracts (|mu| < 1):
    # a stuck-looking run there is examined once, and never again.
    verdicts = EarlyVerdicts(BOTH, 1, rtol=1e-5, max_periods=400)
    marked = _stuck_checks(verdicts, OMEGA[2], 5.0, np.zeros((2, 1)), checks=4)
    assert not any(marked)
    assert verdicts.examined == 1


def test_a_case_is_examined_at_most_twice():
    # Far from any orbit (a state of 1e3 m and 1e3 m/s) Newton's few
    # iterations do not converge: examined at two checks, then left alone.
    verdicts = EarlyVerdicts(BOTH, 1, rtol=1e-5, max_periods=400)
    marked = _stuck_checks(verdicts, OMEGA[0], 20.0, np.full((2, 1), 1e3), checks=4)
    assert not any(marked)
    assert verdicts.examined == MAX_EXAMINATIONS == 2


def test_the_platoon_simulation_checks_early_stop_too():
    from avsat import Platoon

    with pytest.raises(TypeError, match="early_stop must be True or False"):
        Platoon([BOTH]).amplitude_profile(OMEGA[2:], 5.0, method="simulation",
                                          early_stop=1)


def test_the_first_check_waits_where_the_budget_allows():
    assert first_check(400) == FIRST_CHECK == 75
    assert first_check(100) == 50
    assert first_check(60) == 25
    assert first_check(10) == 25
    # a stuck case is not examined before the first check
    verdicts = EarlyVerdicts(BOTH, 1, rtol=1e-5, max_periods=400)
    _stuck_checks(verdicts, OMEGA[2], 5.0, np.zeros((2, 1)), checks=2)
    assert verdicts.examined == 0
