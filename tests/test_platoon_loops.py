"""Platoons of general loops: lags, feed-forward of a_lead, jerk limits, composed
loops; the stacked-loop simulator against the single-vehicle backend and
python-control, the DF cascade on general vehicles, construction errors."""

import control as ct
import numpy as np
import pytest
from loop_cases import chained_delay_loop, sensor_and_actuation_delay_loop
from numpy.testing import assert_allclose

import avsat
from avsat import CarFollowingModel, Platoon, SaturatedLoop, SaturationBlock
from avsat.platoon_sim import platoon_steps_per_period
from avsat.platoon_string import StringLoop
from avsat.scenarios import default_model, lagged_model, misjudged_model
from avsat.simulate import simulated_frequency_response

HZ = 2 * np.pi


def _feedforward(**kwargs):
    """A follower that feeds its predecessor's realised acceleration forward."""
    options = dict(accel_limits=(-3, 2), actuator_lag=0.3, feedforward_gain=0.3)
    options.update(kwargs)
    return CarFollowingModel(0.8, 1.0, 1.2, **options)


def _composed(*, speed="v", accel="a", limits=(-3, 2)):
    """The seed's loop with an accel limit, composed by hand; signal names chosen."""
    kd, kv, gap = 0.8, 1.0, 1.2
    return SaturatedLoop([
        ct.ss([], [], [], [[kd, kv, -kd, -kv - kd * gap]],
              inputs=["p_lead", "v_lead", "p", speed], outputs=["a_cmd"],
              name="controller"),
        SaturationBlock(avsat.Saturation(*limits), "a_cmd", accel),
        ct.tf([1], [1, 0], inputs=accel, outputs=speed, name="speed"),
        ct.tf([1], [1, 0], inputs=speed, outputs="p", name="position"),
    ], name="composed")


def _harmonic(t, y, omega):
    """First harmonic X of y over whole periods of equally spaced samples."""
    phase = omega * t
    return 2 * np.mean(y * np.sin(phase)) + 2j * np.mean(y * np.cos(phase))


# --------------------------------------------------------------------------
# the stacked loop


def test_string_loop_chains_each_follower_to_its_predecessor():
    string = StringLoop([lagged_model(0.5), _feedforward(), default_model(accel=True)])
    view = string.view
    assert view.state_labels == ("v_tilde", "p", "a", "v_tilde[2]", "p[2]", "a[2]",
                                 "v_tilde[3]", "p[3]")
    assert [string.signal(k, "a_lead") for k in (1, 2, 3)] == ["a_lead", "a", "a[2]"]
    assert [list(string.states(k)) for k in (1, 2, 3)] == [[0, 1, 2], [3, 4, 5], [6, 7]]
    # every bounded saturation of every vehicle is a saturation of the string
    assert sorted(view.saturation_names) == sorted(
        ["accel_saturation", "accel_saturation[2]", "accel_saturation[3]"])
    # the string reads only the platoon leader's p_lead and v_lead
    assert string.loop.exogenous_inputs == ("p_lead", "v_lead")
    # a one-vehicle string is the vehicle's own loop
    model = lagged_model(0.5)
    assert StringLoop([model]).loop is model


def test_string_loop_linear_response_is_the_platoon_product():
    platoon = Platoon([lagged_model(0.5), _feedforward(), _composed()])
    w = HZ * np.array([0.03, 0.1, 0.3, 1.0])
    G = platoon.string_loop.view.frequency_matrices(w, outputs=("p", "p[2]", "p[3]"))
    W = platoon.string_loop.view.leader_vector(G.s)
    y = np.linalg.solve(np.eye(G.yu.shape[1]) - G.yu,
                        np.einsum("kij,kj->ki", G.yw, W)[:, :, None])[:, :, 0]
    z = np.einsum("kij,kj->ki", G.zw, W) + np.einsum("kij,kj->ki", G.zu, y)
    assert_allclose(z.T, platoon.linear_frequency_response(w), rtol=1e-12, atol=1e-14)


# --------------------------------------------------------------------------
# simulation against references


@pytest.mark.parametrize("model", [
    lagged_model(0.5),
    lagged_model(0.3, jerk_limits=(-2, 2)),
    default_model(accel=True, actuation_delay=0.3),
], ids=["lag", "jerk", "delay"])
def test_one_vehicle_platoon_is_the_single_vehicle_backend(model):
    """A one-vehicle string is the vehicle's own loop run by the same
    BatchIntegrator with the same watched signals and settings: bit for bit
    (delay included), so the tolerance is 0."""
    w = HZ * np.array([0.05, 0.1, 0.3])
    single = simulated_frequency_response(model, w, 5.0, steps_per_period=64,
                                          max_periods=80)
    profile = Platoon([model]).amplitude_profile(w, 5.0, method="simulation",
                                                 steps_per_period=64, max_periods=80)
    assert profile.kind[0].tolist() == single.kind.tolist()
    assert np.array_equal(profile.response[0], single.complex, equal_nan=True)
    assert np.array_equal(profile.periods, single.periods)
    assert np.array_equal(profile.thd[0], single.thd, equal_nan=True)


@pytest.mark.slow
def test_feedforward_follower_matches_input_output_response():
    """Without delays the python-control system is exact; the difference is
    the integration error of both (RK4 at >= 256 steps per period against
    LSODA at rtol 1e-10) and python-control's linear interpolation of the
    leader between its time points (8192 per period: 7e-8 of R)."""
    platoon = Platoon([lagged_model(0.5), _feedforward(accel_limits=(-1.5, 1.0))])
    omega, amplitude, periods = HZ * 0.15, 6.0, 8
    period = 2 * np.pi / omega
    count = int(platoon_steps_per_period(platoon.models, [omega])[0])
    t = np.arange(periods * count + 1) * (period / count)   # the RK4 grid itself
    fast = platoon.simulate(omega, amplitude, t)
    t_in = np.linspace(0, t[-1], periods * 8192 + 1)
    ref = ct.input_output_response(
        platoon.nonlinear_system(), t_in,
        [amplitude * np.sin(omega * t_in), amplitude * omega * np.cos(omega * t_in)],
        t_eval=t, solve_ivp_method="LSODA",
        solve_ivp_kwargs=dict(rtol=1e-10, atol=1e-10, max_step=period / 256))
    assert ref.output_labels == fast.output_labels
    assert ref.state_labels == fast.state_labels
    # both vehicles reach their acceleration limits (the follower's command
    # includes 0.3 a of the lagged car ahead)
    for k, bound in ((1, 2.0), (2, 1.0)):
        assert np.max(np.asarray(fast.outputs[f"a_sat[{k}]"])) == bound
    # measured: positions 1.3e-6 m, speeds 3.9e-7 m/s, accelerations 1.5e-6
    # m/s^2, jerks 4.4e-6 m/s^3 (of 6 m, 5.6 m/s, 3 m/s^2, 8 m/s^3)
    assert_allclose(np.asarray(fast.states), np.asarray(ref.states), rtol=0,
                    atol=3e-6)
    assert_allclose(np.asarray(fast.outputs), np.asarray(ref.outputs), rtol=0,
                    atol=1e-5)
    # the first harmonic of each position over the last period
    last = t >= t[-1] - period - 1e-9
    window = slice(np.flatnonzero(last)[0], t.size - 1)
    for k in (1, 2):
        ours = _harmonic(t[window], np.asarray(fast.outputs[f"p[{k}]"])[window], omega)
        theirs = _harmonic(t[window], np.asarray(ref.outputs[f"p[{k}]"])[window],
                           omega)
        assert_allclose(ours, theirs, rtol=5e-7, atol=0)      # measured 1.2e-7


def test_feedforward_platoon_settles_on_the_linear_product_without_limits():
    models = [CarFollowingModel(0.8, 1.0, 1.2, actuator_lag=0.5),
              _feedforward(accel_limits=(-np.inf, np.inf)),
              _composed(limits=(-np.inf, np.inf))]
    platoon = Platoon(models)
    w = HZ * np.array([0.1, 0.25])
    profile = platoon.amplitude_profile(w, 1.0, method="simulation", rtol=1e-7)
    assert profile.converged.all()
    assert_allclose(profile.response, platoon.linear_frequency_response(w),
                    rtol=1e-5, atol=0)


# --------------------------------------------------------------------------
# the DF cascade on general loops


def test_linear_cascade_of_a_feedforward_follower_is_the_linear_product():
    platoon = Platoon([lagged_model(0.5), _feedforward(), _feedforward(
        actuator_lag=0.0)])
    w = HZ * np.linspace(0.02, 0.6, 9)
    profile = platoon.amplitude_profile(w, 2.0, method="linear")
    assert_allclose(profile.response, platoon.linear_frequency_response(w),
                    rtol=1e-12, atol=0)
    # vehicle 2's factor is its own loop's T (its a_lead = -w^2 p_lead)
    assert_allclose(profile.vehicle_response[1],
                    platoon.models[1].linear_frequency_response(w), rtol=1e-12, atol=0)


def test_cascade_role_amplitudes_are_nan_without_the_role():
    """A composed loop whose speed is not named 'v' has no 'velocity' role
    (and cannot lead a follower that reads v_lead: it is the last vehicle)."""
    composed = _composed(speed="speed")
    platoon = Platoon([lagged_model(0.5), composed])
    w = HZ * np.array([0.05, 0.2])
    for method in ("linear", "idf"):
        profile = platoon.amplitude_profile(w, 3.0, method=method)
        assert np.all(np.isfinite(profile.velocity_amplitude[0]))   # v_tilde
        assert np.all(np.isnan(profile.velocity_amplitude[1]))
        assert np.all(np.isfinite(profile.accel_amplitude))         # a_cmd, both
    simulated = platoon.amplitude_profile(w, 3.0, method="simulation",
                                          steps_per_period=64)
    assert simulated.converged.all()
    assert_allclose(simulated.accel_amplitude[1],
                    platoon.amplitude_profile(w, 3.0, method="idf").accel_amplitude[1],
                    rtol=0.05, atol=0)


def test_idf_cascade_on_a_jerk_limited_vehicle():
    jerk = lagged_model(0.3, jerk_limits=(-2, 2))
    platoon = Platoon([jerk, jerk])
    w = HZ * np.array([0.05, 0.1, 0.3])
    profile = platoon.amplitude_profile(w, 5.0, method="idf")
    assert np.all(np.isfinite(profile.amplitude))
    assert profile.saturated[0, 2]
    # at 0.3 Hz the jerk limit holds both vehicles far below linear theory
    linear = platoon.amplitude_profile(w, 5.0, method="linear")
    assert np.all(profile.amplitude[:, 2] < 0.5 * linear.amplitude[:, 2])
    # the bias-aware rule solves this loop's coupled DC balance
    # (`avsat.dcbalance`; refused before it)
    didf = platoon.amplitude_profile(w, 5.0, method="didf")
    assert np.all(np.isfinite(didf.amplitude))
    assert np.all(didf.amplitude[:, 2] < 0.5 * linear.amplitude[:, 2])


def test_df_approx_guard_is_frequency_responses_rule():
    lag = lagged_model(0.5)                        # one bounded saturation
    both = default_model(accel=True, velocity=True)
    w = HZ * np.array([0.1])
    profile = Platoon([lag]).amplitude_profile(w, 1.0, method="df_approx")
    single = avsat.frequency_response(lag, w, 1.0, method="df_approx")
    assert_allclose(profile.response[0], single.complex, rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="undefined for vehicle 2: it bounds 2"):
        Platoon([lag, both]).amplitude_profile(w, 1.0, method="df_approx")


# --------------------------------------------------------------------------
# construction errors


@pytest.mark.parametrize("models, message", [
    ([_composed(accel="acc"), _feedforward()],
     "vehicle 2 reads 'a_lead', but vehicle 1 .* no output 'a'"),
    ([lagged_model(), _composed(speed="speed"), default_model()],
     "vehicle 3 reads 'v_lead', but vehicle 2 .* no output 'v'"),
    ([lagged_model(), "car"], r"models\[1\] \(vehicle 2\) must be a SaturatedLoop"),
    (None, "sequence of CarFollowingModel or any other SaturatedLoop"),
    ([], "at least one vehicle"),
], ids=["no a before feed-forward", "no v before v_lead", "not a loop", "None",
        "empty"])
def test_bad_strings(models, message):
    with pytest.raises(ValueError, match=message):
        Platoon(models)


def test_a_leader_without_a_may_lead_a_follower_without_feedforward():
    platoon = Platoon([_composed(accel="acc"), lagged_model(0.5)])
    assert platoon.nonlinear_system().input_labels == ["p_lead", "v_lead"]
    w = HZ * np.array([0.1])
    sim = platoon.amplitude_profile(w, 2.0, method="simulation", steps_per_period=64)
    assert sim.converged.all()


def test_delayed_platoon_start_up_converges():
    """Each delay is the single-vehicle backend's DelayLine: the jump of
    a_cmd at t = 0 arrives exactly one delay later. The seed's platoon
    integrator interpolated across it: its vehicle 1 was 3.4e-2 m off a
    converged run here (measured against 8192 steps per period, at the 616
    of the default); now every position is within 2e-6 m of a run at 2048
    steps, every state within 5e-5 (measured 2.7e-5, next to a switch of
    vehicle 2's speed limit: the dense output between grid points)."""
    platoon = Platoon([default_model(accel=True, actuation_delay=0.3),
                       misjudged_model(actuation_delay=0.1),
                       default_model(accel=True, velocity=True, actuation_delay=0.2)])
    omega = 0.6
    t = np.linspace(0, 3 * 2 * np.pi / omega, 3 * 128 + 1)
    fine = platoon.simulate(omega, 6.0, t, steps_per_period=2048)
    coarse = platoon.simulate(omega, 6.0, t)
    assert int(platoon_steps_per_period(platoon.models, [omega])[0]) < 1024
    assert_allclose(np.asarray(coarse.states), np.asarray(fine.states), rtol=0,
                    atol=5e-5)
    positions = [coarse.state_labels.index(f"vehicle{k}_p") for k in (1, 2, 3)]
    assert_allclose(np.asarray(coarse.states)[positions],
                    np.asarray(fine.states)[positions], rtol=0, atol=2e-6)


#: Settled responses p_k / p_lead of two delayed seed trucks (0.3 s, then 0.1 s
#: of actuation delay, both limits) at 1 rad/s, R = 6 m, rtol 1e-10, as
#: computed by the platoon integrator of commit 1e6949b, before the general
#: loops (its own cubic delay history, which reached across the jump at t = 0).
_PRE_REDESIGN_DELAYED_STRING = (0.7454168539252779 - 0.3574465852389941j,
                                0.39166691036832313 - 0.5028515707446709j)


def test_delayed_seed_platoon_settles_where_it_did_before_the_redesign():
    """The delay lines changed the start-up transient (the test above), not
    the steady state: run to rtol 1e-10, the string settles on the responses
    the pre-redesign integrator gave, to 1e-12 (measured 5e-14). At the default
    rtol of 1e-5 the two differ by up to 6e-8, because the detector stops
    after the same few periods on transients that started differently; both
    are then within 5e-7 of the converged responses."""
    models = [default_model(accel=True, velocity=True, actuation_delay=d)
              for d in (0.3, 0.1)]
    profile = Platoon(models).amplitude_profile(np.array([1.0]), 6.0,
                                                method="simulation", rtol=1e-10,
                                                max_periods=600)
    assert profile.kind[:, 0].tolist() == ["periodic", "periodic"]
    assert_allclose(profile.response[:, 0], _PRE_REDESIGN_DELAYED_STRING,
                    rtol=1e-12, atol=0)


def test_platoon_simulations_are_budgeted_and_checked():
    from avsat.scenarios import default_model

    stiff = avsat.CarFollowingModel(1e6, 1, 1, accel_limits=(-3, 2))
    platoon = avsat.Platoon([default_model(accel=True), stiff])
    w = 2 * np.pi * np.array([0.1, 0.2])
    with pytest.raises(ValueError, match=r"vehicle 2.*max_steps="):
        platoon.amplitude_profile(w, 1.0, method="simulation")
    with pytest.raises(ValueError, match=r"simulate_platoon: vehicle 2"):
        platoon.simulate(1.0, 1.0)
    short = avsat.Platoon([default_model(accel=True)] * 2)
    with pytest.raises(ValueError, match="omega must be a scalar"):
        short.simulate(w, 1.0)
    with pytest.raises(ValueError, match="amplitude must be a scalar"):
        short.simulate(1.0, [1.0, 2.0])
    profile = short.amplitude_profile(w, 1.0, method="linear")
    for bad in (-1.0, float("nan"), float("inf"), "1"):
        with pytest.raises(ValueError, match="tolerance"):
            profile.string_stability(tolerance=bad)


# --------------------------------------------------------------------------
# delays in series


def test_platoon_of_delay_chains():
    """Vehicles whose delays follow each other through static blocks, and a
    feed-forward follower with an actuation delay behind a car whose ``a``
    is its own delayed command without a lag: the string's delays then form
    a chain across vehicles as well. In the linear regime the simulation
    settles on the exact linear product; saturated, every vehicle settles,
    and a one-vehicle string is the single-vehicle backend bit for bit."""
    chained = chained_delay_loop()
    models = [sensor_and_actuation_delay_loop(), chained,
              CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
                                feedforward_gain=0.3, actuation_delay=0.2)]
    platoon = Platoon(models)
    view = platoon.string_loop.view
    names = view.delay_names
    graph = view.delay_graph
    # vehicle 2's second delay feeds vehicle 3's delay statically (through
    # its a and vehicle 3's feed-forward)
    assert graph.sum() == 3
    third = names.index("delay[3]")
    assert [names[j] for j in np.flatnonzero(graph[third])] == ["second_delay[2]"]
    w = HZ * np.array([0.1, 0.25])
    linear = platoon.amplitude_profile(w, 0.2, method="simulation", rtol=1e-7)
    assert linear.converged.all()
    assert_allclose(linear.response, platoon.linear_frequency_response(w),
                    rtol=1e-5, atol=0)
    saturated = platoon.amplitude_profile(w, 8.0, method="simulation")
    assert saturated.converged.all() and np.all(saturated.thd > 1e-3)
    single = simulated_frequency_response(chained, w, 5.0, steps_per_period=64,
                                          max_periods=80)
    profile = Platoon([chained]).amplitude_profile(w, 5.0, method="simulation",
                                                   steps_per_period=64,
                                                   max_periods=80)
    assert np.array_equal(profile.response[0], single.complex, equal_nan=True)
