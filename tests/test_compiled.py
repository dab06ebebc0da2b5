"""The compiled step (avsat.compiled) against the numpy step it replaces."""

import math
import os
import weakref

import numpy as np
import pytest
from loop_cases import composed_loop
from numpy.testing import assert_allclose, assert_array_equal

from avsat import CarFollowingModel, compiled
from avsat.fastsim import BatchIntegrator
from avsat.loopplan import plan_for
from avsat.scenarios import default_model
from avsat.simulate import simulated_frequency_response
from avsat.steady_state import PeriodSums

INF = math.inf
#: Largest difference allowed between the two steps, relative to R: both do
#: the same operations in the same order; only sin and cos inside a split
#: step come from different libraries.
AGREEMENT = 1e-12

LOOPS = {
    "seed, both limits": default_model(accel=True, velocity=True),
    "asymmetric accel, one-sided speed": CarFollowingModel(
        1.0, 2.0, 1.0, accel_limits=(-3.0, 2.0), velocity_limits=(-INF, 6.0)),
    "lag, jerk and feed-forward": CarFollowingModel(
        0.8, 1.5, 1.2, accel_limits=(-2.0, 2.0), actuator_lag=0.3,
        feedforward_gain=0.5, jerk_limits=(-4.0, 4.0)),
    "composed loop": composed_loop(),
}


def _grid(size=8):
    omega, amplitude = np.meshgrid(2 * np.pi * np.linspace(0.1, 0.5, size),
                                   np.linspace(0.5, 40.0, size))
    return omega.ravel(), amplitude.ravel()


def _stepped(model, compiled_step, periods=6, n_steps=256):
    omega, amplitude = _grid()
    run = BatchIntegrator(model, omega, amplitude, n_steps, compiled=compiled_step)
    for _ in range(periods * n_steps):
        run.advance()
    return run, amplitude


@pytest.mark.parametrize("name", list(LOOPS))
def test_the_compiled_step_equals_the_numpy_step(name):
    model = LOOPS[name]
    fast, amplitude = _stepped(model, True)
    slow, _ = _stepped(model, False)
    assert fast._kernel is not None and slow._kernel is None
    # the grid reaches the limits: steps are split, and the same ones
    assert slow.splits > 100
    assert fast.splits == slow.splits
    scale = amplitude[None, :]
    assert_allclose(fast.x / scale, slow.x / scale, rtol=0, atol=AGREEMENT)
    a, b = fast.sample(), slow.sample()
    assert_allclose(a.dx / scale, b.dx / scale, rtol=0, atol=AGREEMENT)
    for name_ in ("p", *model.view.saturation_outputs):
        assert_allclose(a[name_] / amplitude, b[name_] / amplitude, rtol=0,
                        atol=AGREEMENT)


def test_loops_of_one_structure_share_a_kernel():
    # the structure: which coefficients are nonzero, which limits are finite
    first = plan_for(CarFollowingModel(1.3, 2.0, 1.4, accel_limits=(-5, 5)).view)
    other = plan_for(CarFollowingModel(0.4, 1.1, 1.7, accel_limits=(-2, 3)).view)
    one_sided = plan_for(CarFollowingModel(1.3, 2.0, 1.4, accel_limits=(-INF, 5)).view)
    assert compiled.step_kernel(first) is compiled.step_kernel(other)
    assert compiled.step_kernel(first) is not compiled.step_kernel(one_sided)
    _, lower, upper, bounds, _ = compiled.kernel_arguments(other)
    assert_array_equal(lower, [-2.0])
    assert_array_equal(upper, [3.0])
    assert_array_equal(bounds, [-2.0, 3.0])


def test_compiled_true_refuses_a_loop_with_a_delay():
    model = default_model(accel=True, actuation_delay=0.2)
    with pytest.raises(ValueError, match="delay"):
        BatchIntegrator(model, [1.0], [2.0], 512, compiled=True)
    assert BatchIntegrator(model, [1.0], [2.0], 512)._kernel is None


def test_the_compiled_argument_is_checked():
    with pytest.raises(ValueError, match="compiled must be"):
        BatchIntegrator(default_model(), [1.0], [2.0], 64, compiled="yes")


def test_without_numba_the_numpy_step_runs(monkeypatch):
    monkeypatch.setattr(compiled, "numba", None)
    assert not compiled.available()
    model = default_model(accel=True)
    assert BatchIntegrator(model, [1.0], [2.0], 64)._kernel is None
    with pytest.raises(ValueError, match="numba is not installed"):
        BatchIntegrator(model, [1.0], [2.0], 64, compiled=True)


def test_the_environment_turns_the_default_off(monkeypatch):
    model = default_model(accel=True)
    assert BatchIntegrator(model, [1.0], [2.0], 64)._kernel is not None
    monkeypatch.setenv("AVSAT_COMPILED", "0")
    assert not compiled.by_default()
    assert BatchIntegrator(model, [1.0], [2.0], 64)._kernel is None
    assert BatchIntegrator(model, [1.0], [2.0], 64, compiled=True)._kernel is not None


def _two_periods(kernel_model):
    run = BatchIntegrator(kernel_model, [1.0, 2.0], [30.0, 10.0], 128, compiled=True)
    for _ in range(256):
        run.advance()
    return run.x


def test_the_kernel_source_is_kept_in_the_cache_directory(monkeypatch, tmp_path):
    model = CarFollowingModel(1.0, 2.0, 1.0, accel_limits=(-3.0, 3.0))
    reference = _two_periods(model)
    monkeypatch.setattr(compiled, "_KERNELS", {})
    monkeypatch.setenv("AVSAT_CACHE_DIR", str(tmp_path))
    assert_array_equal(_two_periods(model), reference)
    sources = list((tmp_path / "kernels").glob("avsat_kernel_*.py"))
    assert len(sources) == 1
    assert "def advance(" in sources[0].read_text()
    # its use is marked beside it, not on the source (numba checks its time)
    assert sources[0].with_suffix(".used").exists()


def test_kernels_unused_for_long_are_pruned(tmp_path):
    """A kernel whose source and use mark are older than the age limit goes,
    with numba's files of it; a recently used one stays, however old its
    source."""
    day = 86400.0
    now = 1e9
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    for name, source_age, use_age in (("avsat_kernel_old", 40, 35),
                                      ("avsat_kernel_used", 40, 2),
                                      ("avsat_kernel_new", 1, None)):
        source = tmp_path / f"{name}.py"
        source.write_text("def advance(): pass\n")
        os.utime(source, (now - source_age * day,) * 2)
        if use_age is not None:
            marker = source.with_suffix(".used")
            marker.touch()
            os.utime(marker, (now - use_age * day,) * 2)
        (cache / f"{name}.advance-1.py311.nbi").write_text("index")
    removed = compiled.prune_kernels(tmp_path, 30, now=now)
    assert removed == ["avsat_kernel_old"]
    assert sorted(p.name for p in tmp_path.glob("*.py")) == [
        "avsat_kernel_new.py", "avsat_kernel_used.py"]
    assert not (tmp_path / "avsat_kernel_old.used").exists()
    assert sorted(p.name.split(".")[0] for p in cache.iterdir()) == [
        "avsat_kernel_new", "avsat_kernel_used"]
    assert compiled.prune_kernels(tmp_path, 30, now=now) == []


def test_a_long_kernel_takes_the_called_form(monkeypatch):
    """Past DEFAULT_MAX_LINES the equations go into one `stage` function that
    every evaluation calls: the same operations, the same numbers."""
    model = LOOPS["lag, jerk and feed-forward"]
    reference = _two_periods(model)
    plan = plan_for(model.view)
    assert "def stage(" not in compiled.kernel_source(plan)
    monkeypatch.setattr(compiled, "DEFAULT_MAX_LINES", 10)
    monkeypatch.setattr(compiled, "_SOURCES", weakref.WeakKeyDictionary())
    monkeypatch.setattr(compiled, "_KERNELS", {})
    source = compiled.kernel_source(plan)
    assert "def stage(" in source
    assert source.count("\n") < compiled.kernel_source(plan, called=False).count("\n")
    assert not compiled.worth_compiling(plan)
    assert_array_equal(_two_periods(model), reference)
    assert source in compiled._KERNELS   # the called form is what ran


def test_an_unwritable_cache_compiles_in_memory(monkeypatch, tmp_path):
    model = CarFollowingModel(1.0, 2.0, 1.0, velocity_limits=(-4.0, 4.0))
    reference = _two_periods(model)
    blocked = tmp_path / "a file"
    blocked.write_text("not a directory")
    monkeypatch.setattr(compiled, "_KERNELS", {})
    monkeypatch.setenv("AVSAT_CACHE_DIR", str(blocked))
    assert_array_equal(_two_periods(model), reference)


def test_compiled_period_sums_equal_numpy_sums(monkeypatch):
    rng = np.random.default_rng(3)
    samples = rng.normal(size=(64, 3, 50))
    results = []
    for setting in ("1", "0"):
        monkeypatch.setenv("AVSAT_COMPILED", setting)
        sums = PeriodSums(50, 64)
        assert sums._compiled == (setting == "1")
        for j in range(64):
            sums.add(j, *samples[j])
        results.append(sums.summary())
    for key in results[0]:
        # the same products added in the same order: equal bit for bit
        assert_array_equal(results[0][key], results[1][key])


def test_a_simulated_map_is_the_same_either_way(monkeypatch):
    model = default_model(accel=True, velocity=True)
    omega = 2 * np.pi * np.linspace(0.1, 0.5, 6)
    amplitude = np.linspace(2.0, 40.0, 6)
    fast = simulated_frequency_response(model, omega, amplitude)
    monkeypatch.setenv("AVSAT_COMPILED", "0")
    slow = simulated_frequency_response(model, omega, amplitude)
    assert_array_equal(fast.kind, slow.kind)
    assert_array_equal(fast.periods, slow.periods)
    assert_allclose(fast.complex, slow.complex, rtol=AGREEMENT, atol=0)


def test_recorded_trajectories_are_the_same_either_way(monkeypatch):
    from avsat.simulate import simulate_sinusoid

    model = LOOPS["lag, jerk and feed-forward"]
    timepts = np.linspace(0.0, 30.0, 301)
    fast = simulate_sinusoid(model, 1.2, [3.0, 25.0], timepts)
    monkeypatch.setenv("AVSAT_COMPILED", "0")
    slow = simulate_sinusoid(model, 1.2, [3.0, 25.0], timepts)
    assert_allclose(fast.states, slow.states, rtol=0, atol=AGREEMENT * 25.0)
    assert_allclose(fast.outputs, slow.outputs, rtol=0, atol=AGREEMENT * 25.0)


def test_a_summed_period_equals_sampling_each_step():
    model = LOOPS["composed loop"]
    omega, amplitude = _grid(4)
    names = ("p", *model.view.state_labels)
    results = []
    for setting in (True, False):
        run = BatchIntegrator(model, omega, amplitude, 128, compiled=setting)
        sums = PeriodSums(omega.size, 128, names)
        for _ in range(3):
            sums.reset(omega.size)
            run.advance_summed(sums, names)
        results.append((sums.summary(), run.x, run.step_index))
    (fast, x_fast, k_fast), (slow, x_slow, k_slow) = results
    assert k_fast == k_slow == 384
    assert_allclose(x_fast, x_slow, rtol=0, atol=AGREEMENT * 40.0)
    for key in fast:
        assert_allclose(fast[key], slow[key], rtol=0, atol=AGREEMENT * 40.0)


def test_a_platoon_string_takes_the_numpy_step_unless_asked():
    from avsat.scenarios import string_unstable_platoon

    platoon, _, _ = string_unstable_platoon(n_vehicles=10, num=2)
    plan = plan_for(platoon.string_loop.view)
    assert not compiled.worth_compiling(plan)
    assert compiled.worth_compiling(plan_for(LOOPS["seed, both limits"].view))
    run = BatchIntegrator(platoon.string_loop.loop, [1.0], [2.0], 64)
    assert run._kernel is None


def test_the_simulators_take_compiled(monkeypatch):
    """``compiled=`` of the public simulators: the same numbers either way,
    refused early where it does not apply."""
    from avsat.platoon import Platoon
    from avsat.simulate import frequency_sweep, simulate_sinusoid

    model = default_model(accel=True, velocity=True)
    w, r = [0.6, 1.2], [5.0, 20.0]
    runs = [simulated_frequency_response(model, w, r, compiled=choice, max_periods=60)
            for choice in (None, True, False)]
    for run in runs[1:]:
        assert_array_equal(run.complex, runs[0].complex)
        assert_array_equal(run.periods, runs[0].periods)
    sweeps = [frequency_sweep(model, w, 5.0, compiled=choice, max_periods=60)
              for choice in (True, False)]
    assert_array_equal(sweeps[0].complex, sweeps[1].complex)
    traces = [simulate_sinusoid(model, 1.0, 20.0, compiled=choice, periods=3)
              for choice in (True, False)]
    assert_allclose(traces[0].states, traces[1].states, rtol=0, atol=AGREEMENT * 20.0)
    platoon = Platoon([model, model])
    profiles = [platoon.amplitude_profile(w, 2.0, method="simulation", compiled=choice,
                                          steps_per_period=64, max_periods=20)
                for choice in (True, False)]
    assert_array_equal(profiles[0].amplitude, profiles[1].amplitude)
    assert platoon.simulate(1.0, 2.0, periods=1, compiled=True).states.shape[0] == 4
    for bad in (1, "yes"):
        with pytest.raises(ValueError, match="None, True or False"):
            simulated_frequency_response(model, w, r, compiled=bad)
    with pytest.raises(ValueError, match="backend='fast'"):
        simulated_frequency_response(model, w, r, compiled=True, backend="control")
    delayed = default_model(accel=True, actuation_delay=0.2)
    with pytest.raises(ValueError, match="delay"):
        simulated_frequency_response(delayed, w, r, compiled=True)
    with pytest.raises(ValueError, match="delay"):
        Platoon([delayed, model]).amplitude_profile(w, 2.0, method="simulation",
                                                    compiled=True)
    # False and None still run the numpy step on such a loop
    simulated_frequency_response(delayed, w, r, compiled=False, max_periods=8)
    monkeypatch.setattr(compiled, "numba", None)
    with pytest.raises(ValueError, match="numba is not installed"):
        simulated_frequency_response(model, w, r, compiled=True)
