"""Tests of avsat.platoon: systems, linear products, the DF cascade and its branches."""

import math
from concurrent.futures import ProcessPoolExecutor

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose

from avsat import CarFollowingModel, Platoon, frequency_response, oscillation_candidates
from avsat.scenarios import (
    automated_truck,
    default_model,
    misjudged_model,
    mixed_platoon,
    string_unstable_platoon,
    truck_behind_car,
)

HZ = 2 * np.pi


def _random_linear_models(seed, count):
    rng = np.random.default_rng(seed)
    return [CarFollowingModel(rng.uniform(0.3, 2.0), rng.uniform(0.3, 2.5),
                              rng.uniform(0.0, 1.5)) for _ in range(count)]


# --------------------------------------------------------------------------
# linear


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("method", ["linear", "idf", "didf"])
def test_identical_linear_vehicles_give_T_to_the_k(seed, method):
    (model,) = _random_linear_models(seed, 1)
    platoon = Platoon([model] * 6)
    w = HZ * np.linspace(0.01, 0.6, 25)
    amplitude = 1.7
    profile = platoon.amplitude_profile(w, amplitude, method=method)
    T = model.linear_frequency_response(w)
    k = np.arange(1, 7)[:, None]
    assert_allclose(profile.amplitude, amplitude * np.abs(T) ** k, rtol=1e-10, atol=0)
    assert_allclose(profile.response, T**k, rtol=1e-10, atol=0)
    assert_allclose(profile.vehicle_response, np.broadcast_to(T, (6, w.size)),
                    rtol=1e-10, atol=0)
    assert not profile.multivalued.any()


def test_transfer_function_is_the_product():
    models = _random_linear_models(3, 4)
    platoon = Platoon(models)
    w = np.linspace(0.05, 4.0, 40)
    for k in range(1, 5):
        G = platoon.transfer_function(k)
        expected = np.prod([m.linear_frequency_response(w) for m in models[:k]], axis=0)
        assert_allclose(G(1j * w), expected, rtol=1e-9, atol=1e-12)
        assert G.output_labels == [f"p[{k}]"]
    assert_allclose(platoon.linear_frequency_response(w)[-1],
                    platoon.transfer_function()(1j * w), rtol=1e-9, atol=1e-12)


def test_transfer_function_with_delays_uses_pade():
    models = [default_model(actuation_delay=0.2), default_model(actuation_delay=0.1)]
    G = Platoon(models).transfer_function(pade_order=6)
    w = np.linspace(0.05, 2.0, 30)
    exact = Platoon(models).linear_frequency_response(w)[-1]
    assert_allclose(G(1j * w), exact, rtol=1e-6, atol=1e-9)


# --------------------------------------------------------------------------
# the python-control system


def test_nonlinear_system_labels_and_linear_limit():
    models = [default_model(), misjudged_model().replace(
        accel_limits=(-math.inf, math.inf), velocity_limits=(-math.inf, math.inf))]
    platoon = Platoon(models)
    sys = platoon.nonlinear_system()
    assert sys.input_labels == ["p_lead", "v_lead"]
    assert sys.output_labels == platoon.output_labels
    assert sys.output_labels[:5] == ["p[1]", "v[1]", "a_cmd[1]", "a[1]", "v_tilde[1]"]
    assert sys.state_labels == ["vehicle1_v_tilde", "vehicle1_p",
                                "vehicle2_v_tilde", "vehicle2_p"]
    # without limits the chained system is the linear product
    lin = ct.linearize(sys, np.zeros(4), np.zeros(2))
    G = platoon.transfer_function()
    w = np.linspace(0.1, 2.0, 7)
    from_ss = np.array([lin(1j * x)[sys.output_labels.index("p[2]")] for x in w])
    assert_allclose(from_ss @ np.array([1.0, 0.0]) + 1j * w * (from_ss @ [0.0, 1.0]),
                    G(1j * w), rtol=1e-9, atol=1e-12)


def test_single_vehicle_platoon_system_matches_the_model():
    model = default_model(accel=True)
    sys = Platoon([model]).nonlinear_system()
    t = np.linspace(0, 20, 401)
    u = [20 * np.sin(t), 20 * np.cos(t)]
    a = ct.input_output_response(sys, t, u)
    b = ct.input_output_response(model.nonlinear_system(), t, u)
    assert_allclose(a.outputs, b.outputs, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------
# the cascade


def test_cascade_first_vehicle_is_frequency_response():
    platoon, omega, amplitude = mixed_platoon(num=9)
    for method in ("idf", "didf"):
        profile = platoon.amplitude_profile(omega, amplitude, method=method)
        single = [complex(frequency_response(platoon[0], [w], r, method=method)
                          .complex[0])
                  for w, r in zip(omega, amplitude, strict=True)]
        assert_allclose(profile.vehicle_response[0], single, rtol=1e-13, atol=0)
        # vehicle 2 sees vehicle 1's amplitude as its leader
        second = [complex(frequency_response(platoon[1], [w], r, method=method)
                          .complex[0])
                  for w, r in zip(omega, profile.amplitude[0], strict=True)]
        assert_allclose(profile.vehicle_response[1], second, rtol=1e-13, atol=0)


def test_cascade_amplitudes_and_phases_accumulate():
    platoon, omega, amplitude = mixed_platoon(num=7)
    profile = platoon.amplitude_profile(omega, amplitude)
    assert profile.amplitude.shape == (5, 7)
    assert_allclose(profile.response, np.cumprod(profile.vehicle_response, axis=0),
                    rtol=1e-12, atol=0)
    assert_allclose(profile.amplitude, np.abs(profile.response) * amplitude,
                    rtol=1e-12, atol=0)
    assert_allclose(profile.amplification, np.abs(profile.vehicle_response),
                    rtol=0, atol=0)


def test_truck_saturates_in_a_string_stable_platoon():
    platoon, omega, amplitude = truck_behind_car(num=10)
    linear = platoon.amplitude_profile(omega, amplitude, method="linear")
    idf = platoon.amplitude_profile(omega, amplitude)
    # linearly the truck's command is 3 |T| m/s^2, beyond its 1 m/s^2 ...
    assert np.all(linear.accel_amplitude > automated_truck().accel_saturation.upper)
    assert_allclose(linear.accel_amplitude[0],
                    3 * np.abs(automated_truck().linear_frequency_response(omega)),
                    rtol=1e-12, atol=0)
    # ... so the truck saturates everywhere, yet stays string stable
    assert idf.saturated.all()
    assert linear.string_stability().stable and idf.string_stability().stable
    assert np.all(idf.amplitude < linear.amplitude)


def test_string_unstable_platoon_is_bounded_by_the_limits():
    platoon, _, amplitude = string_unstable_platoon()
    w = HZ * np.array([0.11, 0.13, 0.16])
    linear = platoon.amplitude_profile(w, amplitude, method="linear")
    idf = platoon.amplitude_profile(w, amplitude)
    verdict = linear.string_stability()
    assert not verdict.stable
    assert verdict.worst_vehicle == 1        # identical vehicles: all amplify alike
    assert_allclose(verdict.max_amplification, 1.4346, rtol=1e-4, atol=0)
    # linear growth is geometric; the DF's stops at a bound where |F| -> 1
    assert np.all(np.diff(linear.amplitude, axis=0) > 0)
    assert linear.amplitude[-1].max() > 20
    assert idf.amplitude.max() < 3
    assert_allclose(idf.amplification[-1], 1.0, rtol=0, atol=1e-3)


def test_branches_follow_every_stable_candidate():
    platoon = Platoon([misjudged_model()] * 4)
    w = HZ * np.array([0.1])
    profile = platoon.amplitude_profile(w, 1.8)
    # the first truck is the jump-resonance point: two stable candidates
    stable = [c for c in oscillation_candidates(misjudged_model(), w[0], 1.8)
              if c.stable]
    assert len(stable) == 2
    branches = profile.branches[0]
    assert profile.n_branches[0, 0] == 2 and profile.multivalued[0, 0]
    assert branches[0].primary and branches[0].choice[0] == 0
    firsts = sorted({b.choice[0] for b in branches})
    assert firsts == [0, 1]
    for branch in branches:
        assert branch.candidates[0].response == stable[branch.choice[0]].response
        # each vehicle's candidate answers the amplitude of the one ahead
        ahead = np.concatenate([[1.8], branch.amplitude[:-1]])
        for k, cand in enumerate(branch.candidates):
            assert cand.stable
            assert_allclose(cand.amplitude, ahead[k], rtol=1e-14, atol=0)
    assert len({b.choice for b in branches}) == len(branches)
    assert profile.n_branches[-1, 0] == len(branches)
    # the primary branch is the profile's value
    assert_allclose(profile.amplitude[:, 0], branches[0].amplitude, rtol=0, atol=0)


def test_max_branches_truncates_and_says_so():
    platoon = Platoon([misjudged_model()] * 10)
    w = HZ * np.array([0.07, 0.3])
    full = platoon.amplitude_profile(w, 1.0)
    assert len(full.branches[0]) > 2 and not full.truncated.any()
    capped = platoon.amplitude_profile(w, 1.0, max_branches=2)
    assert capped.truncated.tolist() == [True, False]
    assert len(capped.branches[0]) <= 2
    assert_allclose(capped.amplitude, full.amplitude, rtol=0, atol=0)


def test_string_stability_counts_every_branch():
    platoon = Platoon([misjudged_model()] * 10)
    w = HZ * np.linspace(0.05, 0.3, 26)
    profile = platoon.amplitude_profile(w, 1.0)
    verdict = profile.string_stability()
    everything = max(np.nanmax(np.abs(b.vehicle_response))
                     for found in profile.branches for b in found)
    assert verdict.max_amplification == everything
    assert not verdict.stable and verdict.branch is not None
    assert "UNSTABLE" in repr(verdict)


def test_no_stable_candidate_ends_a_branch_with_nan():
    # a delayed AV with a self-sustained oscillation: no bound at some omega
    model = default_model(accel=True, actuation_delay=1.5)
    platoon = Platoon([default_model(accel=True), model, default_model()])
    w = HZ * np.linspace(0.05, 0.5, 30)
    profile = platoon.amplitude_profile(w, 5.0)
    ended = profile.no_stable | profile.unbounded
    assert ended.any()
    for i in np.flatnonzero(ended.any(axis=0)):
        k = int(np.flatnonzero(ended[:, i])[0])
        assert np.isfinite(profile.amplitude[:k, i]).all()
        assert np.isnan(profile.amplitude[k:, i]).all()
        assert profile.branches[i][0].end == k + 1


def test_executor_gives_the_serial_cascade_bit_for_bit():
    platoon, omega, amplitude = mixed_platoon(num=12)
    serial = platoon.amplitude_profile(omega, amplitude, method="didf")
    with ProcessPoolExecutor(2) as pool:
        fanned = platoon.amplitude_profile(omega, amplitude, method="didf",
                                           executor=pool, chunk_size=5)
    for name in ("amplitude", "response", "vehicle_response", "accel_amplitude",
                 "n_branches"):
        assert np.array_equal(getattr(serial, name), getattr(fanned, name),
                              equal_nan=True), name
    assert [[b.choice for b in p] for p in serial.branches] == \
        [[b.choice for b in p] for p in fanned.branches]


def test_plot_overlays_methods():
    platoon = Platoon([misjudged_model()] * 4)
    w = HZ * np.linspace(0.05, 0.3, 11)
    profiles = [platoon.amplitude_profile(w, 1.0, method=m) for m in ("linear", "idf")]
    # the simulation on its own, coarser grid (0.1 and 0.2 Hz are on it)
    simulated = platoon.amplitude_profile(w[::2], 1.0, method="simulation",
                                          steps_per_period=64, max_periods=100)
    cplt = profiles[1].plot(profiles[0], simulated, vehicles=[2, 4],
                            frequencies=[0.1, 0.2])
    assert isinstance(cplt, ct.ControlPlot)
    assert cplt.axes.shape == (2, 1)
    labels = [t.get_text() for t in cplt.legend.get_texts()]
    assert labels == ["leader R", "idf", "idf: other stable", "linear", "simulation"]
    notes = [t.get_text() for t in cplt.axes[0, 0].texts]
    assert notes == ["vehicle 2", "vehicle 4"]
    # top panel: the simulated curves are the simulated amplitudes
    drawn = [line for line in cplt.lines[0, 0] if line.get_label() == "simulation"]
    assert len(drawn) == 1
    assert_allclose(drawn[0].get_xdata(), simulated.frequency_hz, rtol=0, atol=0)
    assert np.array_equal(drawn[0].get_ydata(), simulated.amplitude[1], equal_nan=True)
    # bottom panel: leader + 4 vehicles per line, 2 frequencies x 3 methods
    assert all(len(line.get_xdata()) == 5 for line in cplt.lines[1, 0])
    assert len(cplt.lines[1, 0]) == 6
    bottom = [line.get_label() for line in cplt.lines[1, 0]]
    assert "simulation, 0.1 Hz" in bottom and "simulation, 0.2 Hz" in bottom


# --------------------------------------------------------------------------
# errors


@pytest.mark.parametrize("models, message", [
    ([], "at least one vehicle"),
    (None, "sequence of CarFollowingModel"),
    ([default_model(), "car"], r"models\[1\] \(vehicle 2\)"),
])
def test_bad_models(models, message):
    with pytest.raises(ValueError, match=message):
        Platoon(models)


@pytest.mark.parametrize("kwargs, error, message", [
    (dict(method="bogus"), ValueError, "method must be one of"),
    (dict(omega=[0.0, 1.0]), ValueError, "omega must be > 0"),
    (dict(omega=[[1.0]]), ValueError, "omega must be a scalar or 1-D"),
    (dict(amplitude=-1.0), ValueError, "amplitude R must be >= 0"),
    (dict(amplitude=[1.0, 2.0, 3.0]), ValueError, "omega's shape"),
    (dict(method="df_approx"), ValueError, "undefined for vehicle 1"),
    (dict(max_branches=0), ValueError, "max_branches must be an integer >= 1"),
    (dict(bogus=1), TypeError, "bogus"),
    (dict(method="simulation", bogus=1), TypeError, "bogus"),
    (dict(method="simulation", amplitude=0.0), ValueError, "> 0"),
    (dict(method="simulation", rtol=2.0), ValueError, "rtol must be in"),
    (dict(method="simulation", max_periods=3), ValueError, "max_periods"),
    (dict(method="simulation", steps_per_period=4), ValueError, "steps_per_period"),
])
def test_bad_profile_arguments(kwargs, error, message):
    args = dict(omega=[0.5, 1.0], amplitude=1.0)
    args.update(kwargs)
    platoon = Platoon([default_model(accel=True, velocity=True)])
    with pytest.raises(error, match=message):
        platoon.amplitude_profile(args.pop("omega"), args.pop("amplitude"), **args)


@pytest.mark.parametrize("vehicle", [0, 3, 1.5, True])
def test_bad_vehicle_index(vehicle):
    with pytest.raises(ValueError, match=r"vehicle must be an integer in \[1, 2\]"):
        Platoon([default_model()] * 2).transfer_function(vehicle)


# --------------------------------------------------------------------------
# command line


def test_cli_platoon_prints_tables_and_plot(tmp_path):
    import io

    from avsat.cli import main

    out = io.StringIO()
    plot = tmp_path / "profile.png"
    assert main(["platoon", "unstable", "--quick", "--methods", "linear", "idf",
                 "--plot", str(plot)], out=out) == 0
    text = out.getvalue()
    assert "platoon scenario 'unstable', 10 vehicle(s), 5 frequencies" in text
    assert "string UNSTABLE" in text and "## Amplitude along the string" in text
    assert plot.stat().st_size > 0
    rows = [line.split() for line in text.splitlines() if line.startswith("      10")]
    linear, idf = (float(v.rstrip("*")) for v in rows[0][1:3])
    assert linear > 20 and idf < 3


def test_cli_platoon_rejects_unknown_scenario(capsys):
    from avsat.cli import main

    with pytest.raises(SystemExit):
        main(["platoon", "convoy"])
    assert "invalid choice" in capsys.readouterr().err


def test_generic_method_path_equals_the_vectorised_one():
    # methods without a vectorised path go through frequency_response per omega
    from avsat.platoon import _generic_solutions, _vehicle_solutions

    platoon, omega, amplitude = mixed_platoon(num=5)
    for method in ("idf", "didf", "linear"):
        fast = _vehicle_solutions(platoon[1], omega, amplitude, method, {})
        slow = _generic_solutions(platoon[1], omega, amplitude, method, {})
        for (a, reason_a), (b, reason_b) in zip(fast, slow, strict=True):
            assert reason_a == reason_b
            assert [s.response for s in a] == [s.response for s in b]
            assert_allclose([s.accel_amplitude for s in a],
                            [s.accel_amplitude for s in b], rtol=1e-14, atol=0)
