"""Tests of avsat.orbits: exact periodic orbits, Floquet stability, grid response."""

import itertools
import math
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp
from scipy.linalg import expm

import avsat
from avsat import CarFollowingModel
from avsat.balance import oscillation_candidates
from avsat.orbits import (
    PeriodicOrbit,
    match_candidates,
    periodic_orbit_response,
    periodic_orbits,
    primary_orbit,
)
from avsat.piecewise import PiecewiseLinearLoop
from avsat.scenarios import (
    JUMP_AMPLITUDE,
    JUMP_FREQUENCY_HZ,
    default_model,
    jump_resonance,
)
from avsat.simulate import simulate_sinusoid, simulated_frequency_response

INF = math.inf
HZ = 2 * np.pi


def _sorted(values):
    values = np.asarray(values, dtype=complex)
    return values[np.lexsort((values.imag, np.abs(values)))]


# --------------------------------------------------------------------------
# linear regime


@pytest.mark.parametrize("model, f_hz, amplitude", [
    (default_model(), 0.1, 10.0),
    (default_model(), 0.5, 100.0),
    (default_model(accel=True, velocity=True), 0.3, 1.0),
    (default_model(accel=True, velocity=True), 0.05, 0.5),
    (CarFollowingModel(1.0, 0.4, 0.4, accel_limits=(-1, 1)), 0.2, 0.5),  # complex poles
    (CarFollowingModel(1.0, 1.0, 1.0), 0.15, 3.0),                        # double pole
])
def test_linear_regime_is_T_and_pole_exponentials(model, f_hz, amplitude):
    omega = HZ * f_hz
    (orbit,) = periodic_orbits(model, omega, amplitude, seeds=["rest", "linear"])
    assert orbit.modes == (("linear", "linear"),)
    assert_allclose(orbit.response, model.linear_frequency_response(omega),
                    rtol=0, atol=1e-10)
    a, period = model.linear_system().A, 2 * np.pi / omega
    assert_allclose(orbit.monodromy, expm(a * period), rtol=0, atol=1e-13)
    expected = np.exp(np.linalg.eigvals(a) * period)
    assert_allclose(np.poly(orbit.floquet_multipliers), np.poly(expected),
                    rtol=0, atol=1e-13)
    # A double pole's exponentials are only sqrt(eps)-conditioned.
    defective = model.k3**2 == 4 * model.k1
    assert_allclose(_sorted(orbit.floquet_multipliers), _sorted(expected),
                    rtol=0, atol=1e-7 if defective else 1e-10)
    assert orbit.stable and not orbit.marginal
    assert orbit.thd < 1e-9
    assert set(orbit.seeds) == {"rest", "linear"}


def test_zero_amplitude_is_the_zero_orbit():
    model = default_model(accel=True)
    (orbit,) = periodic_orbits(model, 1.0, 0.0)
    assert orbit.initial_state == (0.0, 0.0)
    assert orbit.response == complex(model.linear_frequency_response(1.0))


# --------------------------------------------------------------------------
# saturated orbits against integration


def _integrate(model, omega, amplitude, x0, t_end):
    """DOP853 (rtol 1e-12) on model.evaluate, restarted at every switch.

    The switches are located by solve_ivp's own event detection on the four
    switching functions, independently of avsat.piecewise; restarting there
    keeps the integrator off the kinks. Returns a callable x(t).
    """
    def signals(t, x):
        return model.evaluate(amplitude * np.sin(omega * t),
                              amplitude * omega * np.cos(omega * t), x[0], x[1])

    def rhs(t, x):
        s = signals(t, x)
        return [s["d_v_tilde"], s["d_p"]]

    events = []
    for sat, signal in ((model.accel_saturation, "a_cmd"),
                        (model.velocity_saturation, "v_tilde")):
        for limit in (sat.lower, sat.upper):
            if math.isfinite(limit):
                def event(t, x, signal=signal, limit=limit):
                    return signals(t, x)[signal] - limit
                event.terminal = True
                events.append(event)
    pieces, t, x = [], 0.0, np.asarray(x0, dtype=float)
    while t < t_end:
        sol = solve_ivp(rhs, (t, t_end), x, method="DOP853", rtol=1e-12,
                        atol=1e-12, dense_output=True, events=events)
        pieces.append((t, sol.t[-1], sol.sol))
        # Step just past the event so that it does not fire again at once.
        t_next = min(sol.t[-1] + 1e-12, t_end) if sol.status == 1 else t_end
        x = sol.sol(t_next) if sol.status == 1 else sol.y[:, -1]
        t = t_next

    def at(times):
        out = np.empty((2, len(times)))
        for i, time_ in enumerate(times):
            for start, stop, dense in pieces:
                if start <= time_ <= stop:
                    out[:, i] = dense(time_)
                    break
        return out

    return at


SATURATED = [
    ("accel", default_model(accel=True), 0.2, 20.0),
    ("velocity", default_model(velocity=True), 0.1, 30.0),
    ("both", default_model(accel=True, velocity=True), 0.3, 20.0),
    ("asymmetric", CarFollowingModel.from_speed_limits(
        1.0, 2.0, 1.0, speed_limits=(0, 20), equilibrium_speed=18,
        accel_limits=(-4, 1)), 0.15, 15.0),
]


@pytest.mark.parametrize("name, model, f_hz, amplitude", SATURATED,
                         ids=[case[0] for case in SATURATED])
def test_saturated_orbit_is_periodic_under_tight_integration(name, model, f_hz,
                                                             amplitude):
    omega = HZ * f_hz
    orbits = periodic_orbits(model, omega, amplitude)
    orbit = primary_orbit(orbits)
    assert orbit is not None and orbit.stable and len(orbit.switch_times) >= 2
    period = 2 * np.pi / omega
    reference = _integrate(model, omega, amplitude, orbit.initial_state, 3 * period)
    times = np.linspace(0, period, 51)
    signals = orbit.trajectory(times)
    for k in range(3):
        simulated = reference(times + k * period)
        assert_allclose(simulated[0], signals["v_tilde"], rtol=0, atol=1e-9)
        assert_allclose(simulated[1], signals["p"], rtol=0, atol=1e-9)


@pytest.mark.parametrize("name, model, f_hz, amplitude", SATURATED,
                         ids=[case[0] for case in SATURATED])
def test_rest_orbit_is_where_the_exact_flow_from_rest_settles(name, model, f_hz,
                                                              amplitude):
    omega = HZ * f_hz
    orbit = primary_orbit(periodic_orbits(model, omega, amplitude))
    assert "rest" in orbit.seeds
    loop = PiecewiseLinearLoop(model, omega)
    x = np.zeros(2)
    for _ in range(300):
        x = loop.propagate(x, amplitude).final_state[:2]
    assert_allclose(x, orbit.initial_state, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name, model, f_hz, amplitude", SATURATED,
                         ids=[case[0] for case in SATURATED])
def test_orbits_match_long_fast_simulations(name, model, f_hz, amplitude):
    """The fast backend from rest settles on the orbit reached from rest (F to
    1e-6), and started on the orbit it stays there."""
    omega = HZ * f_hz
    orbit = primary_orbit(periodic_orbits(model, omega, amplitude))
    simulated = simulated_frequency_response(model, omega, amplitude, rtol=1e-9,
                                             max_periods=2000)
    assert simulated.converged.all()
    assert_allclose(simulated.complex, orbit.response, rtol=0, atol=1e-6)
    # Started on the orbit, the fast backend stays on it, period after period.
    period = 2 * np.pi / omega
    times = np.linspace(0, 5 * period, 161)
    run = simulate_sinusoid(model, omega, amplitude, times,
                            initial_state=orbit.initial_state, steps_per_period=1024)
    signals = orbit.trajectory(np.mod(times, period))
    assert_allclose(run.outputs["p"], signals["p"], rtol=0, atol=1e-6)
    assert_allclose(run.outputs["v_tilde"], signals["v_tilde"], rtol=0, atol=1e-6)


def test_stable_orbits_are_the_simulated_steady_states():
    """Jump resonance of the seed's truck: simulations from rest and from the
    DF candidates settle on exactly the two stable orbits."""
    model, omega, amplitude = jump_resonance()
    orbits = periodic_orbits(model, omega, amplitude)
    simulated = simulated_frequency_response(
        model, omega, amplitude, initial_state="candidates", rtol=1e-9,
        max_periods=2000)
    steady = sorted(simulated.candidates[0], key=lambda state: abs(state.response))
    stable = [orbit for orbit in orbits if orbit.stable]
    assert len(steady) == len(stable) == 2
    for state, orbit in zip(steady, stable, strict=True):
        assert_allclose(state.response, orbit.response, rtol=0, atol=1e-6)
        assert state.from_rest == ("rest" in orbit.seeds)


def test_newton_converges_quadratically():
    model = default_model(accel=True, velocity=True)
    for f_hz, amplitude in ((0.2, 20.0), (0.45, 30.0), (0.1, 40.0)):
        (orbit,) = periodic_orbits(model, HZ * f_hz, amplitude, seeds="linear")
        relative = np.array(orbit.residual_history) / (1 + amplitude)
        assert relative[-1] < 1e-12
        pairs = [(a, b) for a, b in itertools.pairwise(relative)
                 if a < 1e-2 and b > 1e-14]
        assert pairs, orbit.residual_history
        for before, after in pairs:
            assert after <= 10 * before**2


# --------------------------------------------------------------------------
# windup: neutral orbits


def test_windup_orbit_is_neutral_and_never_settles():
    """Both limits, 0.1 Hz, R = 8 a_bound: the orbit never visits the fully
    linear mode, the only one with damping (trace k3), so the period map
    preserves area: multipliers on the unit circle, no periodic steady state."""
    model, omega, amplitude = default_model(accel=True, velocity=True), HZ * 0.1, 40.0
    (orbit,) = periodic_orbits(model, omega, amplitude)
    assert orbit.marginal and not orbit.stable
    assert ("linear", "linear") not in orbit.modes
    assert_allclose(np.abs(orbit.floquet_multipliers), 1.0, rtol=0, atol=1e-9)
    assert_allclose(np.linalg.det(orbit.monodromy), 1.0, rtol=0, atol=1e-12)
    assert orbit.accel_regime == "both" and orbit.velocity_regime == "both"
    loop = PiecewiseLinearLoop(model, omega)
    x, distances = np.zeros(2), []
    for _ in range(200):
        x = loop.propagate(x, amplitude).final_state[:2]
        distances.append(np.linalg.norm(x - orbit.initial_state))
    assert min(distances[100:]) > 0.5      # circles the orbit, never reaches it
    simulated = simulated_frequency_response(model, omega, amplitude,
                                             max_periods=100)
    assert not simulated.converged.any()


def test_lagged_windup_orbit_is_unstable_and_found_from_rest():
    """The same point with a 0.3 s actuator lag: the windup orbit's complex
    multipliers leave the unit circle (1.0054), and the run from rest circles
    the orbit without settling. The rest seed hands over to Newton once the
    run stops settling, and reaches the orbit that Newton reaches from the
    end of the full 200-period run."""
    model = CarFollowingModel(1, 2, 1, accel_limits=(-5, 5), velocity_limits=(-10, 10),
                              actuator_lag=0.3)
    omega, amplitude = HZ * 0.1, 40.0
    (orbit,) = periodic_orbits(model, omega, amplitude)
    assert "rest" in orbit.seeds
    assert not orbit.stable and not orbit.marginal
    moduli = np.abs(orbit.floquet_multipliers)
    assert moduli[0] > 1 + 1e-3
    assert_allclose(moduli[:2], 1.00539, rtol=0, atol=1e-5)
    loop = PiecewiseLinearLoop(model, omega)
    x, distances = np.zeros(3), []
    for _ in range(200):
        x = loop.propagate(x, amplitude).final_state[:3]
        distances.append(np.max(np.abs(x - orbit.initial_state)))
    assert min(distances[100:]) > 0.5      # circles the orbit, never reaches it
    (late,) = periodic_orbits(model, omega, amplitude, seeds=x)
    assert_allclose(late.initial_state, orbit.initial_state, rtol=0, atol=1e-9)
    assert_allclose(_sorted(late.floquet_multipliers),
                    _sorted(orbit.floquet_multipliers), rtol=0, atol=1e-9)


@pytest.mark.parametrize("lag, f_hz, amplitude", [
    (0.0, 0.0575, 24.15625), (0.2, 0.07, 16.84375)])
@pytest.mark.parametrize("transient_periods", [0, 1, 8])
def test_rest_transient_that_settles_is_continued_to_its_orbit(lag, f_hz, amplitude,
                                                              transient_periods):
    """Points of the lag maps of `avsat.reproduce` where Newton from the state
    after 8 periods from rest converges to no orbit: the transient is
    continued (the hand-over to Newton does not cut it short, from any first
    run length), and the orbit labelled 'rest' is stable and is where a
    300-period run from rest settles."""
    model = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2), actuator_lag=lag)
    omega = HZ * f_hz
    assert periodic_orbits(model, omega, amplitude, seeds="rest",
                           max_transient_periods=8) == []
    (orbit,) = periodic_orbits(model, omega, amplitude, seeds="rest",
                               transient_periods=transient_periods)
    assert orbit.stable and orbit.seeds == ("rest",)
    loop = PiecewiseLinearLoop(model, omega)
    x = np.zeros(loop.n_states)
    for _ in range(300):
        x = loop.propagate(x, amplitude).final_state[:loop.n_states]
    assert_allclose(x, orbit.initial_state, rtol=0, atol=1e-9)


def test_transient_settles_within_the_budget_only_if_it_changes_fast_enough():
    from avsat.orbit_search import _can_still_settle

    # Shrinking by 0.9 a period for 8 periods: a factor 100 in 44 periods.
    assert _can_still_settle(1.0, 0.9**8, 8, 44, 100.0)
    assert not _can_still_settle(1.0, 0.9**8, 8, 43, 100.0)
    # Growing as fast (leaving an unstable orbit) counts the same.
    assert _can_still_settle(1.0, 0.9**-8, 8, 44, 100.0)
    # About constant (circling a torus), or nothing to compare.
    assert not _can_still_settle(0.2, 0.19, 16, 168, 100.0)
    for previous, latest in ((0.0, 0.1), (0.1, 0.0), (math.inf, 0.1), (0.1, math.nan)):
        assert not _can_still_settle(previous, latest, 8, 100, 100.0)


# --------------------------------------------------------------------------
# three candidates: IDF verdicts against Floquet multipliers

THREE = {
    # name: (gains, accel_limits, velocity_limits, f [Hz], R [m],
    #        IDF verdicts, Floquet verdicts) for the small, middle, large candidate
    "accel, kd=2 kv=0.5 tau=0.1": ((2, 0.5, 0.1), (-5, 5), (-INF, INF), 0.14, 3.9467,
                                   "SUS", "SUS"),
    "accel, kd=0.5 kv=0.3 tau=0.5": ((0.5, 0.3, 0.5), (-5, 5), (-INF, INF), 0.06,
                                     20.608, "SUS", "SUS"),
    "accel, kd=1 kv=0.4 tau=0.4": ((1, 0.4, 0.4), (-5, 5), (-INF, INF), 0.06, 31.15,
                                   "SUS", "SUS"),
    "both, kd=1 kv=0.5 tau=0.2": ((1, 0.5, 0.2), (-1, 1), (-10, 10), 0.04, 16.76,
                                  "SUS", "SUS"),
    "both, kd=2 kv=0.5 tau=0.1": ((2, 0.5, 0.1), (-5, 5), (-10, 10), 0.1, 3.9467,
                                  "SUS", "SUM"),
    "both, seed's truck": ((1, 0.4, 0.4), (-1, 1), (-10, 10), 0.02, 20.6,
                           "SUS", "SUM"),
    "both, seed's truck, scenarios.jump_resonance()": (
        None, None, None, JUMP_FREQUENCY_HZ, JUMP_AMPLITUDE, "SUS", "SUS"),
}


def _letter(stable, marginal):
    return "M" if marginal else "S" if stable else "U"


@pytest.mark.parametrize("name", sorted(THREE))
def test_idf_against_floquet_on_three_candidates(name):
    gains, accel, velocity, f_hz, amplitude, idf, floquet = THREE[name]
    if gains is None:
        model, omega, amplitude = jump_resonance()
    else:
        model = CarFollowingModel(*gains, accel_limits=accel,
                                  velocity_limits=velocity)
        omega = HZ * f_hz
    candidates = oscillation_candidates(model, omega, amplitude)
    orbits = periodic_orbits(model, omega, amplitude, candidates=candidates)
    assert len(candidates) == 3 and len(orbits) == 3
    matched = [orbit for _, orbit in match_candidates(candidates, orbits)]
    assert "".join(_letter(c.stable, c.marginal) for c in candidates) == idf
    assert "".join(_letter(o.stable, o.marginal) for o in matched) == floquet
    # The middle one is a saddle: one real multiplier outside the unit circle.
    saddle = matched[1]
    assert abs(saddle.floquet_multipliers[0].imag) < 1e-12
    assert abs(saddle.floquet_multipliers[0]) > 1 > abs(saddle.floquet_multipliers[1])


@pytest.mark.parametrize("amplitude, n_candidates, n_orbits", [
    (140.0, 1, 1), (162.7, 3, 1), (200.0, 3, 3)])
def test_df_misplaces_the_fold(amplitude, n_candidates, n_orbits):
    """Default gains, a in +-5 m/s^2, 0.02 Hz: the DF's large pair appears at
    R = 147.4 m, the exact pair of orbits only at R = 181.1 m."""
    model, omega = default_model(accel=True), HZ * 0.02
    candidates = oscillation_candidates(model, omega, amplitude)
    orbits = periodic_orbits(model, omega, amplitude, candidates=candidates)
    assert (len(candidates), len(orbits)) == (n_candidates, n_orbits)


# --------------------------------------------------------------------------
# the record


def test_orbit_record_fields_and_trajectory():
    model = CarFollowingModel.from_speed_limits(
        1.0, 2.0, 1.0, speed_limits=(0, 20), equilibrium_speed=18,
        accel_limits=(-4, 1))
    omega, amplitude = HZ * 0.15, 15.0
    orbit = primary_orbit(periodic_orbits(model, omega, amplitude))
    assert isinstance(orbit, PeriodicOrbit)
    n = 8192
    times = np.arange(n + 1) * (2 * np.pi / omega) / n
    sig = orbit.trajectory(times)
    assert sig["a"].max() <= 1.0 and sig["a"].min() >= -4.0
    assert sig["v"].max() <= 2.0 and sig["v"].min() >= -18.0
    assert_allclose([sig["v_tilde"][-1], sig["p"][-1]], orbit.initial_state,
                    rtol=0, atol=1e-9)
    # First harmonics and means against the sampled orbit.
    def harmonic(x):
        return 2 * np.mean(x[:-1] * np.exp(-1j * omega * times[:-1])) * 1j
    assert_allclose(harmonic(sig["p"]) / amplitude, orbit.response, rtol=0, atol=1e-9)
    velocity = harmonic(sig["v_tilde"])
    # Sampling errors: v_tilde has kinks in its second derivative, a_cmd in
    # its first.
    assert_allclose(abs(velocity), orbit.velocity_amplitude, rtol=0, atol=1e-9)
    assert_allclose(np.angle(velocity), orbit.velocity_phase, rtol=0, atol=1e-9)
    accel = harmonic(sig["a_cmd"])
    assert_allclose(abs(accel), orbit.accel_amplitude, rtol=0, atol=1e-7)
    assert_allclose(np.angle(accel), orbit.accel_phase, rtol=0, atol=1e-7)
    assert_allclose(np.mean(sig["p"][:-1]), orbit.mean_position, rtol=0, atol=1e-9)
    assert_allclose(np.mean(sig["v_tilde"][:-1]), orbit.mean_velocity_state,
                    rtol=0, atol=1e-9)
    # The integrators force zero-mean saturated signals; asymmetric limits
    # move the means of the saturation inputs.
    assert_allclose([np.mean(sig["a"][:-1]), np.mean(sig["v"][:-1])], 0.0,
                    rtol=0, atol=1e-6)
    assert_allclose(np.mean(sig["a_cmd"][:-1]), -model.k1 * orbit.mean_position,
                    rtol=0, atol=1e-6)
    assert abs(orbit.mean_position) > 1.0    # a_cmd is biased by k1 times this
    # The switching structure: modes change at the listed instants.
    assert len(orbit.modes) == len(orbit.switch_times) + 1
    assert all(np.diff(orbit.switch_times) > 0)
    assert orbit.accel_regime in ("lower", "upper", "both")
    with pytest.raises(ValueError, match="times must lie in"):
        orbit.trajectory([-1.0])


def test_subharmonic_search_contains_the_harmonic_orbit():
    model, omega, amplitude = default_model(accel=True), HZ * 0.2, 20.0
    (single,) = periodic_orbits(model, omega, amplitude, seeds="rest")
    (double,) = periodic_orbits(model, omega, amplitude, seeds="rest", periods=2)
    assert double.periods == 2
    assert_allclose(double.response, single.response, rtol=0, atol=1e-10)
    assert_allclose(np.abs(double.floquet_multipliers),
                    np.abs(single.floquet_multipliers) ** 2, rtol=0, atol=1e-10)


def test_explicit_state_seeds_are_merged():
    model, omega, amplitude = default_model(accel=True), HZ * 0.2, 20.0
    (orbit,) = periodic_orbits(model, omega, amplitude, seeds="rest")
    near = np.add(orbit.initial_state, [[0.1, 0.0], [0.0, -0.1]])
    (again,) = periodic_orbits(model, omega, amplitude, seeds=near)
    assert again.seeds == ("state 0", "state 1")
    assert_allclose(again.initial_state, orbit.initial_state, rtol=0, atol=1e-9)


@pytest.mark.parametrize("kwargs, error, message", [
    (dict(omega=0.0), ValueError, "omega must be finite and > 0"),
    (dict(omega=-1.0), ValueError, "omega must be finite and > 0"),
    (dict(omega=math.nan), ValueError, "omega must be finite and > 0"),
    (dict(omega=[1.0, 2.0]), ValueError, "real scalars"),
    (dict(amplitude=-1.0), ValueError, "amplitude must be finite and >= 0"),
    (dict(amplitude=INF), ValueError, "amplitude must be finite and >= 0"),
    (dict(seeds="bogus"), ValueError, "seeds must be among"),
    (dict(seeds=[[1.0, 2.0, 3.0]]), ValueError, r"shaped \(n, 2\)"),
    (dict(periods=0), ValueError, "periods must be an integer >= 1"),
    (dict(max_iterations=0), ValueError, "max_iterations must be an integer >= 1"),
    (dict(tol=0.0), ValueError, "tol must be > 0"),
    (dict(marginal_tolerance=-1.0), ValueError, "marginal_tolerance must be >= 0"),
    (dict(model=default_model(accel=True, actuation_delay=0.3)), NotImplementedError,
     "actuation_delay"),
    (dict(bogus=1), TypeError, "bogus"),
])
def test_bad_arguments(kwargs, error, message):
    args = dict(model=default_model(accel=True), omega=1.0, amplitude=5.0)
    args.update(kwargs)
    with pytest.raises(error, match=message):
        periodic_orbits(args.pop("model"), args.pop("omega"), args.pop("amplitude"),
                        **args)


# --------------------------------------------------------------------------
# grid response


def test_orbit_response_grid():
    model = default_model(accel=True, velocity=True)
    omega = HZ * np.array([0.1, 0.3, 0.5])
    amplitude = np.array([0.5, 20.0, 40.0])
    resp = periodic_orbit_response(model, omega, amplitude, seeds="rest")
    assert resp.method == "orbit" and resp.shape == (3, 3)
    assert_allclose(resp.complex[0], model.linear_frequency_response(omega),
                    rtol=0, atol=1e-10)
    assert resp.converged.all()
    # 0.1 Hz at R = 40 m is the neutral windup orbit.
    assert resp.marginal[2, 0] and not resp.marginal[1, 1]
    assert_allclose(resp.max_multiplier[2, 0], 1.0, rtol=0, atol=1e-9)
    assert resp.n_orbits.shape == (3, 3) and resp.thd.shape == (3, 3)
    assert isinstance(resp.candidates[1][1][0], PeriodicOrbit)
    with ThreadPoolExecutor(2) as pool:
        parallel = periodic_orbit_response(model, omega, amplitude, seeds="rest",
                                           executor=pool, chunk_size=2)
    assert np.array_equal(parallel.complex, resp.complex)
    single = periodic_orbit_response(model, omega, 20.0, seeds="rest")
    assert single.shape == (3,)
    assert np.array_equal(single.complex, resp.complex[1])


@pytest.mark.parametrize("kwargs, error, message", [
    (dict(omega=[0.0, 1.0]), ValueError, "omega must be 1-D, finite and > 0"),
    (dict(amplitude=[[1.0]]), ValueError, "amplitude must be a scalar or 1-D"),
    (dict(amplitude=-1.0), ValueError, "amplitude must be a scalar or 1-D"),
    (dict(bogus=1), TypeError, "bogus"),
    (dict(primary="largest"), ValueError, "primary must be one of"),
    (dict(model=default_model(accel=True, actuation_delay=0.3)), NotImplementedError,
     "actuation_delay"),
])
def test_grid_bad_arguments(kwargs, error, message):
    args = dict(model=default_model(accel=True), omega=[1.0], amplitude=5.0)
    args.update(kwargs)
    with pytest.raises(error, match=message):
        periodic_orbit_response(args.pop("model"), args.pop("omega"),
                                args.pop("amplitude"), **args)


# --------------------------------------------------------------------------
# saddles between coexisting stable orbits


@pytest.mark.parametrize("model, f_hz, amplitude", [
    # The DF has one candidate here; Newton from the segment between the
    # two stable orbits reaches the saddle.
    (default_model(accel=True, velocity=True), 0.1, 19.0),
    # No guess reaches the saddle (multiplier 42): found by edge tracking.
    (CarFollowingModel(1, 0.5, 0.2, accel_limits=(-1, 1),
                       velocity_limits=(-10, 10)), 0.04, 16.76),
])
def test_saddle_between_two_stable_orbits(model, f_hz, amplitude):
    orbits = periodic_orbits(model, HZ * f_hz, amplitude)
    assert [orbit.stable for orbit in orbits] == [True, False, True]
    saddle = orbits[1]
    assert "edge" in saddle.seeds
    multipliers = np.abs(saddle.floquet_multipliers)
    assert multipliers[0] > 1 > multipliers[1]
    assert_allclose(np.imag(saddle.floquet_multipliers), 0.0, rtol=0, atol=1e-12)
    assert saddle.residual <= 1e-11 * (1 + amplitude + np.max(np.abs(
        saddle.initial_state)))
    without = periodic_orbits(model, HZ * f_hz, amplitude, saddles=False)
    assert [orbit.stable for orbit in without] == [True, True]


# --------------------------------------------------------------------------
# bias-aware seeds for asymmetric limits


def _same_orbit_in(orbit, orbits):
    return any(np.allclose(orbit.initial_state, other.initial_state, rtol=0,
                           atol=1e-7 * (1 + np.max(np.abs(orbit.initial_state))))
               for other in orbits)


@pytest.mark.parametrize("model, f_hz, amplitude, n_df, n_all", [
    # The seed's truck gains with a in [-4, 1]: the plain DF's three
    # candidates all lead Newton to the small orbit; the bias-aware large
    # candidate reaches the large one, and the saddle between them follows.
    (CarFollowingModel(1, 0.4, 0.4, accel_limits=(-4, 1)), 0.04, 20.0, 1, 3),
    # v~ in [-18, 2], a in [-4, 1]: one orbit, reached from both kinds.
    (CarFollowingModel.from_speed_limits(1.0, 2.0, 1.0, speed_limits=(0, 20),
                                         equilibrium_speed=18,
                                         accel_limits=(-4, 1)), 0.15, 15.0, 1, 1),
])
def test_asymmetric_limits_also_seed_from_bias_aware_candidates(model, f_hz, amplitude,
                                                                n_df, n_all):
    omega = HZ * f_hz
    plain = periodic_orbits(model, omega, amplitude,
                            candidates=oscillation_candidates(model, omega, amplitude))
    orbits = periodic_orbits(model, omega, amplitude)
    assert (len(plain), len(orbits)) == (n_df, n_all)
    assert all(_same_orbit_in(orbit, orbits) for orbit in plain)
    assert any(seed.startswith("didf candidate") for orbit in orbits
               for seed in orbit.seeds)
    # The grid path seeds the same way.
    (point,) = periodic_orbit_response(model, [omega], amplitude).candidates
    assert [o.seeds for o in point] == [o.seeds for o in orbits]


def test_symmetric_limits_seed_from_plain_candidates_only():
    model, omega, amplitude = default_model(accel=True, velocity=True), HZ * 0.3, 20.0
    orbits = periodic_orbits(model, omega, amplitude)
    seeds = [seed for orbit in orbits for seed in orbit.seeds]
    assert seeds == ["rest", "candidate 0"]


def test_early_fate_agrees_with_reaching_the_attractor():
    """Edge tracking decides a point's fate once its steps follow an
    attractor's linearised period map; that must name the attractor its
    orbit actually reaches (within 0.02 scaled, the plain rule)."""
    from avsat.orbits import _fate, _loop

    model = CarFollowingModel(1, 0.5, 0.2, accel_limits=(-1, 1),
                              velocity_limits=(-10, 10))
    omega, amplitude = HZ * 0.04, 16.76
    stable = [o for o in periodic_orbits(model, omega, amplitude) if o.stable]
    attractors = [np.array(o.initial_state) for o in stable]
    monodromies = [o.monodromy for o in stable]
    loop = _loop(model, omega, 1)
    first, second = attractors
    normal = np.array([first[1] - second[1], second[0] - first[0]])
    rng = np.random.default_rng(0)
    fates = {0: 0, 1: 0}
    # The edge crosses the segment at about 0.11 of the way.
    for along, across in zip(rng.uniform(-0.3, 0.5, 30), rng.normal(0, 0.1, 30),
                             strict=True):
        x = first + along * (second - first) + across * normal
        fate = _fate(loop, x, amplitude, attractors)
        assert fate is not None
        assert _fate(loop, x, amplitude, attractors, monodromies) == fate
        fates[fate] += 1
    assert min(fates.values()) >= 3      # both basins sampled


# --------------------------------------------------------------------------
# any loop: the composed loop, lagged and jerk-limited loops

# The seed's controller of the issue, with a 0.5 s actuator lag.
KD, KV, TIME_GAP, LAG = 0.8, 1.0, 1.2, 0.5
#: At 0.05 Hz and this leader amplitude [m], without the lag the loop has two
#: stable orbits (|F| = 0.942 from rest, |F| = 1.022) and a saddle; with the
#: lag the follower settles from rest on one orbit with |F| = 1.010.
COEXISTING_AMPLITUDE = 30.0


def _composed(kff=0.0, velocity=(-INF, INF), jerk=(-INF, INF)):
    """The issue's loop composed from blocks (states: a, v_tilde, p)."""
    k1, k2, k3 = KD, KV, -KV - KD * TIME_GAP
    return avsat.SaturatedLoop([
        ct.ss([], [], [], [[k1, k2, kff, -k1, k3]],
              inputs=["p_lead", "v_lead", "a_lead", "p", "v"], outputs=["a_cmd"],
              name="controller"),
        avsat.SaturationBlock(avsat.Saturation(-3, 2), input="a_cmd", output="a_sat",
                              name="sat_a"),
        ct.ss([], [], [], [[1 / LAG, -1 / LAG]], inputs=["a_sat", "a"],
              outputs=["j_cmd"], name="lag_gain"),
        avsat.SaturationBlock(avsat.Saturation(*jerk), input="j_cmd", output="j",
                              name="sat_j"),
        ct.tf([1], [1, 0], inputs="j", outputs="a", name="lag_int"),
        ct.tf([1], [1, 0], inputs="a", outputs="v_tilde", name="speed_int"),
        avsat.SaturationBlock(avsat.Saturation(*velocity), input="v_tilde",
                              output="v", name="sat_v"),
        ct.tf([1], [1, 0], inputs="v", outputs="p", name="position_int"),
    ])


def _lagged(kff=0.0, velocity=(-INF, INF), jerk=(-INF, INF), lag=LAG):
    return CarFollowingModel(KD, KV, TIME_GAP, accel_limits=(-3, 2),
                             velocity_limits=velocity, actuator_lag=lag,
                             feedforward_gain=kff, jerk_limits=jerk)


# The composed loop's states in the model's order (v_tilde, p, a).
_MODEL_ORDER = ("speed_int_x[0]", "position_int_x[0]", "lag_int_x[0]")

COMPOSED = {
    # name: (options, f [Hz], R [m], regimes of (accel, speed, jerk) limits)
    "lag": ({}, 0.1, 10.0, ("both", "linear", "linear")),
    "lag, speed limits": (dict(velocity=(-6, 4)), 0.1, 10.0,
                          ("both", "upper", "linear")),
    "feed-forward, lag": (dict(kff=0.3), 0.1, 10.0, ("both", "linear", "linear")),
    "lag, jerk limit": (dict(jerk=(-3, 3)), 0.2, 5.0, ("both", "linear", "both")),
}


@pytest.mark.parametrize("name", sorted(COMPOSED))
def test_composed_loop_has_the_orbits_of_the_model(name):
    options, f_hz, amplitude, regimes = COMPOSED[name]
    omega = HZ * f_hz
    composed = periodic_orbits(_composed(**options), omega, amplitude)
    model = periodic_orbits(_lagged(**options), omega, amplitude)
    assert len(composed) == len(model) >= 1
    assert tuple(primary_orbit(model).regime_of(f"{role}_saturation")
                 for role in ("accel", "velocity", "jerk")) == regimes
    for a, b in zip(composed, model, strict=True):
        assert_allclose(a.response, b.response, rtol=0, atol=1e-10)
        assert_allclose(_sorted(a.floquet_multipliers), _sorted(b.floquet_multipliers),
                        rtol=0, atol=1e-9)
        assert (a.stable, a.marginal) == (b.stable, b.marginal)
        assert (a.accel_regime, a.velocity_regime) == (b.accel_regime,
                                                       b.velocity_regime)
        assert len(a.initial_state) == 3 and b.state_labels == ("v_tilde", "p", "a")
        order = [a.state_labels.index(label) for label in _MODEL_ORDER]
        assert_allclose(np.array(a.initial_state)[order], b.initial_state, rtol=0,
                        atol=1e-9)
        assert_allclose(a.accel_amplitude, b.accel_amplitude, rtol=0, atol=1e-9)
        assert_allclose(a.switch_times, b.switch_times, rtol=0, atol=1e-9)


def _integrate_loop(loop, omega, amplitude, x0, t_end, *, rtol=1e-12):
    """DOP853 on loop.view.evaluate, restarted at every switch.

    The switches are located by solve_ivp's event detection on each bounded
    saturation's input at each finite limit, independently of
    avsat.piecewise. Returns a callable x(t) (n, len(t)).
    """
    view = loop.view
    last = {}

    def evaluate(t, x):
        key = (t, x.tobytes())
        if key not in last:
            last.clear()
            s = amplitude * np.sin(omega * t)
            lead = [s, amplitude * omega * np.cos(omega * t), -omega**2 * s]
            last[key] = view.evaluate(x, lead)
        return last[key]

    events = []
    for i, sat in enumerate(view.saturation_objects):
        for limit in (sat.lower, sat.upper):
            if math.isfinite(limit):
                def event(t, x, i=i, limit=limit):
                    return evaluate(t, x)["y"][i] - limit
                event.terminal = True
                events.append(event)
    pieces, t, x = [], 0.0, np.asarray(x0, dtype=float)
    while t < t_end:
        sol = solve_ivp(lambda t, x: evaluate(t, x)["dx"], (t, t_end), x,
                        method="DOP853", rtol=rtol, atol=rtol, dense_output=True,
                        events=events)
        pieces.append((t, sol.sol))
        t_next = min(sol.t[-1] + 1e-12, t_end) if sol.status == 1 else t_end
        x = sol.sol(t_next) if sol.status == 1 else sol.y[:, -1]
        t = t_next
    starts = np.array([start for start, _ in pieces])

    def at(times):
        times = np.atleast_1d(np.asarray(times, dtype=float))
        index = np.maximum(np.searchsorted(starts, times, side="right") - 1, 0)
        return np.column_stack([pieces[k][1](time_) for k, time_ in
                                zip(index, times, strict=True)])

    return at


@pytest.mark.parametrize("loop, f_hz, amplitude", [
    (_lagged(), 0.1, 10.0),
    (_composed(kff=0.3, velocity=(-6, 4), jerk=(-3, 3)), 0.1, 10.0),
], ids=["lag", "composed jerk loop"])
def test_three_state_orbit_is_periodic_under_tight_integration(loop, f_hz, amplitude):
    omega = HZ * f_hz
    orbit = primary_orbit(periodic_orbits(loop, omega, amplitude))
    assert orbit.stable and len(orbit.switch_times) >= 4
    period = 2 * np.pi / omega
    reference = _integrate_loop(loop, omega, amplitude, orbit.initial_state,
                                3 * period)
    times = np.linspace(0, period, 51)
    signals = orbit.trajectory(times)
    exact = np.array([signals[label] for label in orbit.state_labels])
    for k in range(3):
        assert_allclose(reference(times + k * period), exact, rtol=0, atol=1e-9)


def _fate_near(loop, omega, amplitude, orbit, rng, periods):
    """Distances to the orbit, at whole periods, of a DOP853 run started
    near it, relative to the start's (a random perturbation of 1e-3 of the
    state's size)."""
    x0 = np.array(orbit.initial_state)
    offset = rng.normal(size=x0.size)
    offset *= 1e-3 * (1 + np.max(np.abs(x0))) / np.linalg.norm(offset)
    run = _integrate_loop(loop, omega, amplitude, x0 + offset,
                          periods * 2 * np.pi / omega, rtol=1e-10)
    states = run(np.arange(periods + 1) * 2 * np.pi / omega)
    return np.linalg.norm(states - x0[:, None], axis=0) / np.linalg.norm(offset)


VERDICTS = {
    # name: (loop, f [Hz], R [m], Floquet verdicts by increasing |F|)
    "lag, coexisting orbits": (_lagged(), 0.05, 28.0, "SUS"),
    "no lag, coexisting orbits": (_lagged(lag=0.0), 0.05, COEXISTING_AMPLITUDE,
                                  "SUS"),
    "composed jerk loop": (_composed(kff=0.3, velocity=(-6, 4), jerk=(-3, 3)),
                           0.1, 10.0, "S"),
    "composed jerk loop, unstable": (_composed(kff=0.3, velocity=(-6, 4),
                                               jerk=(-3, 3)), 0.05, 20.0, "U"),
}


@pytest.mark.parametrize("name", sorted(VERDICTS))
def test_floquet_verdicts_agree_with_simulations_started_near_the_orbits(name):
    """Started near a stable orbit, DOP853 on view.evaluate comes back (the
    distance shrinks 10 x and is still shrinking); near an unstable one it
    leaves (grows 30 x)."""
    loop, f_hz, amplitude, verdicts = VERDICTS[name]
    omega = HZ * f_hz
    orbits = periodic_orbits(loop, omega, amplitude)
    assert "".join(_letter(o.stable, o.marginal) for o in orbits) == verdicts
    rng = np.random.default_rng(3)
    for orbit in orbits:
        mu = orbit.max_multiplier
        if orbit.stable:
            periods = min(max(math.ceil(math.log(1e-2) / math.log(mu)), 4), 15)
            distance = _fate_near(loop, omega, amplitude, orbit, rng, periods)
            assert distance[-1] < 0.1, (orbit.floquet_multipliers, distance)
            assert distance[-1] < 0.5 * distance[periods // 2]
        else:
            periods = min(math.ceil(math.log(1e3) / math.log(mu)), 15)
            distance = _fate_near(loop, omega, amplitude, orbit, rng, periods)
            assert distance.max() > 30, (orbit.floquet_multipliers, distance)


def test_coexisting_orbits_with_and_without_the_lag():
    """The issue's point: kd = 0.8, kv = 1, tau = 1.2 s, a in [-3, 2] m/s^2,
    0.05 Hz. Without the lag the exact orbits are a small stable one (from
    rest, |F| < 1), a saddle, and a second stable one with |F| > 1 (the DF's
    jump resonance); with a 0.5 s lag the follower settles from rest on an
    orbit with |F| > 1."""
    omega, amplitude = HZ * 0.05, COEXISTING_AMPLITUDE
    small, saddle, large = periodic_orbits(_lagged(lag=0.0), omega, amplitude)
    assert "rest" in small.seeds and small.stable and small.magnitude < 1
    assert not saddle.stable and not saddle.marginal
    assert large.stable and large.magnitude > 1
    assert_allclose([small.magnitude, large.magnitude], [0.942, 1.0216], rtol=0,
                    atol=5e-4)
    lagged = _lagged()
    orbit = primary_orbit(periodic_orbits(lagged, omega, amplitude))
    assert "rest" in orbit.seeds and orbit.stable
    assert_allclose(orbit.magnitude, 1.0097, rtol=0, atol=5e-4)
    loop = PiecewiseLinearLoop(lagged, omega)
    x = np.zeros(3)
    for _ in range(120):
        x = loop.propagate(x, amplitude).final_state[:3]
    assert_allclose(x, orbit.initial_state, rtol=0, atol=1e-8)


def test_general_record_fields_on_a_composed_loop():
    loop = _composed(kff=0.3, velocity=(-6, 4), jerk=(-3, 3))
    omega, amplitude = HZ * 0.1, 10.0
    orbit = primary_orbit(periodic_orbits(loop, omega, amplitude))
    view = loop.view
    assert orbit.state_labels == view.state_labels
    assert orbit.saturation_names == view.saturation_names == ("sat_v", "sat_a",
                                                               "sat_j")
    assert orbit.mode_saturations == ("sat_a", "sat_v", "sat_j")
    assert orbit.regimes == {"sat_v": "upper", "sat_a": "both", "sat_j": "both"}
    assert orbit.velocity_regime == "upper" and orbit.accel_regime == "both"
    n = 8192
    times = np.arange(n + 1) * (2 * np.pi / omega) / n
    sig = orbit.trajectory(times)
    assert {"t", "p_lead", "v_lead", "a_lead", "a_cmd", "a_sat", "j_cmd", "j", "v",
            "p", "d_lag_int_x[0]"} <= set(sig)
    assert sig["j"].max() <= 3 and sig["a_sat"].min() >= -3

    def harmonic(x):
        return 2 * np.mean(x[:-1] * np.exp(-1j * omega * times[:-1])) * 1j

    assert_allclose(harmonic(sig["p"]) / amplitude, orbit.response, rtol=0, atol=1e-9)
    for name, amp, phase, bias in zip(orbit.saturation_names, orbit.input_amplitudes,
                                      orbit.input_phases, orbit.input_biases,
                                      strict=True):
        signal = sig[view.saturation_inputs[view.saturation_names.index(name)]]
        # Sampling error: the inputs have kinks in a derivative.
        assert_allclose(abs(harmonic(signal)), amp, rtol=0, atol=1e-6)
        assert_allclose(np.angle(harmonic(signal)), phase, rtol=0, atol=1e-6)
        assert_allclose(np.mean(signal[:-1]), bias, rtol=0, atol=1e-6)
    for label, mean, phasor in zip(orbit.state_labels, orbit.mean_state,
                                   orbit.state_phasors, strict=True):
        assert_allclose(np.mean(sig[label][:-1]), mean, rtol=0, atol=1e-8)
        assert_allclose(harmonic(sig[label]), phasor, rtol=0, atol=1e-8)
    assert orbit.accel_amplitude == orbit.input_amplitudes[1]
    assert orbit.mean_velocity_state == orbit.input_biases[0]
    # The switching structure by name.
    events = orbit.switch_events
    assert [t for t, *_ in events] == sorted(t for t, *_ in events)
    assert {name for _, name, _, _ in events} == {"sat_v", "sat_a", "sat_j"}
    for t, _, before, after in events:
        assert t in orbit.switch_times and before != after
        assert "linear" in (before, after)


def test_a_loop_without_a_speed_limit_role_reports_nan():
    """The example of SaturatedLoop: one saturation, no block outputs v."""
    loop = avsat.SaturatedLoop([
        ct.ss([], [], [], [[0.8, 1.0, -0.8, -1.96]],
              inputs=["p_lead", "v_lead", "p", "v"], outputs=["a_cmd"],
              name="controller"),
        avsat.SaturationBlock(avsat.Saturation(-3, 2), "a_cmd", "a_sat"),
        ct.tf([1], [0.5, 1], inputs="a_sat", outputs="a", name="lag"),
        ct.tf([1], [1, 0], inputs="a", outputs="v", name="speed"),
        ct.tf([1], [1, 0], inputs="v", outputs="p", name="position"),
    ])
    orbit = primary_orbit(periodic_orbits(loop, HZ * 0.1, 10.0))
    assert orbit.accel_regime == "both" and orbit.velocity_regime == "linear"
    assert math.isnan(orbit.velocity_amplitude) and math.isnan(orbit.velocity_phase)
    assert math.isnan(orbit.mean_velocity_state)
    assert_allclose(orbit.response, periodic_orbits(_lagged(), HZ * 0.1, 10.0)[0]
                    .response, rtol=0, atol=1e-10)


def test_seeds_fall_back_to_the_linear_response(monkeypatch):
    """Candidates of another state size, or a balance that fails on the
    loop, add the 'linear' seed; the orbit is found either way."""
    model, omega, amplitude = _lagged(), HZ * 0.1, 10.0
    reference = primary_orbit(periodic_orbits(model, omega, amplitude, seeds="rest"))
    two_state = oscillation_candidates(_lagged(lag=0.0), omega, amplitude)
    assert len(two_state[0].initial_state) == 2
    orbits = periodic_orbits(model, omega, amplitude, candidates=two_state)
    assert "linear" in orbits[0].seeds
    assert_allclose(orbits[0].response, reference.response, rtol=0, atol=1e-10)

    def broken(*args, **kwargs):
        raise RuntimeError("this loop is not supported")

    import avsat.balance

    monkeypatch.setattr(avsat.balance, "oscillation_candidates", broken)
    monkeypatch.setattr(avsat.balance, "candidate_lists", broken)
    (orbit,) = periodic_orbits(model, omega, amplitude)
    assert orbit.seeds == ("rest", "linear")
    (point,) = periodic_orbit_response(model, [omega], amplitude).candidates
    assert [o.seeds for o in point] == [("rest", "linear")]
    # The balance's own "no bounded oscillation" adds no seed, as before.
    assert [label for label, _ in avsat.orbits._seed_list(
        avsat.orbits._loop(model, omega, 1), amplitude, "rest", None)] == ["rest"]


def test_state_scale_is_the_seeds_and_grows_with_the_states_order():
    from avsat.orbit_search import state_scale

    omega, amplitude = HZ * 0.2, 20.0
    loop = PiecewiseLinearLoop(default_model(accel=True, velocity=True), omega)
    assert_allclose(state_scale(loop, amplitude), [amplitude * omega, amplitude],
                    rtol=1e-14, atol=0)
    assert_allclose(state_scale(loop, 0.0), [1.0, 1.0], rtol=0, atol=0)
    lagged = PiecewiseLinearLoop(_lagged(), omega)
    assert_allclose(state_scale(lagged, amplitude),
                    [amplitude * omega, amplitude, amplitude * omega**2],
                    rtol=1e-14, atol=0)


def test_input_harmonics_from_the_states_equal_the_integrals():
    """The saturation inputs' phasors via harmonic(x') = j omega X (the
    seed's closed form, general) equal their direct integrals on an orbit
    converged tightly, and the seed's closed form itself."""
    from avsat.orbits import _loop

    model, omega, amplitude = default_model(accel=True, velocity=True), HZ * 0.3, 20.0
    (orbit,) = periodic_orbits(model, omega, amplitude, seeds="rest", tol=1e-14)
    loop = _loop(model, omega, 1)
    sums = loop.integrals(loop.propagate(orbit.initial_state, amplitude))
    assert_allclose(sums.input_phasors, sums.direct_input_phasors, rtol=0,
                    atol=1e-10)
    position = orbit.response * amplitude
    closed = ((model.k1 + 1j * omega * model.k2) * amplitude
              + (-model.k1 + 1j * omega * model.k3) * position)
    assert_allclose(sums.input_phasors[0], closed, rtol=0, atol=1e-12)
    # A jerk limit's input sees the saturated acceleration: integrated.
    jerk = _loop(_lagged(jerk=(-3, 3)), omega, 1)
    assert [rows is None for rows in jerk._periodic_input_rows()] == [False, False,
                                                                      True]


def test_three_state_grid_response_in_threads_and_processes():
    model = _lagged(velocity=(-6, 4))
    omega, amplitude = HZ * np.array([0.1, 0.2]), np.array([5.0, 10.0])
    resp = periodic_orbit_response(model, omega, amplitude, seeds="rest")
    assert resp.shape == (2, 2) and resp.converged.all()
    single = periodic_orbits(model, omega[1], amplitude[1], seeds="rest")
    assert resp.complex[1, 1] == primary_orbit(single).response
    with ThreadPoolExecutor(2) as pool:
        threads = periodic_orbit_response(model, omega, amplitude, seeds="rest",
                                          executor=pool, chunk_size=1)
    with ProcessPoolExecutor(1) as pool:
        processes = periodic_orbit_response(model, omega, amplitude, seeds="rest",
                                            executor=pool, chunk_size=2)
    assert np.array_equal(threads.complex, resp.complex)
    assert np.array_equal(processes.complex, resp.complex)
    assert processes.candidates[1][1][0].trajectory([0.0])["p"].shape == (1,)


@pytest.mark.parametrize("kwargs, error, message", [
    (dict(seeds=[[1.0, 2.0]]), ValueError, r"shaped \(n, 3\)"),
    (dict(model=_composed().__class__([
        ct.tf([1.0], [1, 0], inputs="a", outputs="v", name="speed"),
        ct.tf([1.0], [1, 0], inputs="v", outputs="p", name="position"),
        ct.ss([], [], [], [[1.0, -1.0]], inputs=["p_lead", "p"], outputs=["a_cmd"],
              name="controller"),
        avsat.DelayBlock(0.3, "a_cmd", "a"),
    ])), NotImplementedError, "delay"),
])
def test_bad_arguments_on_general_loops(kwargs, error, message):
    args = dict(model=_lagged(), omega=1.0, amplitude=5.0)
    args.update(kwargs)
    with pytest.raises(error, match=message):
        periodic_orbits(args.pop("model"), args.pop("omega"), args.pop("amplitude"),
                        **args)
