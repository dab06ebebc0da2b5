"""Tests of avsat.fastsim: the batched RK4 behind the fast backend."""

import numpy as np
import pytest
from loop_cases import (
    chained_delay_loop,
    sensor_and_actuation_delay_loop,
    summed_delay_loop,
    two_delay_loop,
)
from numpy.testing import assert_allclose, assert_array_equal
from scipy.integrate import solve_ivp

from avsat import CarFollowingModel
from avsat.delayline import MIN_PIECE
from avsat.fastsim import (
    DELAY_STEPS,
    BatchIntegrator,
    default_max_step,
    rk4_states,
    steps_per_period,
)
from avsat.loopplan import UNTRACKED, plan_for
from avsat.scenarios import default_model
from avsat.simulate import simulate_sinusoid, simulated_frequency_response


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


@pytest.mark.parametrize("compiled", [False, None])
def test_admitted_cases_run_as_if_alone(compiled):
    model = default_model(accel=True, velocity=True)
    omega, amplitude = np.array([0.7, 1.9, 1.1]), np.array([25.0, 3.0, 9.0])
    n_steps = 64
    alone = [_run(model, omega[i:i + 1], amplitude[i:i + 1], n_steps,
                  n_steps * (3 if i == 0 else 2), compiled=compiled)
             for i in range(3)]
    batch = _run(model, omega[:1], amplitude[:1], n_steps, n_steps, compiled=compiled)
    batch.admit(BatchIntegrator(model, omega[1:], amplitude[1:], n_steps,
                                compiled=compiled))
    for _ in range(2 * n_steps):
        batch.advance()
    assert batch.size == 3 and batch.splits > 0
    for i, run in enumerate(alone):
        assert_array_equal(run.x[:, 0], batch.x[:, i])
        assert_array_equal(run.sample()["a_cmd"], batch.sample()["a_cmd"][i:i + 1])


def test_admit_refuses_what_cannot_run_on():
    model = default_model(accel=True)
    batch = _run(model, [1.0], [5.0], 64, 10)
    with pytest.raises(ValueError, match="start of a period"):
        batch.admit(BatchIntegrator(model, [1.0], [5.0], 64))
    with pytest.raises(ValueError, match="same loop"):
        _run(model, [1.0], [5.0], 64, 64).admit(
            BatchIntegrator(model, [1.0], [5.0], 32))
    delayed = CarFollowingModel(1, 2, 1, accel_limits=(-2, 3), actuation_delay=0.2)
    with pytest.raises(ValueError, match="delays"):
        BatchIntegrator(delayed, [1.0], [5.0], 512).admit(
            BatchIntegrator(delayed, [1.0], [5.0], 512))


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


# -- any loop ----------------------------------------------------------------------

INF = np.inf
HZ = 2 * np.pi
LAGGED = CarFollowingModel(1, 2, 1, accel_limits=(-5, 5), velocity_limits=(-10, 10),
                           actuator_lag=0.3)
JERK = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2), velocity_limits=(-6, 4),
                         actuator_lag=0.5, feedforward_gain=0.3, jerk_limits=(-3, 3))


def _reference_run(loop, omega, amplitude, t_eval, x0=None):
    """DOP853 at rtol 1e-12 on the view's dense `evaluate` (no delays)."""
    view = loop.view

    def rhs(t, x):
        leader = [amplitude * np.sin(omega * t), amplitude * omega * np.cos(omega * t),
                  -amplitude * omega**2 * np.sin(omega * t)]
        return view.evaluate(x[:, None], np.array(leader)[:, None])["dx"][:, 0]

    x0 = np.zeros(view.n_states) if x0 is None else x0
    return solve_ivp(rhs, (0, t_eval[-1]), x0, method="DOP853", rtol=1e-12,
                     atol=1e-12, max_step=0.01, t_eval=t_eval, dense_output=True)


@pytest.mark.parametrize("loop", [default_model(accel=True, velocity=True), LAGGED,
                                  JERK, two_delay_loop()],
                         ids=["seed", "lagged", "jerk", "two delays"])
def test_plan_is_the_view_evaluate(loop):
    """The compiled plan computes the view's right-hand side, signal by signal."""
    view = loop.view
    plan = plan_for(view)
    rng = np.random.default_rng(3)
    x = 5 * rng.standard_normal((view.n_states, 40))
    leader = 5 * rng.standard_normal((3, 40))
    delayed = 5 * rng.standard_normal((view.q, 40))
    names = [s for s in loop.signals if s not in view.state_labels]
    reference = view.evaluate(x, leader, delayed if view.q else None, signals=names)
    stage = plan.evaluate(x, tuple(leader), list(delayed))
    assert_allclose(stage.dx, reference["dx"], rtol=1e-13, atol=1e-13)
    assert_allclose(plan.derivative(x, tuple(leader), list(delayed)), stage.dx,
                    rtol=0, atol=0)
    assert_allclose(np.array(stage.y).reshape(view.m, -1), reference["y"],
                    rtol=1e-13, atol=1e-13)
    assert_allclose(np.array(stage.u).reshape(view.m, -1), reference["u"],
                    rtol=1e-13, atol=1e-13)
    if view.q:
        assert_allclose(np.array(stage.r), reference["r"], rtol=1e-13, atol=1e-13)
    for name in names:
        assert_allclose(stage[name], reference[name], rtol=1e-13, atol=1e-13,
                        err_msg=name)


@pytest.mark.parametrize("loop, source, delay, degree", [
    # seed with a delay: a speed switch kinks a_cmd; an acceleration switch
    # and the delay's own output reach it through v_tilde
    (default_model(accel=True, velocity=True, actuation_delay=0.3), ("u", 0), 0, 0),
    (default_model(accel=True, velocity=True, actuation_delay=0.3), ("u", 1), 0, 1),
    (default_model(accel=True, velocity=True, actuation_delay=0.3), ("e", 0), 0, 1),
    # with an actuator lag, one integration more
    (LAGGED.replace(actuation_delay=0.2), ("u", 1), 0, 2),
    (LAGGED.replace(actuation_delay=0.2), ("e", 0), 0, 2),
    # two sensor delays (p's, then v's): a speed switch reaches p through
    # one state and kinks v; an acceleration switch reaches them through
    # two and one; the delayed speed reaches v through v_tilde
    (two_delay_loop(), "sat_v", 0, 1),
    (two_delay_loop(), "sat_v", 1, 0),
    (two_delay_loop(), "sat_a", 0, 2),
    (two_delay_loop(), "sat_a", 1, 1),
    (two_delay_loop(), ("e", 1), 1, 1),
    (two_delay_loop(), ("e", 0), 0, 2),
])
def test_relative_degrees(loop, source, delay, degree):
    view = loop.view
    if isinstance(source, str):
        source = ("u", view.saturation_names.index(source))
    assert plan_for(view).relative_degree(source, delay) == degree


def test_jump_at_zero_puts_kinks_and_bends_into_every_delay_input():
    seed = BatchIntegrator(default_model(actuation_delay=0.3), [1.0], [1.0], 512)
    (line,) = seed.lines
    # the seed's rule: a kink at the delay (the jump through one state) and
    # its bend one delay later
    assert_array_equal(line.kinks[0, :1], line.lag)
    assert np.isnan(line.kinks[0, 1:]).all()
    assert_array_equal(line.bends[0, :1], 2 * line.lag)
    lagged = BatchIntegrator(LAGGED.replace(actuation_delay=0.3), [1.0], [1.0], 512)
    (line,) = lagged.lines
    # through two integrations, a bend only
    assert np.isnan(line.kinks).all()
    assert_array_equal(line.bends[0, :1], line.lag)
    two = BatchIntegrator(two_delay_loop(), [1.0], [1.0], 512)
    sensor, speed = two.lines
    # p's jump reaches v_meas's input v through one state: a kink in r_v at
    # d_p, whose arrival bends r_v again; and p itself, a bend at d_p
    assert sensor.lag[0] != speed.lag[0]
    assert set(speed.kinks[0][np.isfinite(speed.kinks[0])]) == {sensor.lag[0],
                                                                speed.lag[0]}
    assert np.isfinite(sensor.bends[0]).sum() >= 2
    assert UNTRACKED == 3


@pytest.mark.parametrize("loop", [
    default_model(actuation_delay=0.3),
    two_delay_loop(),
    chained_delay_loop(),
], ids=["seed delay", "two delays", "chain of delays"])
def test_delay_stages_skip_only_what_changes_nothing(loop):
    # `DelayLine.stage` and `arrivals` skip the kink, bend, jump and start
    # tests where a cached gap says none applies; `at_grid` always runs them.
    run = BatchIntegrator(loop, [1.0, 1.3], [8.0, 4.0], 512)
    rows = np.arange(run.size)
    one_sided = 0
    for _ in range(2 * 512):
        k = run.step_index
        run.sample()
        for line in run.lines:
            stage = line.stage(0, k)
            assert_array_equal(stage, line.at_grid(rows, k))
            smooth = line._interpolate(rows, k + line.base[0], line.weights[0])
            one_sided += np.count_nonzero(stage != smooth)
            tables = np.concatenate([line.kinks, line.bends, line.jumps], axis=1)
            arrival = tables + (line.lag - k)[:, None]
            expected = np.where((arrival > MIN_PIECE) & (arrival < 1 - MIN_PIECE),
                                arrival, 1.0)
            assert_array_equal(line.arrivals(k), expected)
        run.advance()
    # the runs do reach across kinks (and the start), so the tests above bite
    assert one_sided > 0
    assert run.splits > 0


def test_overridden_evaluate_is_the_plan():
    """A model whose evaluate is redefined is integrated through it; with the
    inherited law it gives the plan's trajectory."""
    class Same(CarFollowingModel):
        def evaluate(self, *args, **kwargs):
            return super().evaluate(*args, **kwargs)

    args = dict(accel_limits=(-2, 3), velocity_limits=(-5, 4), actuation_delay=0.2)
    plain = _run(CarFollowingModel(1, 2, 1, **args), [0.9, 0.5], [12.0, 30.0], 512,
                 400)
    spied = _run(Same(1, 2, 1, **args), [0.9, 0.5], [12.0, 30.0], 512, 400)
    assert spied.splits == plain.splits > 0
    assert_allclose(spied.x, plain.x, rtol=1e-13, atol=1e-13)


def test_states_and_histories_by_view_order():
    model = LAGGED.replace(actuation_delay=0.2)
    run = BatchIntegrator(model, [0.5, 0.7], [1.0, 2.0], 512,
                          initial_state=[0.5, -1.0, 0.25], delay_history=[1 + 2j])
    assert run.x.shape == (3, 2)
    assert_array_equal(run.x[:, 1], [0.5, -1.0, 0.25])
    assert run.v_tilde[0] == 0.5 and run.a[1] == 0.25 and run.p[0] == -1.0
    legacy = BatchIntegrator(model, [0.5, 0.7], [1.0, 2.0], 512, accel_history=1 + 2j)
    # the history before t = 0 (slot 0 is the sample at t = 0, not yet taken)
    assert_array_equal(legacy.lines[0].buffer[:, 1:], run.lines[0].buffer[:, 1:])
    with pytest.raises(ValueError, match="initial_state must have 3 rows"):
        BatchIntegrator(model, [0.5], [1.0], 512, initial_state=[1.0, 2.0])
    with pytest.raises(ValueError, match="accel_history is for a loop with one delay"):
        BatchIntegrator(two_delay_loop(), [0.5], [1.0], 512, accel_history=1j)


def test_max_step_reads_every_mode():
    """With the lag, a saturated command leaves the lag's own pole 1/tau_a,
    faster than the linear loop's: the step is set by it."""
    linear = np.max(np.abs(np.linalg.eigvals(LAGGED.view.linear_matrices()[0])))
    assert linear < 1 / 0.3
    assert default_max_step(LAGGED) == pytest.approx(0.2 * 0.3, rel=1e-12)


def test_rk4_states_is_the_seed_rk4():
    """The n-state RK4 takes the seed's two-state arithmetic, bit for bit."""
    from avsat.fastsim import rk4_step

    model = default_model(accel=True, velocity=True)
    rng = np.random.default_rng(5)
    x = rng.standard_normal((2, 6))
    lead = rng.standard_normal(6), rng.standard_normal(6)
    h = rng.uniform(0.01, 0.1, 6)

    def signals(v, p):
        return model.evaluate(*lead, v, p)

    def dx(x):
        s = signals(x[0], x[1])
        return np.array([s["d_v_tilde"], s["d_p"]])

    new = rk4_states(dx(x), dx, dx, x, h)
    old = rk4_step(signals(*x), signals, signals, x[0], x[1], h)
    assert_array_equal(new, np.array(old))


@pytest.mark.parametrize("loop, frequency, amplitude", [
    (LAGGED, 0.2, 15.0), (JERK, 0.25, 8.0)], ids=["lagged", "jerk"])
def test_fast_trajectories_match_dop853(loop, frequency, amplitude):
    """On the time grid the states are RK4's, fourth order (2e-7 at 256 steps
    per period for the lagged loop, measured). Between grid points they are
    the cubic Hermite dense output, second order inside a step that holds a
    switch: where a saturation's output kinks, the lag state's second
    derivative jumps (2e-4 there at 256 steps, in a)."""
    omega = HZ * frequency
    n = int(steps_per_period(loop, [omega])[0])
    step = 2 * np.pi / (omega * n)
    t = step * np.arange(0, 2 * n + 1, 4)
    fast = simulate_sinusoid(loop, omega, amplitude, t)
    ref = _reference_run(loop, omega, amplitude, t)
    states = np.asarray(fast.states)
    scale = np.max(np.abs(ref.y), axis=1, keepdims=True)
    assert np.max(np.abs(states - ref.y) / scale) < 1e-6
    between = np.linspace(0, t[-1], 173)
    fast = np.asarray(simulate_sinusoid(loop, omega, amplitude, between).states)
    ref = _reference_run(loop, omega, amplitude, between).y
    assert np.max(np.abs(fast - ref) / scale) < 1e-3
    # the acceleration limit was reached, and the jerk limit where there is one
    view = loop.view
    t = between
    y = view.evaluate(ref, np.array([amplitude * np.sin(omega * t),
                                     amplitude * omega * np.cos(omega * t),
                                     -amplitude * omega**2 * np.sin(omega * t)]))["y"]
    for role in ("accel", "jerk"):
        if role in view.roles:
            i = view.roles[role]
            sat = view.saturation_objects[i]
            assert np.any(y[i] > sat.upper) or np.any(y[i] < sat.lower), role


@pytest.mark.parametrize("loop, frequency, amplitude", [
    (LAGGED, 0.2, 15.0), (JERK, 0.25, 8.0)], ids=["lagged", "jerk"])
def test_fast_steady_state_matches_dop853(loop, frequency, amplitude):
    """F of the fast backend against DOP853 continued from its final state
    for three periods (the start's error decays with the orbit's multipliers),
    F from 4096 samples of the last."""
    omega = HZ * frequency
    fast = simulated_frequency_response(loop, omega, amplitude, rtol=1e-9)
    assert fast.converged.all()
    period = 2 * np.pi / omega
    t = np.linspace(0, 3 * period, 3 * 4096 + 1)
    ref = _reference_run_from(loop, omega, amplitude, t, fast.final_state[0])
    p = ref[-4097:-1]
    theta = omega * t[:4096]
    F = 2j / 4096 * (p @ np.exp(-1j * theta)) / amplitude
    assert abs(fast.complex[0] / F - 1) < 1e-6
    assert abs(fast.magnitude[0] - abs(loop.linear_frequency_response(omega))) > 0.01


def _reference_run_from(loop, omega, amplitude, t, x0):
    sol = _reference_run(loop, omega, amplitude, t, x0=np.asarray(x0, dtype=float))
    c, _ = loop.view.signal_rows["p"]
    return c @ sol.y


def test_lag_with_delay_and_speed_limit_keeps_the_order():
    """Delay, lag and a speed limit: kinks of a_cmd (speed switches) and the
    bend of the jump at t = delay are not interpolated across."""
    model = LAGGED.replace(actuation_delay=0.2, accel_limits=(-INF, INF),
                           velocity_limits=(-6, 6))
    omega, amplitude = HZ * 0.2, 20.0
    finals = {}
    for n in (512, 1024, 2048):
        run = _run(model, [omega], [amplitude], n, 2 * n)
        assert run.splits > 4
        finals[n] = run.x[:, 0].copy()
    scale = np.max(np.abs(finals[2048]))
    errors = [np.max(np.abs(finals[n] - finals[2048])) / scale for n in (512, 1024)]
    assert errors[0] < 1e-6
    assert errors[0] / errors[1] > 10


def test_two_delays_linear_regime_is_exact():
    """Two delay lines of different lags: in the linear regime the steady
    state is the exact linear response, delays included."""
    loop = two_delay_loop()
    omega = HZ * np.array([0.1, 0.3])
    resp = simulated_frequency_response(loop, omega, 0.5, rtol=1e-9)
    assert resp.converged.all()
    assert_allclose(resp.complex, loop.linear_frequency_response(omega), rtol=1e-6,
                    atol=0)
    assert resp.final_delay_history.shape == (2, 2)
    assert np.all(np.isnan(resp.final_accel_history) == False)  # noqa: E712


def test_two_delays_saturated_keep_the_order():
    loop = two_delay_loop()
    omega, amplitude = HZ * 0.15, 20.0
    finals = {}
    for n in (512, 1024, 2048, 4096):
        run = _run(loop, [omega], [amplitude], n, 2 * n)
        assert run.splits > 4
        finals[n] = run.x[:, 0].copy()
    scale = np.max(np.abs(finals[4096]))
    errors = [np.max(np.abs(finals[n] - finals[4096])) / scale for n in (512, 1024)]
    assert errors[0] < 1e-6
    assert errors[0] / errors[1] > 10


def test_switch_bends_are_tracked_on_request():
    """The bend an acceleration switch puts into a_cmd through v_tilde: not
    tracked by default (the seed's results), more accurate when tracked
    (measured at 0.1 Hz: 5.1e-8 against 1.2e-8 at 1024 steps per period)."""
    model = default_model(accel=True, actuation_delay=0.2)
    omega = HZ * 0.1

    def final(n, switch_bends):
        run = BatchIntegrator(model, [omega] * 2, [20.0, 60.0], n,
                              switch_bends=switch_bends)
        for _ in range(4 * n):
            run.advance()
        return run, run.x.copy()

    _, reference = final(4096, True)
    scale = np.max(np.abs(reference))
    plain, off = final(1024, False)
    tracked, on = final(1024, True)
    # each tracked bend splits the step in which it arrives
    assert tracked.splits > plain.splits
    assert (np.max(np.abs(on - reference)) / scale
            < 0.5 * np.max(np.abs(off - reference)) / scale)


# -- delays in series ----------------------------------------------------------------


def test_chain_of_delays_carries_the_start_up_jump():
    """The first delay's output reaches the second delay's input statically:
    its start-up jump (at lag 1) is a jump of the second input, which moves
    the states only when it arrives, at lag 1 + lag 2; the first delay's own
    arrivals split no step (its output moves no state)."""
    run = BatchIntegrator(chained_delay_loop(), [1.0], [10.0], 1024)
    first, second = run.lines
    plan = plan_for(run.view)
    assert plan.relative_degree(("e", 0), 1) == 0
    assert not plan.moves_states(("e", 0)) and plan.moves_states(("e", 1))
    assert_array_equal(second.jumps[:, 0], first.lag)
    assert first.jumps.shape[1] == 0
    # that jump's arrival kinks the first input (through v_tilde), and the
    # kink reaches the second input as it is, one first delay later
    d1, d2 = first.lag[0], second.lag[0]
    assert np.any(np.abs(first.kinks[0] - (d1 + d2)) < 1e-12)
    assert np.any(np.abs(second.kinks[0] - (2 * d1 + d2)) < 1e-12)


@pytest.mark.parametrize("frequency", [0.1, 0.2])
def test_chain_of_delays_simulates_as_their_sum(frequency):
    """Two delays with a static gain between them against one delay of the
    summed length with the gain moved before it, from rest, step by step.

    The two runs differ only by the delay lines: the chain interpolates the
    first delay's output at the grid points (cubic, O(h^4)) and stores it as
    the second delay's input, which is interpolated again at the stages.
    With every kink and bend tracked (``switch_bends=True``) they agree to
    2.0e-9 of the largest state (measured over four periods from rest, R =
    10 m: 0.1 Hz at 512 steps per period, 1.3e-10 at 1024, fourth order;
    0.2 Hz at 256, 2.2e-9, and 3.7e-10 at 512). With the default, the bend
    that an acceleration switch puts into the command through v_tilde is
    not tracked (the seed's setting): the chain interpolates across it
    twice, the single delay once, and at 0.1 Hz they differ by 9.9e-7
    (2.4e-7 at 1024 steps: second order, the untracked bend's)."""
    chain, summed = chained_delay_loop(), summed_delay_loop()
    omega, amplitude = HZ * frequency, 10.0
    # the chain's shorter first delay sets the step of both
    n = int(steps_per_period(chain, [omega])[0])
    ours = BatchIntegrator(chain, [omega], [amplitude], n, switch_bends=True)
    theirs = BatchIntegrator(summed, [omega], [amplitude], n, switch_bends=True)
    worst = scale = 0.0
    for _ in range(4 * n):
        ours.advance()
        theirs.advance()
        worst = max(worst, float(np.max(np.abs(ours.x - theirs.x))))
        scale = max(scale, float(np.max(np.abs(theirs.x))))
    assert theirs.splits > 8                       # the limits were reached
    assert worst <= 1e-8 * scale


def test_chain_of_delays_settles_as_their_sum():
    """The default fast backend's steady state, chain against sum (measured
    6e-10 at 0.2 and 0.3 Hz, R = 10 m, where the limits are reached)."""
    chain, summed = chained_delay_loop(), summed_delay_loop()
    w = HZ * np.array([0.2, 0.3])
    ours = simulated_frequency_response(chain, w, 10.0, rtol=1e-9)
    theirs = simulated_frequency_response(summed, w, 10.0, rtol=1e-9)
    assert ours.converged.all() and np.all(ours.thd > 1e-2)
    assert_allclose(ours.complex, theirs.complex, rtol=1e-8, atol=0)
    assert np.all(np.abs(ours.complex - chain.linear_frequency_response(w)) > 0.1)


@pytest.mark.slow
def test_sensor_and_actuation_delays_against_pade():
    """p -> delay -> static controller -> delay -> saturation: the exact delay
    lines against the Padé blocks of nonlinear_system() (order 6) on the
    control backend. Started on the fast steady state (Padé states on the
    history sinusoids), the Padé loop stays on it: the first harmonic of its
    third period agrees to the tolerance of the other delay loops (1e-4 in
    |F|, 1e-3 rad)."""
    loop = sensor_and_actuation_delay_loop()
    omega, amplitude = HZ * 0.2, 6.0
    fast = simulated_frequency_response(loop, omega, amplitude, rtol=1e-8)
    assert fast.converged.all() and np.all(fast.thd > 1e-3)
    samples, periods = 256, 3
    t = np.arange(periods * samples + 1) * (2 * np.pi / omega / samples)
    slow = simulate_sinusoid(loop, omega, amplitude, t, backend="control",
                             initial_state=fast.final_state,
                             delay_history=fast.final_delay_history, pade_order=6,
                             solver_options={"method": "RK45", "rtol": 1e-9,
                                             "atol": 1e-9,
                                             "input_points_per_period": 2048})
    p = np.squeeze(slow.outputs["p"])[-samples - 1:-1]
    theta = omega * np.asarray(slow.time)[:samples]
    harmonic = 2j / samples * (p @ np.exp(-1j * theta)) / amplitude
    assert_allclose(abs(harmonic), fast.magnitude, rtol=1e-4, atol=0)
    assert abs(np.angle(harmonic / fast.complex[0])) <= 1e-3
