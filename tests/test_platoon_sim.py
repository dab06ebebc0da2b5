"""Tests of avsat.platoon_sim: the stacked platoon integrator against python-control,
the single-vehicle fast backend, linear theory and the DF cascade."""

from concurrent.futures import ProcessPoolExecutor

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose

from avsat import Platoon, simulate_runs
from avsat.platoon_sim import platoon_steps_per_period
from avsat.scenarios import (
    default_model,
    misjudged_model,
    mixed_platoon,
    string_unstable_platoon,
    truck_behind_car,
)
from avsat.simulate import simulated_frequency_response

HZ = 2 * np.pi

#: Measured agreement of the IDF cascade with simulation of the whole platoon
#: (tests below, notebook 06, README): first-harmonic amplitude of every
#: vehicle, relative, where the simulation reaches a periodic steady state.
#: (a) 46 frequencies, 0.05-0.5 Hz: at most 0.36 % (phase: 6.9 deg).
TRUCK_AMPLITUDE_RTOL = 0.005
#: (b) 49 frequencies, 0.02-0.5 Hz, against the nearest stable branch: at
#: most 2.4 % (at 0.14 Hz); the primary branch alone is off by up to 52 % at
#: 0.07-0.09 Hz, where the simulation from rest settles on another branch.
UNSTABLE_AMPLITUDE_RTOL = 0.025
#: (c) 46 frequencies, 0.05-0.5 Hz: 'idf' at most 22.3 % (vehicle 5 at
#: 0.09 Hz), 'didf' at most 11.0 % (vehicle 3 at 0.12 Hz). Both errors are
#: made at the truck (asymmetric limits) and carried along the string; above
#: 0.3 Hz both fall below 0.05 %, and at 0.4 Hz below 1e-4. Phase: 'idf'
#: <= 23 deg, 'didf' <= 34 deg (vehicle 3 near 0.08 Hz).
MIXED_IDF_AMPLITUDE_RTOL = 0.225
MIXED_DIDF_AMPLITUDE_RTOL = 0.11


def _three_vehicles():
    return Platoon([default_model(accel=True, velocity=True), misjudged_model(),
                    default_model(accel=True).replace(accel_limits=(-0.8, 0.8),
                                                      kv=1.5)])


def test_interconnected_system_matches_the_fast_platoon_backend():
    platoon = _three_vehicles()
    omega, amplitude = 0.6, 6.0
    count = int(platoon_steps_per_period(platoon.models, [omega])[0])
    step = 2 * np.pi / (omega * count)
    # output on grid points: the RK4 solution itself, not its dense output
    t = step * np.arange(0, int(20 / step), 4)
    fast = platoon.simulate(omega, amplitude, t)
    inputs_t = np.linspace(0, t[-1], 8001)
    ref = ct.input_output_response(
        platoon.nonlinear_system(), inputs_t,
        [amplitude * np.sin(omega * inputs_t),
         amplitude * omega * np.cos(omega * inputs_t)], t_eval=t,
        solve_ivp_method="RK45",
        solve_ivp_kwargs=dict(rtol=1e-8, atol=1e-8, max_step=0.1))
    assert ref.output_labels == fast.output_labels
    assert ref.state_labels == fast.state_labels
    # every vehicle saturates, so the comparison covers the switching
    for k, bound in ((1, 5.0), (2, 1.0), (3, 0.8)):
        # the saturation returns the limit itself: exact equality
        assert np.max(np.abs(fast.outputs[f"a[{k}]"])) == bound
    assert_allclose(fast.outputs, ref.outputs, rtol=0, atol=1e-4)
    assert_allclose(fast.states, ref.states, rtol=0, atol=1e-4)


def test_time_response_signals_respect_the_blocks():
    platoon = _three_vehicles()
    resp = platoon.simulate(0.6, 6.0, periods=3)
    for k, model in enumerate(platoon.models, start=1):
        sat_a, sat_v = model.accel_saturation, model.velocity_saturation
        assert_allclose(resp.outputs[f"a[{k}]"], sat_a(resp.outputs[f"a_cmd[{k}]"]),
                        rtol=0, atol=0)
        assert_allclose(resp.outputs[f"v[{k}]"], sat_v(resp.outputs[f"v_tilde[{k}]"]),
                        rtol=0, atol=0)
    assert resp.outputs.shape == (15, 3 * 128 + 1)


@pytest.mark.parametrize("model", [
    default_model(accel=True, velocity=True),
    misjudged_model(),
    default_model(accel=True, actuation_delay=0.3),
], ids=["both", "misjudged", "delay"])
def test_one_vehicle_platoon_is_the_single_vehicle_backend(model):
    w = HZ * np.array([0.05, 0.1, 0.3])
    single = simulated_frequency_response(model, w, 5.0, steps_per_period=64,
                                          max_periods=60)
    profile = Platoon([model]).amplitude_profile(w, 5.0, method="simulation",
                                                 steps_per_period=64, max_periods=60)
    # The same RK4 with the same steps and switch splitting: bit for bit
    # without delay. With delay the single-vehicle backend also splits the
    # step where vehicle 1's start-up jump of a_cmd arrives through the delay.
    assert profile.kind[0].tolist() == single.kind.tolist()
    assert_allclose(profile.response[0], single.complex, rtol=1e-7, atol=0)
    if model.actuation_delay == 0:
        assert np.array_equal(profile.response[0], single.complex, equal_nan=True)
        assert np.array_equal(profile.periods, single.periods)


def test_linear_platoon_with_delays_settles_on_the_product():
    models = [default_model(actuation_delay=0.2), default_model(actuation_delay=0.1),
              misjudged_model().replace(accel_limits=(-np.inf, np.inf),
                                        velocity_limits=(-np.inf, np.inf))]
    platoon = Platoon(models)
    w = HZ * np.array([0.1, 0.25])
    profile = platoon.amplitude_profile(w, 1.0, method="simulation", rtol=1e-7)
    assert profile.converged.all()
    assert_allclose(profile.response, platoon.linear_frequency_response(w),
                    rtol=1e-5, atol=0)
    # without limits p is a sinusoid: its peak is its first harmonic
    assert_allclose(profile.peak_amplitude, profile.amplitude, rtol=2e-4, atol=0)


def test_truck_cascade_agrees_with_simulation():
    platoon, omega, amplitude = truck_behind_car(num=6)
    sim = platoon.amplitude_profile(omega, amplitude, method="simulation",
                                    steps_per_period=128)
    idf = platoon.amplitude_profile(omega, amplitude)
    assert sim.converged.all()
    assert_allclose(idf.amplitude, sim.amplitude, rtol=TRUCK_AMPLITUDE_RTOL, atol=0)
    phase = np.abs(np.angle(idf.response / sim.response))
    assert np.degrees(phase).max() < 8
    # the truck's acceleration stays in its limit, the linear command would not
    linear = platoon.amplitude_profile(omega, amplitude, method="linear")
    assert np.all(linear.accel_amplitude > 1) and np.all(sim.peak_amplitude > 0)
    assert sim.string_stability().stable


def test_mixed_platoon_cascades_agree_with_simulation():
    """Scenario (c) at the worst frequencies of 'idf' (0.09 Hz) and 'didf'
    (0.12 Hz), and at 0.4 Hz, where both are close to exact."""
    platoon, omega, amplitude = mixed_platoon(num=46)
    pick = [int(np.argmin(np.abs(omega - HZ * f))) for f in (0.09, 0.12, 0.4)]
    w, leader = omega[pick], amplitude[pick]
    sim = platoon.amplitude_profile(w, leader, method="simulation",
                                    steps_per_period=128)
    assert sim.converged.all()
    errors = {}
    for method in ("idf", "didf"):
        cascade = platoon.amplitude_profile(w, leader, method=method)
        errors[method] = np.abs(cascade.amplitude - sim.amplitude) / sim.amplitude
    assert np.max(errors["idf"]) <= MIXED_IDF_AMPLITUDE_RTOL
    assert np.max(errors["didf"]) <= MIXED_DIDF_AMPLITUDE_RTOL
    # the bias-aware cascade is the better one where the truck saturates ...
    assert np.all(errors["didf"][1:, :2] < errors["idf"][1:, :2])
    assert np.max(errors["idf"][1:, 0]) > 2 * MIXED_DIDF_AMPLITUDE_RTOL
    # ... and both are exact to 1e-4 at 0.4 Hz
    assert np.max(errors["idf"][:, 2]) <= 1e-4 and np.max(errors["didf"][:, 2]) <= 1e-4
    # the car at the head is exact at every frequency: its limits are not reached
    assert np.max(errors["idf"][0]) <= 1e-4


def _nearest_branch_error(idf, sim):
    error = np.full(sim.amplitude.shape, np.nan)
    for i, branches in enumerate(idf.branches):
        for k in range(sim.n_vehicles):
            values = np.array([b.amplitude[k] for b in branches])
            values = values[np.isfinite(values)]
            if values.size and np.isfinite(sim.amplitude[k, i]):
                error[k, i] = np.min(np.abs(values - sim.amplitude[k, i])) \
                    / sim.amplitude[k, i]
    return error


def test_string_unstable_platoon_cascade_agrees_with_simulation():
    platoon, _, amplitude = string_unstable_platoon()
    w = HZ * np.array([0.04, 0.2])
    sim = platoon.amplitude_profile(w, amplitude, method="simulation",
                                    steps_per_period=64, rtol=1e-4)
    idf = platoon.amplitude_profile(w, amplitude)
    assert sim.converged.all()
    assert_allclose(idf.amplitude, sim.amplitude, rtol=UNSTABLE_AMPLITUDE_RTOL, atol=0)
    linear = platoon.amplitude_profile(w, amplitude, method="linear")
    assert linear.amplitude[-1, 1] > sim.amplitude[-1, 1]


@pytest.mark.slow
def test_string_unstable_platoon_branches_and_unsettled_windup():
    platoon, _, amplitude = string_unstable_platoon()
    w = HZ * np.array([0.08, 0.14])
    sim = platoon.amplitude_profile(w, amplitude, method="simulation",
                                    steps_per_period=64, rtol=1e-4, max_periods=150)
    idf = platoon.amplitude_profile(w, amplitude)
    # 0.08 Hz: several stable branches; the run from rest settles on one of
    # them, not the primary one
    assert sim.converged[:, 0].all() and idf.multivalued[:, 0].any()
    error = _nearest_branch_error(idf, sim)
    assert np.nanmax(error[:, 0]) < UNSTABLE_AMPLITUDE_RTOL
    assert np.nanmax(np.abs(idf.amplitude[:, 0] - sim.amplitude[:, 0])
                     / sim.amplitude[:, 0]) > 0.1
    # 0.14 Hz: the start-up transient winds up the last trucks' speed state;
    # no periodic steady state within the budget, and no number is returned
    assert not sim.converged[-1, 1]
    assert sim.kind[-1, 1] == "not settled" and np.isnan(sim.amplitude[-1, 1])
    assert np.nanmax(error[:, 1]) < UNSTABLE_AMPLITUDE_RTOL


def test_process_pool_simulation_equals_serial():
    platoon = Platoon([misjudged_model(), default_model(accel=True)])
    w = HZ * np.array([0.1, 0.2, 0.3])
    options = dict(method="simulation", steps_per_period=64, max_periods=40)
    serial = platoon.amplitude_profile(w, 2.0, **options)
    with ProcessPoolExecutor(2) as pool:
        fanned = platoon.amplitude_profile(w, 2.0, executor=pool, chunk_size=1,
                                           **options)
    for name in ("amplitude", "response", "accel_amplitude", "thd", "peak_amplitude"):
        assert np.array_equal(getattr(serial, name), getattr(fanned, name),
                              equal_nan=True), name
    assert serial.kind.tolist() == fanned.kind.tolist()


def test_refilled_batches_give_the_platoon_profile_bit_for_bit(monkeypatch):
    """A batch of 2 rows, refilled as its cases settle, gives the same
    arrays as one batch of all 6 frequencies."""
    platoon = Platoon([misjudged_model(), default_model(accel=True)])
    w = HZ * np.array([0.1, 0.15, 0.2, 0.25, 0.3, 0.4])
    options = dict(method="simulation", steps_per_period=64, max_periods=60)
    whole = platoon.amplitude_profile(w, 2.0, **options)
    monkeypatch.setattr(simulate_runs, "BATCH_ROWS", 2)
    monkeypatch.setattr(simulate_runs, "NUMPY_BATCH_ROWS", 2)
    refilled = platoon.amplitude_profile(w, 2.0, **options)
    assert len(set(whole.periods.ravel().tolist())) > 2
    for name in ("amplitude", "response", "accel_amplitude", "thd", "peak_amplitude",
                 "periods"):
        assert np.array_equal(getattr(whole, name), getattr(refilled, name),
                              equal_nan=True), name
    assert whole.kind.tolist() == refilled.kind.tolist()


def test_unconverged_vehicles_are_nan_with_their_kind():
    platoon = Platoon([misjudged_model()] * 2)
    w = HZ * np.array([0.02, 0.3])
    sim = platoon.amplitude_profile(w, 189.98, method="simulation",
                                    steps_per_period=64, max_periods=8)
    assert sim.kind.shape == (2, 2)
    bad = ~sim.converged
    assert bad.any()
    assert np.isnan(sim.amplitude[bad]).all() and np.isnan(sim.response[bad]).all()
    assert set(sim.kind[bad].tolist()) <= {"not settled", "subharmonic", "diverged"}
    assert (sim.kind[~bad] == "periodic").all()
