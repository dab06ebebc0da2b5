"""Tests of avsat.simulate: time responses and the simulated frequency response."""

import math
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import control as ct
import numpy as np
import pytest
from loop_cases import composed_loop, two_delay_loop
from numpy.testing import assert_allclose, assert_array_equal

from avsat import CarFollowingModel, oscillation_candidates
from avsat import simulate_runs as runs
from avsat.fastsim import takes_compiled_step
from avsat.scenarios import (
    default_model,
    jump_resonance,
    misjudged_amplitude,
    misjudged_model,
)
from avsat.simulate import (
    SimulatedSteadyState,
    frequency_sweep,
    simulate_sinusoid,
    simulated_frequency_response,
)

HZ = 2 * np.pi
BOTH = default_model(accel=True, velocity=True)


# -- input validation -------------------------------------------------------

@pytest.mark.parametrize("kwargs, message", [
    (dict(omega=0.0), "omega must be finite and > 0"),
    (dict(omega=[1.0, math.nan]), "omega must be finite and > 0"),
    (dict(amplitude=-1.0), "amplitude must be finite and >= 0"),
    (dict(timepts=[0.0, 2.0, 1.0]), "strictly increasing"),
    (dict(timepts=[-1.0, 2.0]), "timepts must be finite and >= 0"),
    (dict(backend="simulink"), "backend must be one of"),
    (dict(initial_state=[1.0, 2.0, 3.0]), "last axis of length 2"),
    (dict(initial_state="candidates"), "initial_state must be None, 'rest'"),
    (dict(omega=[1.0, 2.0], initial_state=np.zeros((3, 2))), "do not broadcast"),
    (dict(steps_per_period=4), "steps_per_period must be an integer >= 8"),
    (dict(max_step=-0.1), "max_step must be finite and > 0"),
    (dict(solver_options={"rtol": 1e-6}), "applies to backend='control' only"),
    (dict(backend="control", pade_order=0), "pade_order must be an integer >= 1"),
    (dict(periods=0), "periods must be finite and > 0"),
])
def test_simulate_sinusoid_rejects(kwargs, message):
    args = dict(omega=1.0, amplitude=1.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        simulate_sinusoid(BOTH, args.pop("omega"), args.pop("amplitude"), **args)


@pytest.mark.parametrize("kwargs, message", [
    (dict(amplitude=0.0), "amplitude must be finite and > 0"),
    (dict(omega=np.ones((2, 2))), "omega must be a scalar or 1-D"),
    (dict(rtol=0.0), "rtol must be in"),
    (dict(max_periods=3), "max_periods must be an integer >= 8"),
    (dict(max_order=0), "max_order must be an integer >= 1"),
    (dict(initial_state="candidates", accel_history=1.0), "cannot be combined"),
    (dict(initial_state="somewhere"), "initial_state must be None"),
])
def test_simulated_frequency_response_rejects(kwargs, message):
    args = dict(omega=1.0, amplitude=1.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        simulated_frequency_response(BOTH, args.pop("omega"), args.pop("amplitude"),
                                     **args)


def test_unknown_keywords_are_type_errors():
    with pytest.raises(TypeError):
        simulate_sinusoid(BOTH, 1.0, 1.0, method="RK45")
    with pytest.raises(TypeError):
        simulated_frequency_response(BOTH, 1.0, 1.0, tolerance=1e-3)
    with pytest.raises(TypeError, match="solver_options"):
        simulate_sinusoid(BOTH, 1.0, 1.0, backend="control",
                          solver_options={"first_step": 1e-3})
    with pytest.raises(ValueError, match="direction"):
        frequency_sweep(BOTH, [1.0, 2.0], 1.0, direction="sideways")
    with pytest.raises(ValueError, match="strictly increasing"):
        frequency_sweep(BOTH, [2.0, 1.0], 1.0)


# -- simulate_sinusoid --------------------------------------------------------

def test_single_case_response_layout():
    omega, amplitude = 0.8, 6.0
    t = np.linspace(0, 20, 101)
    resp = simulate_sinusoid(BOTH, omega, amplitude, t, initial_state=[0.5, -1.0])
    assert isinstance(resp, ct.TimeResponseData)
    assert resp.output_labels == ["p", "v", "a_cmd", "a", "v_tilde"]
    assert resp.input_labels == ["p_lead", "v_lead"]
    assert resp.outputs.shape == (5, 101) and resp.ntraces == 0
    assert resp.batch_shape == ()
    assert_allclose(resp.inputs[0], amplitude * np.sin(omega * t), rtol=0, atol=1e-12)
    assert_allclose(resp.inputs[1], amplitude * omega * np.cos(omega * t), rtol=0,
                    atol=1e-12)
    assert resp.outputs["v_tilde"][0] == 0.5 and resp.outputs["p"][0] == -1.0
    # The outputs are the model's signals of the states.
    sig = BOTH.evaluate(resp.inputs[0], resp.inputs[1], resp.outputs["v_tilde"],
                        resp.outputs["p"])
    for name in ("v", "a_cmd", "a"):
        assert_allclose(resp.outputs[name], sig[name], rtol=1e-14, atol=1e-12)


def test_batches_broadcast_and_each_trace_is_its_own_run():
    omega = np.array([[0.5], [1.0]])
    amplitude = np.array([5.0, 10.0, 20.0])
    t = np.linspace(0, 15, 76)
    batch = simulate_sinusoid(BOTH, omega, amplitude, t)
    assert batch.batch_shape == (2, 3) and batch.ntraces == 6
    assert batch.outputs.shape == (5, 6, 76) and batch.inputs.shape == (2, 6, 76)
    assert_array_equal(batch.omega, [0.5] * 3 + [1.0] * 3)
    assert_array_equal(batch.amplitude, [5.0, 10.0, 20.0] * 2)
    assert batch.trace_labels[4] == "omega=1 rad/s, R=10 m"
    single = simulate_sinusoid(BOTH, 1.0, 10.0, t)
    assert_array_equal(batch.outputs[:, 4], single.outputs)  # bit for bit
    states = simulate_sinusoid(BOTH, 1.0, 10.0, t,
                               initial_state=[[0, 0], [1.0, 2.0]])
    assert states.batch_shape == (2,)
    assert_array_equal(states.outputs[:, 0], single.outputs)
    assert states.outputs["p"][1, 0] == 2.0


@pytest.mark.parametrize("model", [
    BOTH,
    CarFollowingModel(1, 2, 1, accel_limits=(-4, 1), velocity_limits=(-18, 2)),
    default_model(accel=True, velocity=True, actuation_delay=0.3),
])
def test_saturated_signals_never_exceed_their_limits(model):
    omega = HZ * np.array([0.05, 0.2, 0.45])
    resp = simulate_sinusoid(model, omega, 60.0, np.linspace(0, 60, 3001))
    a_sat, v_sat = model.accel_saturation, model.velocity_saturation
    a, v = resp.outputs["a"], resp.outputs["v"]
    assert np.all((a >= a_sat.lower) & (a <= a_sat.upper))
    assert np.all((v >= v_sat.lower) & (v <= v_sat.upper))
    # ... and both limits were reached, on both sides.
    assert a.min() == a_sat.lower and a.max() == a_sat.upper
    assert v.min() == v_sat.lower and v.max() == v_sat.upper


@pytest.mark.parametrize("model", [
    BOTH, CarFollowingModel(1, 2, 1, accel_limits=(-4, 1), velocity_limits=(-18, 2))])
def test_fast_and_control_time_responses_agree(model):
    omega, amplitude = HZ * 0.15, 30.0
    t = np.linspace(0, 3 * 2 * np.pi / omega, 193)
    fast = simulate_sinusoid(model, omega, amplitude, t)
    slow = simulate_sinusoid(model, omega, amplitude, t, backend="control")
    for name in ("p", "v_tilde", "v", "a"):
        scale = np.max(np.abs(slow.outputs[name]))
        assert_allclose(fast.outputs[name], slow.outputs[name], rtol=0,
                        atol=2e-5 * scale)
    assert slow.state_labels == ["v_tilde", "p"]


# -- the simulated frequency response: accuracy ------------------------------

@pytest.mark.parametrize("backend, delay", [
    ("fast", 0.0), ("fast", 0.3), ("control", 0.0),
    pytest.param("control", 0.3, marks=pytest.mark.slow)])
def test_linear_regime_matches_transfer_function(backend, delay):
    model = default_model(actuation_delay=delay)
    omega = HZ * np.array([0.05, 0.2, 0.45])
    if backend == "control":
        omega = omega[1:2]
    # The convergence test needs rtol above ~1000 times the integrator's
    # noise: ~1e-14 for the fast backend, the solver's rtol (1e-10) for control.
    resp = simulated_frequency_response(model, omega, 2.0, backend=backend,
                                        rtol=1e-9 if backend == "fast" else 1e-7,
                                        pade_order=8)
    assert resp.converged.all()
    assert_allclose(resp.complex, model.linear_frequency_response(omega),
                    rtol=1e-6, atol=0)
    assert np.all(resp.thd < 1e-6)


ACCURACY_CASES = [
    ("accel only", default_model(accel=True), 0.2, 20.0),
    ("accel only, low frequency", default_model(accel=True), 0.05, 150.0),
    ("speed only", default_model(velocity=True), 0.1, 40.0),
    ("speed only, high frequency", default_model(velocity=True), 0.4, 12.0),
    ("both", BOTH, 0.15, 30.0),
    ("both, high frequency", BOTH, 0.4, 20.0),
    ("asymmetric both", CarFollowingModel(1, 2, 1, accel_limits=(-4, 1),
                                          velocity_limits=(-18, 2)), 0.1, 20.0),
    ("asymmetric accel", CarFollowingModel(1, 2, 1, accel_limits=(-2, 1)), 0.2, 10.0),
]
#: With an actuation delay the control backend runs the Padé loop of
#: `nonlinear_system()`, to its own convergence (rtol 1e-6) from the exact-delay
#: steady state. Measured, |F| and phase against the exact delay, at Padé order
#: 2 / 4 / 6 / 8:
#:   both, delay 0.3 s, 0.15 Hz, R = 10 m: 1.4e-4 / 9.2e-6 / 2.2e-6 / 6.6e-7,
#:       5.8e-4 / 1.7e-4 / 4.7e-5 / 1.8e-5 rad;
#:   speed only, delay 0.2 s, 0.15 Hz, R = 20 m: 2.7e-5 / 3.8e-8 / 1.2e-8 /
#:       3.0e-8, 5.5e-4 / 8.0e-7 / 1.3e-6 / 1.3e-6 rad.
#: So order 4 is the least that meets 1e-4 and 1e-3 rad; the tests use the
#: default, 6. These cases settle in 4-8 periods. Where the loop is lightly
#: damped it does not: at 0.3 Hz, R = 20 m (the first of DELAY_CASES) the Padé
#: loop started on the exact-delay orbit circles it within 8e-5 in |F| and
#: 1.6e-4 rad, its period-to-period change falling only from 7e-5 to 1e-5 over
#: 16 periods, and it had not passed rtol 1e-6 after 10 CPU minutes; that
#: case is test_exact_delay_matches_pade_in_steady_state.
PADE_ACCURACY_CASES = [
    pytest.param("both, delay 0.3 s",
                 default_model(accel=True, velocity=True, actuation_delay=0.3),
                 0.15, 10.0, id="both, delay 0.3 s"),
    # ~20 s: the Padé loop with speed saturation takes small steps
    pytest.param("speed only, delay 0.2 s",
                 default_model(velocity=True, actuation_delay=0.2), 0.15, 20.0,
                 marks=pytest.mark.slow, id="speed only, delay 0.2 s"),
]
#: Control backend with the Padé block: RK45 at 1e-9. LSODA (the default)
#: takes about 5 times longer per period on the Padé loop (it leaves its
#: non-stiff mode); the two agree to 1e-7 in F over the first periods. 2048
#: input points per period interpolate the leader to 1.2e-6 of R.
PADE_SOLVER = {"method": "RK45", "rtol": 1e-9, "atol": 1e-9,
               "input_points_per_period": 2048}
DELAY_CASES = [
    ("both, delay 0.3 s", default_model(accel=True, velocity=True,
                                        actuation_delay=0.3), 0.3, 20.0),
    ("accel only, delay 0.2 s", default_model(accel=True, actuation_delay=0.2),
     0.2, 20.0),
]


def _fast_against_control(model, frequency, amplitude, rtol=1e-6, **control_options):
    """F of both backends; control starts on the fast steady state (it must
    then confirm it: it runs until its own convergence test passes)."""
    omega = HZ * frequency
    fast = simulated_frequency_response(model, omega, amplitude, rtol=1e-8)
    assert fast.converged.all()
    slow = simulated_frequency_response(
        model, omega, amplitude, backend="control", rtol=rtol,
        initial_state=fast.final_state, accel_history=fast.final_accel_history,
        **control_options)
    assert slow.converged.all()
    return fast, slow


@pytest.mark.parametrize("name, model, frequency, amplitude",
                         [pytest.param(*c, id=c[0]) for c in ACCURACY_CASES]
                         + PADE_ACCURACY_CASES)
def test_fast_matches_control_backend(name, model, frequency, amplitude):
    options = {}
    if model.actuation_delay > 0:
        options = dict(pade_order=6, solver_options=PADE_SOLVER)
    fast, slow = _fast_against_control(model, frequency, amplitude, **options)
    assert_allclose(fast.magnitude, slow.magnitude, rtol=1e-4, atol=0)
    assert np.all(np.abs(np.angle(fast.complex / slow.complex)) <= 1e-3)
    # Saturation mattered: the response is far from linear.
    linear = np.abs(model.linear_frequency_response(HZ * frequency))
    assert np.all(np.abs(fast.magnitude - linear) > 0.01 * linear)
    assert np.all(fast.thd > 1e-3)


def _period_harmonics(resp, omega, amplitude, samples):
    """F of each whole period of a run sampled `samples` times per period."""
    p = np.squeeze(resp.outputs["p"])[:-1].reshape(-1, samples)
    theta = omega * np.asarray(resp.time)[:samples]
    return 2j / samples * (p @ np.exp(-1j * theta)) / amplitude


@pytest.mark.slow
@pytest.mark.parametrize("name, model, frequency, amplitude", DELAY_CASES,
                         ids=[c[0] for c in DELAY_CASES])
def test_exact_delay_matches_pade_in_steady_state(name, model, frequency, amplitude):
    """The Padé-6 loop and the exact delay agree in the periodic steady state.

    The Padé loop is started on the exact-delay steady state (with its Padé
    states on the history sinusoid) and run for a few periods: it stays on
    that orbit to 1e-4 in |F| and 1e-3 rad, and its last two periods agree
    to 5e-5 (it settles slowly onto its own orbit, within the 1e-4 compared).
    What remains is the transient: the Padé block passes a jump of ``a_cmd``
    (the leader starts with a jump of its speed) through at once, the exact
    delay only after ``delay`` seconds; see the next test.
    """
    omega = HZ * frequency
    fast = simulated_frequency_response(model, omega, amplitude, rtol=1e-8)
    assert fast.converged.all()
    samples, periods = 256, 6
    t = np.arange(periods * samples + 1) * (2 * np.pi / omega / samples)
    slow = simulate_sinusoid(model, omega, amplitude, t, backend="control",
                             initial_state=fast.final_state,
                             accel_history=fast.final_accel_history, pade_order=6,
                             solver_options={"rtol": 1e-9, "atol": 1e-9})
    harmonics = _period_harmonics(slow, omega, amplitude, samples)
    assert_allclose(np.abs(harmonics[-1]), fast.magnitude, rtol=1e-4, atol=0)
    assert abs(np.angle(harmonics[-1] / fast.complex)) <= 1e-3
    assert abs(harmonics[-1] - harmonics[-2]) <= 5e-5 * abs(harmonics[-1])


def test_pade_transient_differs_from_exact_delay():
    model = default_model(actuation_delay=0.3)
    t = np.linspace(0, 0.6, 61)
    fast = simulate_sinusoid(model, 1.0, 1.0, t)
    pade = simulate_sinusoid(model, 1.0, 1.0, t, backend="control", pade_order=6)
    a_fast, a_pade = fast.outputs["a"], pade.outputs["a"]
    # Exact delay: nothing arrives before 0.3 s (rest history).
    assert np.all(a_fast[t < 0.3 - 1e-9] == 0)
    # Padé: its feed-through passes the initial jump at once.
    assert abs(a_pade[0]) > 1.0
    assert_allclose(fast.outputs["a_cmd"][0], pade.outputs["a_cmd"][0], rtol=1e-12,
                    atol=0)


# -- convergence, and the misjudged example ---------------------------------

def test_misjudged_example_has_no_periodic_steady_state_quick():
    model, amplitude = misjudged_model(), misjudged_amplitude()
    resp = simulated_frequency_response(model, HZ * 0.02, amplitude, max_periods=60)
    assert not resp.converged[0] and np.isnan(resp.complex[0])
    assert resp.kind[0] == "not settled" and resp.periods[0] == 60
    assert np.isnan(resp.thd[0])


@pytest.mark.slow
def test_misjudged_example_not_settled_over_the_default_budget():
    """No periodic steady state: over hundreds of periods the harmonic cycles.

    (The exact orbits there are neutral, avsat.orbits: nearby motions
    neither decay nor grow.)
    """
    model, amplitude = misjudged_model(), misjudged_amplitude()
    resp = simulated_frequency_response(model, HZ * 0.02, amplitude, early_stop=False)
    assert resp.kind[0] == "not settled" and resp.periods[0] == 400
    assert not resp.converged[0] and np.isnan(resp.complex[0])
    assert resp.change[0] > 1.0          # still moving by O(1) per period
    # The default stops it early, on that neutral orbit (avsat.early_stop).
    early = simulated_frequency_response(model, HZ * 0.02, amplitude)
    assert early.kind[0] == "neutral" and early.periods[0] <= 100
    assert abs(abs(early.verdict_multiplier[0]) - 1) <= 1e-3


@pytest.mark.slow
def test_period_doubling_is_reported_as_subharmonic():
    """a in [-4, 1] m/s^2, default gains, 0.1 Hz, R = 20 m: a stable orbit of
    two periods takes over (Floquet multiplier through -1, avsat.orbits)."""
    model = CarFollowingModel(1, 2, 1, accel_limits=(-4, 1))
    resp = simulated_frequency_response(model, HZ * 0.1, 20.0)
    assert resp.kind[0] == "subharmonic" and resp.subharmonic_order[0] == 2
    assert not resp.converged[0] and np.isnan(resp.complex[0])


def test_one_subharmonic_orbit_reached_from_two_starts_is_one_state():
    """The period-doubled orbit of the case above, reached from rest (after
    about 140 periods) and from the IDF candidate: their per-period F over the
    cycle agree (up to where the cycle starts), so it is one steady state."""
    model = CarFollowingModel(1, 2, 1, accel_limits=(-4, 1))
    resp = simulated_frequency_response(model, HZ * 0.1, 20.0,
                                        initial_state="candidates")
    (state,) = resp.candidates[0]
    assert state.kind == "subharmonic" and state.order == 2
    assert state.from_rest and state.candidates == (0,)
    assert not resp.multivalued[0]


def test_extra_arrays_and_shapes():
    omega = HZ * np.array([0.2, 0.3])
    amplitude = np.array([2.0, 25.0])
    resp = simulated_frequency_response(BOTH, omega, amplitude)
    assert resp.method == "simulation" and resp.shape == (2, 2)
    for name in ("kind", "subharmonic_order", "thd", "periods", "dc_offset",
                 "change", "final_accel_history"):
        assert getattr(resp, name).shape == (2, 2), name
        assert name in resp.extra
    assert resp.final_state.shape == (2, 2, 2)
    assert resp.converged.all() and np.all(resp.subharmonic_order == 1)
    assert np.all(resp.kind == "periodic")
    assert np.all(resp.periods >= 4)
    # Small amplitude: linear. Large: saturated, with distortion.
    assert_allclose(resp.complex[0], BOTH.linear_frequency_response(omega),
                    rtol=1e-4, atol=0)
    assert np.all(resp.thd[1] > 0.01) and np.all(resp.thd[0] < 1e-4)
    assert np.all(resp.magnitude[1] < np.abs(BOTH.linear_frequency_response(omega)))


def test_asymmetric_limits_give_a_dc_offset():
    model = CarFollowingModel(1, 2, 1, accel_limits=(-4, 1), velocity_limits=(-18, 2))
    resp = simulated_frequency_response(model, HZ * 0.1, 20.0)
    assert resp.converged[0]
    assert abs(resp.dc_offset[0]) > 0.01 * resp.magnitude[0] * 20.0


def test_point_does_not_depend_on_its_grid():
    """Each point is its own run: a grid and a single point agree bit for bit."""
    omega = HZ * np.array([0.3, 0.45])
    # A fixed budget: the runs end after 12 periods, settled or not.
    grid = simulated_frequency_response(BOTH, omega, [5.0, 20.0], max_periods=12)
    alone = simulated_frequency_response(BOTH, omega[1], 20.0, max_periods=12)
    assert_array_equal(grid.final_state[1, 1], alone.final_state[0])
    assert grid.change[1, 1] == alone.change[0]
    assert grid.periods[1, 1] == alone.periods[0]


def _arrays(resp):
    return {name: np.asarray(value) for name, value in vars(resp).items()
            if isinstance(value, np.ndarray)}


@pytest.mark.parametrize("name, model, compiled", [
    ("seed, both limits", BOTH, None),
    ("seed, both limits, numpy step", BOTH, False),
    ("actuator lag, both limits", CarFollowingModel(
        1, 2, 1, accel_limits=(-5, 5), velocity_limits=(-10, 10), actuator_lag=0.3),
     None),
    ("actuation delay", CarFollowingModel(1, 2, 1, accel_limits=(-2, 3),
                                          actuation_delay=0.2), None),
])
def test_refilled_batches_give_the_result_bit_for_bit(monkeypatch, name, model,
                                                      compiled):
    """A batch of 3 rows, refilled as its cases are decided, gives every
    array of the one-batch run: periodic, subharmonic and early-verdict
    points alike (a loop with a delay keeps one batch per step count)."""
    omega = HZ * np.array([0.1, 0.12, 0.3, 0.45])
    amplitude = np.array([3.0, 20.0, 29.4, 34.4])
    options = dict(max_periods=120, compiled=compiled)
    whole = simulated_frequency_response(model, omega, amplitude, **options)
    monkeypatch.setattr(runs, "BATCH_ROWS", 3)
    monkeypatch.setattr(runs, "NUMPY_BATCH_ROWS", 3)
    refilled = simulated_frequency_response(model, omega, amplitude, **options)
    assert len(set(whole.kind.ravel())) >= 2, name
    expected, got = _arrays(whole), _arrays(refilled)
    assert expected.keys() == got.keys()
    for key, value in expected.items():
        assert_array_equal(got[key], value, err_msg=f"{name}: {key}")


def test_batch_width_follows_the_step_and_the_delays():
    delayed = CarFollowingModel(1, 2, 1, accel_limits=(-2, 3), actuation_delay=0.2)
    assert runs.batch_width(delayed, 10**6) == 10**6
    assert runs.batch_width(BOTH, 10**6, compiled=False) == runs.NUMPY_BATCH_ROWS
    default = (runs.BATCH_ROWS if takes_compiled_step(BOTH)
               else runs.NUMPY_BATCH_ROWS)
    assert runs.batch_width(BOTH, 10**6) == default
    assert runs.batch_width(BOTH, 5) == 5


def test_process_pool_equals_serial_bit_for_bit():
    omega = HZ * np.array([0.25, 0.4])
    amplitude = np.array([3.0, 20.0])
    serial = simulated_frequency_response(BOTH, omega, amplitude, max_periods=16)
    assert serial.converged[0].all() and not serial.converged[1].all()
    with ProcessPoolExecutor(2) as pool:
        pooled = simulated_frequency_response(BOTH, omega, amplitude, executor=pool,
                                              chunk_size=2, max_periods=16)
    assert_array_equal(serial.complex, pooled.complex)
    assert_array_equal(serial.thd, pooled.thd)
    assert_array_equal(serial.periods, pooled.periods)
    assert_array_equal(serial.final_state, pooled.final_state)
    assert_array_equal(serial.change, pooled.change)


def test_progress_counts_cases_on_stderr(capsys):
    simulated_frequency_response(BOTH, HZ * np.array([0.2, 0.3]), 5.0, progress=True)
    err = capsys.readouterr().err
    assert "avsat: simulated 2/2 cases" in err
    simulated_frequency_response(BOTH, HZ * np.array([0.2, 0.3]), 5.0)
    assert capsys.readouterr().err == ""
    with ThreadPoolExecutor(2) as pool:
        simulated_frequency_response(BOTH, HZ * np.array([0.2, 0.3, 0.4]), 5.0,
                                     executor=pool, chunk_size=1, progress=True)
    assert "avsat: simulated 3/3 cases" in capsys.readouterr().err


# -- coexisting solutions and the jump resonance ----------------------------

def test_candidates_find_both_coexisting_stable_steady_states():
    model, omega, amplitude = jump_resonance()
    predicted = oscillation_candidates(model, omega, amplitude)
    assert [c.stable for c in predicted] == [True, False, True]
    resp = simulated_frequency_response(model, omega, amplitude,
                                        initial_state="candidates")
    assert resp.multivalued[0]
    states = resp.candidates[0]
    assert len(states) == 2
    assert all(isinstance(s, SimulatedSteadyState) for s in states)
    small, large = sorted(states, key=lambda s: s.magnitude)
    assert small.from_rest and not large.from_rest
    assert 0 in small.candidates and 2 in large.candidates
    # The unstable middle candidate leaves its orbit for one of the others.
    assert 1 in small.candidates + large.candidates
    # Small one: linear (no limit reached); large one: near the IDF's.
    assert_allclose(small.response, model.linear_frequency_response(omega),
                    rtol=1e-4, atol=0)
    assert abs(large.magnitude - predicted[2].magnitude) < 0.02
    # The main value is the one from rest.
    assert resp.complex[0] == small.response


def test_candidates_on_a_linear_model_are_the_linear_steady_state():
    model = default_model()
    omega = HZ * 0.2
    resp = simulated_frequency_response(model, omega, 1.0, initial_state="candidates")
    (state,) = resp.candidates[0]
    assert state.from_rest and state.candidates == (0,)
    assert_allclose(state.response, model.linear_frequency_response(omega),
                    rtol=1e-5, atol=0)
    assert not resp.multivalued[0]


def test_sweeps_up_and_down_show_hysteresis():
    model, omega, amplitude = jump_resonance()
    frequencies = HZ * np.array([0.08, 0.1, 0.12])
    up = frequency_sweep(model, frequencies, amplitude, "up")
    down = frequency_sweep(model, frequencies, amplitude, "down")
    assert up.direction == "up" and down.direction == "down"
    assert up.converged.all() and down.converged.all()
    # Outside the coexistence band (0.09-0.105 Hz) the branches agree ...
    agree = [0, 2]
    assert_allclose(up.complex[agree], down.complex[agree], rtol=1e-3, atol=0)
    # ... inside it the upward sweep stays on the small branch, the downward
    # one on the large branch.
    jump = 1
    assert down.magnitude[jump] - up.magnitude[jump] > 0.3
    assert_allclose(up.magnitude[jump], abs(model.linear_frequency_response(omega)),
                    rtol=1e-3, atol=0)


def test_sweep_process_pool_equals_serial_bit_for_bit():
    """Each amplitude is its own sweep: fanned out over amplitude chunks, the
    result is the serial one, bit for bit."""
    frequencies = HZ * np.array([0.15, 0.25, 0.4])
    amplitudes = np.array([2.0, 10.0, 25.0])
    options = dict(steps_per_period=64, max_periods=20)
    serial = frequency_sweep(BOTH, frequencies, amplitudes, "down", **options)
    with ProcessPoolExecutor(2) as pool:
        pooled = frequency_sweep(BOTH, frequencies, amplitudes, "down", executor=pool,
                                 **options)
        single = frequency_sweep(BOTH, frequencies, amplitudes, "down", executor=pool,
                                 chunk_size=1, **options)
    for fanned in (pooled, single):
        assert fanned.direction == "down"
        for name in ("complex", "thd", "periods", "change", "dc_offset",
                     "subharmonic_order"):
            assert np.array_equal(getattr(serial, name), getattr(fanned, name),
                                  equal_nan=True), name
        assert serial.kind.tolist() == fanned.kind.tolist()
    assert serial.converged[0].all()


def test_sweep_progress_counts_cases_on_stderr(capsys):
    frequencies = HZ * np.array([0.2, 0.3])
    frequency_sweep(BOTH, frequencies, [2.0, 5.0], progress=True,
                    steps_per_period=64)
    assert "avsat: swept 4/4 cases" in capsys.readouterr().err
    frequency_sweep(BOTH, frequencies, 2.0, steps_per_period=64)
    assert capsys.readouterr().err == ""
    with ThreadPoolExecutor(2) as pool:
        frequency_sweep(BOTH, frequencies, [2.0, 5.0, 8.0], executor=pool,
                        chunk_size=1, progress=True, steps_per_period=64)
    assert "avsat: swept 6/6 cases" in capsys.readouterr().err


def _subharmonic_record(cycle, start=-1):
    order = len(cycle)
    padded = np.full(4, np.nan, dtype=complex)
    padded[:order] = cycle
    return {"status": 2, "order": order, "cycle": padded, "response": np.nan,
            "dc_offset": np.nan, "amplitude": 20.0, "start": start,
            "thd": np.nan, "periods": 100}


def test_subharmonic_steady_states_are_compared_over_their_cycle():
    from avsat.simulate import SAME_STEADY_STATE, _distinct_states, _same

    rtol = 1e-5
    cycle = np.array([0.8 - 0.3j, 0.5 + 0.1j, 0.2 - 0.6j])
    near = cycle * (1 + 0.5 * SAME_STEADY_STATE * rtol)
    far = cycle * (1 + 2 * SAME_STEADY_STATE * rtol)
    a = _subharmonic_record(cycle)
    # The same cycle, entered one or two periods later, is the same orbit ...
    assert _same(a, _subharmonic_record(np.roll(near, 1)), rtol)
    assert _same(a, _subharmonic_record(np.roll(cycle, 2)), rtol)
    # ... a different one, or one run backwards, is not.
    assert not _same(a, _subharmonic_record(far), rtol)
    assert not _same(a, _subharmonic_record(cycle[::-1]), rtol)
    assert not _same(a, _subharmonic_record(cycle[:2]), rtol)
    found = _distinct_states([a, _subharmonic_record(np.roll(cycle, 1), start=0),
                              _subharmonic_record(far, start=1)], rtol)
    assert [(s.kind, s.order, s.from_rest, s.candidates) for s in found] == [
        ("subharmonic", 3, True, (0,)), ("subharmonic", 3, False, (1,))]


# -- any loop ------------------------------------------------------------------------

INF = math.inf


COMPOSED_CASES = {
    "lag": dict(),
    "lag, speed limits": dict(velocity_limits=(-6, 4)),
    "feed-forward, lag": dict(kff=0.3),
    "lag, jerk limit": dict(jerk_limits=(-3, 3)),
}


@pytest.mark.parametrize("name", list(COMPOSED_CASES))
def test_composed_loop_equals_the_model(name):
    """The loop composed by hand and CarFollowingModel with the same
    parameters simulate the same F (their states are in different orders)."""
    options = dict(COMPOSED_CASES[name])
    loop = composed_loop(**options)
    model = CarFollowingModel(0.8, 1.0, 1.2, actuator_lag=0.5,
                              feedforward_gain=options.get("kff", 0.0),
                              accel_limits=(-3, 2),
                              jerk_limits=options.get("jerk_limits", (-INF, INF)),
                              velocity_limits=options.get("velocity_limits",
                                                          (-INF, INF)))
    assert loop.view.state_labels != model.view.state_labels
    # the speed limit is reached at low frequency (accel-limited speed swings)
    omega = HZ * (np.array([0.15, 0.35]) if "speed" not in name
                  else np.array([0.1, 0.15]))
    amplitude = 8.0 if "speed" not in name else 20.0
    a = simulated_frequency_response(loop, omega, amplitude)
    b = simulated_frequency_response(model, omega, amplitude)
    assert a.converged.all() and b.converged.all()
    assert_allclose(a.complex, b.complex, rtol=1e-10, atol=0)
    assert_array_equal(a.periods, b.periods)
    # the limits mattered
    assert np.all(a.thd > 1e-3)
    linear = np.abs(model.linear_frequency_response(omega))
    assert np.all(np.abs(a.magnitude - linear) > 0.01 * linear)
    if "speed" in name:
        # the speed limit itself was reached (else this case is the first)
        assert not np.allclose(a.complex, simulated_frequency_response(
            composed_loop(), omega, amplitude).complex, rtol=1e-6, atol=0)


def test_general_loop_time_response_layout():
    loop = composed_loop(kff=0.3, jerk_limits=(-3, 3), velocity_limits=(-6, 4))
    omega, amplitude = 0.9, 4.0
    t = np.linspace(0, 12, 61)
    resp = simulate_sinusoid(loop, omega, amplitude, t,
                             initial_state=[0.1, 0.2, 0.3])
    assert resp.output_labels == list(loop.system_outputs)
    assert resp.input_labels == ["p_lead", "v_lead", "a_lead"]
    assert_allclose(resp.inputs[2], -amplitude * omega**2 * np.sin(omega * t),
                    rtol=0, atol=1e-12)
    assert resp.state_labels == list(loop.view.state_labels)
    assert_array_equal(np.asarray(resp.states)[:, 0], [0.1, 0.2, 0.3])
    # the outputs are the loop's signals of the states
    ref = loop.view.evaluate(np.asarray(resp.states), resp.inputs,
                             signals=["a_cmd", "a_sat", "j", "v"])
    for name in ("a_cmd", "a_sat", "j", "v"):
        assert_allclose(resp.outputs[name], ref[name], rtol=1e-13, atol=1e-12)
    assert np.all(np.abs(resp.outputs["j"]) <= 3.0)


@pytest.mark.parametrize("kwargs, message", [
    (dict(initial_state=[1.0, 2.0]), "last axis of length 3: \\(v_tilde, p, a\\)"),
    (dict(delay_history=[1j, 1j]), "delay_history must have a last axis of length 1"),
    (dict(accel_history=1j, delay_history=[1j]), "not both"),
    (dict(delay_history=[np.nan]), "delay_history must be finite"),
])
def test_general_initial_conditions_are_checked(kwargs, message):
    model = CarFollowingModel(1, 2, 1, accel_limits=(-5, 5), actuator_lag=0.3,
                              actuation_delay=0.2)
    with pytest.raises(ValueError, match=message):
        simulate_sinusoid(model, 1.0, 1.0, np.linspace(0, 1, 3), **kwargs)


def test_accel_history_is_for_one_delay():
    with pytest.raises(ValueError, match="accel_history is for a loop with one"):
        simulate_sinusoid(two_delay_loop(), 1.0, 1.0, np.linspace(0, 1, 3),
                          accel_history=1j)


def test_fast_matches_control_on_the_composed_loop():
    """The issue's loop (feed-forward: the control backend gets a_lead)."""
    loop = composed_loop(kff=0.3, jerk_limits=(-3, 3), velocity_limits=(-6, 4))
    omega = HZ * 0.25
    fast = simulated_frequency_response(loop, omega, 8.0, rtol=1e-8)
    slow = simulated_frequency_response(loop, omega, 8.0, backend="control",
                                        rtol=1e-6, initial_state=fast.final_state)
    assert fast.converged.all() and slow.converged.all()
    assert_allclose(fast.magnitude, slow.magnitude, rtol=1e-4, atol=0)
    assert np.all(np.abs(np.angle(fast.complex / slow.complex)) <= 1e-3)
    assert np.all(fast.thd > 1e-3)
    assert fast.final_state.shape == (1, 3)
    assert_allclose(fast.final_state, slow.final_state, rtol=0,
                    atol=1e-4 * np.max(np.abs(fast.final_state)))


def test_lagged_time_responses_agree_between_backends():
    model = CarFollowingModel(1, 2, 1, accel_limits=(-5, 5), velocity_limits=(-10, 10),
                              actuator_lag=0.3)
    omega, amplitude = HZ * 0.2, 15.0
    t = np.linspace(0, 2 * 2 * np.pi / omega, 129)
    fast = simulate_sinusoid(model, omega, amplitude, t)
    slow = simulate_sinusoid(model, omega, amplitude, t, backend="control")
    assert slow.state_labels == ["v_tilde", "p", "a"]
    for name in ("p", "v_tilde", "a", "a_sat", "a_cmd"):
        scale = np.max(np.abs(slow.outputs[name]))
        assert_allclose(fast.outputs[name], slow.outputs[name], rtol=0,
                        atol=2e-5 * scale, err_msg=name)
    assert np.max(np.abs(fast.outputs["a_sat"])) == 5.0


def test_delay_with_lag_matches_pade():
    """Exact delay on the fast backend, Padé block of order 6 on control."""
    model = CarFollowingModel(1, 2, 1, accel_limits=(-2, 2), actuator_lag=0.3,
                              actuation_delay=0.2)
    fast, slow = _fast_against_control(model, 0.15, 10.0, pade_order=6,
                                       solver_options=PADE_SOLVER)
    assert_allclose(fast.magnitude, slow.magnitude, rtol=1e-4, atol=0)
    assert np.all(np.abs(np.angle(fast.complex / slow.complex)) <= 1e-3)
    assert np.all(fast.thd > 1e-3)
    assert_allclose(fast.final_delay_history[..., 0], fast.final_accel_history,
                    rtol=0, atol=0)


def test_two_delays_against_pade():
    loop = two_delay_loop()
    omega = HZ * 0.15
    fast = simulated_frequency_response(loop, omega, 6.0, rtol=1e-8)
    assert fast.converged.all() and np.all(fast.thd > 1e-3)
    slow = simulated_frequency_response(
        loop, omega, 6.0, backend="control", rtol=1e-6,
        initial_state=fast.final_state, delay_history=fast.final_delay_history,
        pade_order=6, solver_options=PADE_SOLVER)
    assert slow.converged.all()
    assert_allclose(fast.magnitude, slow.magnitude, rtol=1e-4, atol=0)
    assert np.all(np.abs(np.angle(fast.complex / slow.complex)) <= 1e-3)


def test_watched_signals():
    """Every state but p is watched; the seed's v_tilde per unit of p is omega."""
    from avsat.simulate_runs import Watch

    seed = Watch(BOTH)
    assert seed.states == [0] and seed.names == ("p", "x0", "cmd")
    omega = HZ * np.array([0.1, 0.3])
    ((name, ratio),) = seed.monitored(omega)
    assert name == "x0"
    assert_allclose(ratio, omega, rtol=1e-12, atol=0)
    delayed = Watch(default_model(accel=True, actuation_delay=0.3))
    assert delayed.names == ("p", "x0", "r0") and delayed.accel_key == "r0_harmonic"
    loop = composed_loop()
    watch = Watch(loop)
    assert [loop.view.state_labels[i] for i in watch.states] == [
        "lag_int_x[0]", "speed_int_x[0]"]
    assert watch.command == "a_cmd"


def test_candidate_starts_map_the_seed_record():
    """The seed's 2-tuple candidate record lands on the states of its labels."""
    from types import SimpleNamespace

    from avsat.simulate_states import _candidate_start

    model = CarFollowingModel(1, 2, 1, accel_limits=(-2, 2), actuator_lag=0.3,
                              actuation_delay=0.2)
    legacy = SimpleNamespace(initial_state=(0.5, -2.0), accel_phasor=1 + 1j)
    state, history = _candidate_start(model.view, legacy)
    assert_array_equal(state, [0.5, -2.0, 0.0])
    assert_array_equal(history, [1 + 1j])
    general = SimpleNamespace(initial_state=(0.5, -2.0, 0.7), delay_phasors=(2j,))
    state, history = _candidate_start(model.view, general)
    assert_array_equal(state, [0.5, -2.0, 0.7])
    assert_array_equal(history, [2j])


def test_sweep_on_a_lagged_loop_carries_its_three_states():
    model = CarFollowingModel(1, 2, 1, accel_limits=(-5, 5), actuator_lag=0.3)
    frequencies = HZ * np.array([0.2, 0.3])
    up = frequency_sweep(model, frequencies, 1.0, steps_per_period=128)
    assert up.converged.all()
    assert_allclose(up.complex, model.linear_frequency_response(frequencies),
                    rtol=1e-5, atol=0)
