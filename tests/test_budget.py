"""Work that never ends is refused before it starts (avsat.budget, issue 13)."""

import math

import numpy as np
import pytest

import avsat
from avsat import CarFollowingModel, budget
from avsat.cli import main
from avsat.scenarios import default_model


def _seed(**kwargs):
    return default_model(accel=True, **kwargs)


#: (call, words the message must hold): each would run for hours or days.
NEVER_ENDING = [
    (lambda: avsat.simulate_sinusoid(_seed(), 1e-6, 10.0, periods=1),
     ["simulate_sinusoid: omega=1e-06 rad/s", "1 periods (periods)"]),
    (lambda: avsat.simulate_sinusoid(_seed(), 1.0, 10.0, np.linspace(0, 1e8, 11)),
     ["(timepts)"]),
    (lambda: avsat.simulated_frequency_response(
        CarFollowingModel(1e6, 1, 1, accel_limits=(-3, 2)), [0.3], 1.0),
     ["omega=0.3 rad/s", "fastest mode, 1e+06 1/s", "400 periods (max_periods)"]),
    (lambda: avsat.simulated_frequency_response(
        CarFollowingModel(1e6, 1, 1, accel_limits=(-3, 2)), [0.3], 1.0,
        backend="control"),
     ["fastest mode, 1e+06 1/s"]),
    (lambda: avsat.simulated_frequency_response(_seed(actuation_delay=1e-7), [0.3],
                                                1.0),
     ["the delay of 1e-07 s"]),
    (lambda: avsat.simulated_frequency_response(_seed(actuation_delay=1e-7), [0.3],
                                                1.0, backend="control"),
     ["the delay of 1e-07 s"]),
    (lambda: avsat.simulated_frequency_response(_seed(), [0.3], 1.0, max_step=1e-7),
     ["max_step=1e-07 s"]),
    (lambda: avsat.simulated_frequency_response(_seed(), [0.3], 1.0,
                                                max_periods=10**9),
     ["1e+09 periods (max_periods)"]),
    (lambda: avsat.frequency_sweep(_seed(), np.linspace(0.1, 1, 10**7), 1.0),
     ["frequency_sweep: the grid of omega and amplitude", "10000000 case(s)"]),
    (lambda: avsat.frequency_sweep(_seed(actuation_delay=1e-7), [0.3, 0.6], 1.0),
     ["the delay of 1e-07 s"]),
]


@pytest.mark.parametrize("call, words", NEVER_ENDING)
def test_never_ending_simulations_are_refused(call, words):
    with pytest.raises(ValueError, match="integration steps") as error:
        call()
    message = str(error.value)
    for word in words:
        assert word in message
    assert "pass max_steps= to raise it" in message
    assert "budget 1e+10" in message


@pytest.mark.parametrize("call, method", [
    (lambda: avsat.frequency_response(_seed(), np.linspace(0.1, 1, 10**4),
                                      np.linspace(1, 2, 10**3)), "idf"),
    (lambda: avsat.frequency_response(_seed(), np.linspace(0.1, 1, 10**4),
                                      np.linspace(1, 2, 10**3), method="didf"),
     "didf"),
    (lambda: avsat.frequency_response(_seed(), np.linspace(0.1, 1, 10**5),
                                      np.linspace(1, 2, 10**3), method="linear"),
     "linear"),
    (lambda: avsat.periodic_orbit_response(_seed(), np.linspace(0.1, 1, 10**3),
                                           np.linspace(1, 2, 10**2)), "orbit"),
])
def test_huge_grids_are_refused(call, method):
    with pytest.raises(ValueError, match="pass max_points= to raise it") as error:
        call()
    message = str(error.value)
    assert f"method={method!r}" in message and "B of memory" in message


def test_max_steps_raises_the_budget():
    model = _seed()
    with pytest.raises(ValueError, match=r"budget 1e\+03"):
        avsat.simulate_sinusoid(model, 1.0, 1.0, periods=1, max_steps=1e3)
    out = avsat.simulate_sinusoid(model, 1.0, 1.0, periods=1, max_steps=1e6)
    assert out.outputs.shape[0] == len(model.system_outputs)
    with pytest.raises(ValueError, match=r"budget 1e\+03"):
        avsat.simulated_frequency_response(model, [1.0], 1.0, max_steps=1e3)
    with pytest.raises(ValueError, match=r"budget 1e\+03"):
        avsat.frequency_sweep(model, [1.0, 2.0], 1.0, max_steps=1e3)
    resp = avsat.simulated_frequency_response(model, [1.0], 1.0, max_steps=math.inf)
    assert resp.converged.all()


def test_max_points_raises_the_budget():
    model = _seed()
    w = np.linspace(0.5, 1.0, 4)
    with pytest.raises(ValueError, match="max_points="):
        avsat.frequency_response(model, w, [1.0, 2.0], max_points=7)
    resp = avsat.frequency_response(model, w, [1.0, 2.0], max_points=8)
    assert resp.shape == (2, 4)
    # a linear point weighs 1/32 of an IDF point
    avsat.frequency_response(model, w, [1.0, 2.0], method="linear", max_points=0.25)
    with pytest.raises(ValueError, match="max_points="):
        avsat.periodic_orbit_response(model, w[:1], 1.0, max_points=31)


@pytest.mark.parametrize("value, message", [
    (0, "must be > 0"), (-1, "must be > 0"), (np.nan, "must be > 0"),
    ("1e9", "must be a number"), (True, "must be a number"),
    ([1e9], "must be a number"),
])
def test_bad_budgets_are_refused(value, message):
    model = _seed()
    with pytest.raises(ValueError, match=f"max_steps {message}"):
        avsat.simulate_sinusoid(model, 1.0, 1.0, periods=1, max_steps=value)
    with pytest.raises(ValueError, match=f"max_steps {message}"):
        avsat.simulated_frequency_response(model, [1.0], 1.0, max_steps=value)
    with pytest.raises(ValueError, match=f"max_points {message}"):
        avsat.frequency_response(model, [1.0], 1.0, max_points=value)


def test_a_small_batch_counts_as_the_batch_floor():
    model = default_model()
    one = budget.simulation_work(model, np.array([1.0]), 10, backend="fast")
    many = budget.simulation_work(model, np.full(1000, 1.0), 10, backend="fast")
    assert one.estimate == 256 * 10 * budget.BATCH_FLOOR
    assert many.estimate == 256 * 10 * 1000
    sweep = budget.simulation_work(model, np.array([1.0, 2.0]), 10, backend="fast",
                                   groups=np.array([0, 1]))
    assert sweep.estimate == 2 * one.estimate


def test_every_project_workload_is_within_the_budgets():
    # The largest ones: bench_scale's 200 x 200 map and reproduce's maps.
    model = default_model(accel=True, velocity=True)
    omega = 2 * np.pi * np.linspace(0.1, 0.5, 200)
    work = budget.simulation_work(model, np.repeat(omega, 200), 400, backend="fast")
    assert work.estimate < budget.MAX_STEPS / 2
    assert budget.grid_work(81 * 81, "idf")[0] < budget.MAX_GRID_POINTS / 10
    assert budget.grid_work(41 * 41, "orbit")[0] < budget.MAX_GRID_POINTS / 3


@pytest.mark.parametrize("argv, words", [
    (["response", "control", "--delay", "1e-7", "--methods", "simulation"],
     "the delay of 1e-07 s"),
    (["response", "control", "--kd", "1e5", "--methods", "simulation"],
     "fastest mode, 1e+05 1/s"),
    (["response", "control", "--delay", "1e-7", "--methods", "linear", "--sweep",
      "down"], "frequency_sweep: the delay of 1e-07 s"),
])
def test_cli_refuses_never_ending_work_in_one_line(argv, words, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--quiet"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0] and "integration steps" in err[0]


def test_a_long_delay_at_a_high_frequency_is_refused_by_its_memory():
    # the history buffer holds delay / step slots per case: 6.5 GB here
    model = _seed(actuation_delay=1000.0)
    with pytest.raises(ValueError, match=r"the delay of 1e\+03 s at omega=1e\+05"):
        avsat.simulate_sinusoid(model, 1e5, 1.0, periods=1)
