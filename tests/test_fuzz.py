"""Fuzz: every input gets a documented result or an error that names it.

Property tests (hypothesis, derandomized: the same examples every run) over
the `Saturation` API, the DF rules of `avsat.didf` and the ``avsat``
command. Each input must either

* raise `ValueError` or `TypeError` whose message names the parameter (for
  the CLI: exit with status 2 and one line on stderr, never a traceback), or
* return a documented result (finite where finite is documented, within the
  documented range), with no RuntimeWarning,

each example within a deadline (but for the simulations, whose work a
budget bounds). The default run has a few hundred examples; the ``slow``
marker runs more.
"""

import contextlib
import io
import math
import warnings
from datetime import timedelta

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from avsat import Saturation
from avsat.cli import main
from avsat.didf import BIAS_AWARE, PLAIN, describing_rule
from avsat.didf import zero_mean_bias as tabulated_zero_mean_bias

# -- values --------------------------------------------------------------------

special_floats = st.sampled_from([0.0, -0.0, 1e-300, 5e-324, 1e-12, 1.0, 1e12,
                                  1e17, 1e150, 1e300, 1.7e308, math.inf, -math.inf,
                                  math.nan, -1.0, -1e17])
any_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True), special_floats)
junk = st.sampled_from([None, "abc", "", "1.5", b"2", [], [1.0, "x"], 1j,
                        complex(1, 1), {"a": 1}, object(), True])
any_value = st.one_of(any_float, st.integers(-10**20, 10**20), junk,
                      st.lists(any_float, min_size=0, max_size=4))

bounds = st.one_of(st.floats(1e-100, 1e100), st.sampled_from([1e-3, 0.5, 1.0, 5.0,
                                                              1e6, math.inf]))


@st.composite
def saturations(draw):
    return Saturation(-draw(bounds), draw(bounds))


def _quiet():
    """RuntimeWarnings (and any other warning) fail the example."""
    manager = warnings.catch_warnings()
    manager.__enter__()
    warnings.simplefilter("error")
    return manager


def _names(error, *names):
    text = str(error)
    assert any(name in text for name in names), f"{text!r} names none of {names}"


SETTINGS = dict(deadline=timedelta(seconds=2), derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])


# -- Saturation ------------------------------------------------------------------

def _check_constructor(lower, upper):
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            sat = Saturation(lower, upper)
    except (ValueError, TypeError) as error:
        _names(error, "lower", "upper")
    else:
        assert sat.lower < 0 < sat.upper


@settings(max_examples=150, **SETTINGS)
@given(lower=any_value, upper=any_value)
def test_saturation_constructor(lower, upper):
    _check_constructor(lower, upper)


def _in_range(value, low, high, slack=1e-12):
    value = np.asarray(value, dtype=float)
    assert np.all(np.isfinite(value) | np.isinf(value)), value
    assert np.all((value >= low - slack) & (value <= high + slack)), (value, low, high)


def _check_methods(sat, A, bias, theta):
    calls = {
        "describing_function": lambda: sat.describing_function(A),
        "describing_function_derivative": lambda: sat.describing_function_derivative(A),
        "incremental_describing_function":
            lambda: sat.incremental_describing_function(A, theta),
        "regime": lambda: sat.regime(A),
        "dual_input_describing_function":
            lambda: sat.dual_input_describing_function(bias, A),
        "zero_mean_bias": lambda: sat.zero_mean_bias(A),
        "bias_aware_describing_function": lambda: sat.bias_aware_describing_function(A),
        "__call__": lambda: sat(bias),
    }
    for name, call in calls.items():
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                result = call()
            except (ValueError, TypeError) as error:
                _names(error, "A", "bias", "theta", "x ")
                continue
        finite = [abs(v) for v in (sat.lower, sat.upper) if math.isfinite(v)]
        scale = max([1.0, *finite])
        if name == "describing_function":
            _in_range(result, 0.0, 1.0)
        elif name == "describing_function_derivative":
            assert np.all(np.isfinite(result)) and np.all(np.asarray(result) <= 0)
        elif name == "incremental_describing_function":
            assert np.all(np.isfinite(result))
        elif name == "regime":
            assert set(np.atleast_1d(result).tolist()) <= {"linear", "lower", "upper",
                                                           "both"}
        elif name == "dual_input_describing_function":
            dc, gain = result
            _in_range(gain, 0.0, 1.0)
            _in_range(dc, sat.lower, sat.upper, slack=1e-12 * scale)
            assert not np.any(np.isnan(dc))
        elif name == "zero_mean_bias":
            assert not np.any(np.isnan(result))
        elif name == "bias_aware_describing_function":
            gain, b = result
            _in_range(gain, 0.0, 1.0)
            assert not np.any(np.isnan(b))
        elif name == "__call__":
            assert np.all((np.asarray(result) >= sat.lower)
                          & (np.asarray(result) <= sat.upper)
                          | np.isnan(np.asarray(result, dtype=float)))


amplitudes = st.one_of(any_float, junk, st.lists(st.floats(0, 1e12), max_size=3))


@settings(max_examples=150, **SETTINGS)
@given(sat=saturations(), A=amplitudes, bias=st.one_of(any_float, junk),
       theta=st.one_of(any_float, junk))
def test_saturation_methods(sat, A, bias, theta):
    _check_methods(sat, A, bias, theta)


@pytest.mark.slow
@settings(max_examples=1500, **SETTINGS)
@given(sat=saturations(), A=amplitudes, bias=st.one_of(any_float, junk),
       theta=st.one_of(any_float, junk))
def test_saturation_methods_many(sat, A, bias, theta):
    _check_methods(sat, A, bias, theta)


# -- the DF rules of the harmonic balance ----------------------------------------

def _check_rules(sat, A):
    # The rules are fed valid amplitudes by the balance (documented as not
    # validated): finite, >= 0. Their results must be finite and in range.
    A = np.asarray(A, dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for rule in (PLAIN, BIAS_AWARE):
            gain, bias = rule.gain_and_bias(sat, A)
            _in_range(gain, 0.0, 1.0)
            assert np.all(np.isfinite(bias))
            assert np.all(np.isfinite(rule.gain_derivative(sat, A)))
            n_inf, bound = rule.bounds(sat)
            assert 0 <= n_inf <= 1 and bound >= 0
        b = tabulated_zero_mean_bias(sat, A)
        assert np.all(np.isfinite(b))


@settings(max_examples=100, **SETTINGS)
@given(sat=saturations(), A=st.lists(st.one_of(st.floats(0, 1e12),
                                              st.sampled_from([0.0, 1e-9, 1e9])),
                                    min_size=1, max_size=5))
def test_df_rules(sat, A):
    _check_rules(sat, A)


@settings(max_examples=50, **SETTINGS)
@given(value=any_value)
def test_describing_rule_names_its_parameter(value):
    try:
        rule = describing_rule(value)
    except (ValueError, TypeError) as error:
        _names(error, "describing")
    else:
        assert rule.name in ("df", "bias_aware")


# -- the command line ------------------------------------------------------------

numbers = st.sampled_from(["0", "1", "2", "0.5", "-5", "-1e3", "1e308", "-1e308", "inf",
                           "-inf", "nan", "abc", "", "1e-9", "3", "0.02", "0.3",
                           "100000000", "20"])
bad_paths = st.sampled_from(["/proc/x/y.png", "nodir/y.png", "y.xyz", "/proc",
                             "/dev/null/x.png", "."])
loop_flags = st.sampled_from(["--kd", "--kv", "--time-gap", "--delay", "--actuator-lag",
                              "--feedforward", "--equilibrium-speed"])
pair_flags = st.sampled_from(["--accel-limits", "--velocity-limits", "--speed-limits",
                              "--jerk-limits"])
fast_methods = st.lists(st.sampled_from(["linear", "idf", "didf", "df_approx",
                                         "nonsense"]), min_size=1, max_size=3)


# Values that a flag takes, and the bad ones above: each flag draws a bad
# value one time in eight, so that most command lines run (and compute) and
# the rest exercise the refusals.
GOOD = {
    "--kd": ["0.5", "1", "2"], "--kv": ["0.4", "1", "2"],
    "--time-gap": ["0", "0.4", "1.2"], "--delay": ["0", "0.1"],
    "--actuator-lag": ["0", "0.3"], "--feedforward": ["0", "0.5"],
    "--accel-limits": [["-3", "2"], ["-inf", "1"], ["-1", "inf"], ["-1e3", "1e3"]],
    "--velocity-limits": [["-10", "10"], ["-inf", "inf"], ["-18", "2"]],
    "--jerk-limits": [["-2", "2"]],
    "--amplitude": ["1", "5", "20"], "--fmin": ["0.02", "0.05"],
    "--fmax": ["0.3", "0.5"], "--max-ratio": ["2", "4"], "--amplitudes": ["3"],
    "--max-periods": ["20"], "--jobs": ["1"], "--vehicles": ["2", "3"],
}


@st.composite
def value_for(draw, flag):
    good = GOOD[flag]
    pair = isinstance(good[0], list)
    if draw(st.integers(0, 7)) == 0:
        return [draw(numbers), draw(numbers)] if pair else [draw(numbers)]
    value = draw(st.sampled_from(good))
    return list(value) if pair else [value]


@st.composite
def options(draw, flags):
    argv = []
    for flag in flags:
        if draw(st.booleans()):
            argv += [flag, *draw(value_for(flag))]
    return argv


@st.composite
def loop_arguments(draw):
    argv = draw(options(["--kd", "--kv", "--time-gap", "--delay", "--actuator-lag",
                         "--feedforward", "--accel-limits", "--velocity-limits"]))
    if draw(st.integers(0, 3)) == 0:
        argv += ["--actuator-lag", "0.3", "--jerk-limits", *draw(value_for(
            "--jerk-limits"))]
    if "--velocity-limits" not in argv and draw(st.integers(0, 4)) == 0:
        argv += ["--speed-limits", draw(numbers), "20", "--equilibrium-speed",
                 draw(st.sampled_from(["10", "18", "25"]))]
    return argv


methods = st.lists(st.sampled_from(["linear", "idf", "didf", "df_approx", "linear",
                                    "idf", "nonsense"]), min_size=1, max_size=3)


@st.composite
def command_lines(draw):
    command = draw(st.sampled_from(["df", "response", "platoon", "reproduce"]))
    argv = [command]
    if command == "df":
        argv += draw(st.sampled_from([[], ["control"], ["misjudged"], ["state"],
                                      ["both"], ["bogus"]]))
        argv += draw(loop_arguments())
        argv += draw(options(["--max-ratio", "--fmin", "--fmax", "--amplitudes"]))
        # a few rows keep each example fast; the budgets get their own draws
        argv += ["--frequencies", draw(st.sampled_from(["2", "3", "3", "0", "1e8"]))]
    elif command == "response":
        argv += draw(st.sampled_from([[], ["control"], ["state"], ["both"],
                                      ["misjudged"], ["control"], ["bogus"]]))
        argv += draw(loop_arguments())
        argv += ["--methods", *draw(methods)]
        argv += draw(options(["--amplitude", "--fmin", "--fmax", "--max-periods",
                              "--jobs"]))
        argv += ["--frequencies", draw(st.sampled_from(["2", "3", "3", "1", "5000"]))]
        if draw(st.integers(0, 3)) == 0:
            argv += ["--plot", draw(bad_paths)]
        argv.append("--quiet")
    elif command == "platoon":
        argv += draw(st.sampled_from([["truck"], ["unstable"], ["truck"],
                                      ["unstable"], [], ["bogus"]]))
        argv += draw(loop_arguments())
        argv += ["--methods", *draw(methods)]
        argv += draw(options(["--max-periods", "--vehicles"]))
        argv += ["--frequencies", draw(st.sampled_from(["2", "2", "0", "1e8"])),
                 "--quiet"]
    else:
        # Only the refusals: a valid reproduce is the reproduction test's job.
        argv += ["--out", draw(st.sampled_from(["/proc/x", "/dev/null",
                                                "/proc/self/status"]))]
        if draw(st.booleans()):
            argv += ["--jobs", draw(numbers)]
        argv += ["--only", "df_curves", "--quiet"]
    return argv


def _run_cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with warnings.catch_warnings(), contextlib.redirect_stderr(err):
        warnings.simplefilter("error", RuntimeWarning)
        try:
            status = main(argv, out=out)
        except SystemExit as exc:
            status = exc.code
    return status, out.getvalue(), err.getvalue()


def _check_cli(argv):
    status, out, err = _run_cli(argv)
    assert "Traceback" not in err
    assert status in (0, 2), (argv, status, err)
    if status == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1, (argv, err)
        assert lines[0].startswith("avsat") and ": error: " in lines[0], lines[0]
    else:
        assert out.startswith("# avsat"), (argv, out[:200])


CLI_SETTINGS = dict(deadline=timedelta(seconds=60), derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.data_too_large])


@settings(max_examples=80, **CLI_SETTINGS)
@given(argv=command_lines())
def test_cli_exits_0_or_2_with_one_line(argv):
    _check_cli(argv)


@pytest.mark.slow
@settings(max_examples=400, **CLI_SETTINGS)
@given(argv=command_lines())
def test_cli_exits_0_or_2_with_one_line_many(argv):
    _check_cli(argv)


@settings(max_examples=40, **CLI_SETTINGS)
@given(tokens=st.lists(st.one_of(numbers, bad_paths, loop_flags, pair_flags,
                                 st.sampled_from(["df", "response", "platoon", "--",
                                                  "-", "--model", "x.py:y", "--help",
                                                  "--version", "--methods"])),
                       max_size=6))
def test_cli_on_arbitrary_tokens(tokens):
    # Any token soup: parse errors are one line with status 2 (--help and
    # --version exit 0 and print to stdout).
    argv = [*tokens, "--frequencies", "2", "--quiet"] if tokens[:1] == ["response"] \
        else tokens
    if any(t in ("--help", "--version") for t in argv):
        return
    status, _, err = _run_cli(argv)
    assert "Traceback" not in err
    assert status in (0, 2), (argv, status, err)
    if status == 2:
        assert len(err.strip().splitlines()) == 1, err


# -- work budgets ----------------------------------------------------------------

log_uniform = st.floats(-9, 9).map(lambda e: 10.0 ** e)
small_budget = 2e6      # weighed steps: a run of ~8000 steps at most


# No deadline: the budget bounds each run's work, and the first example of a
# loop structure may include compiling its kernel (avsat.compiled).
@settings(max_examples=60, **{**SETTINGS, "deadline": None})
@given(kd=log_uniform, delay=st.one_of(st.just(0.0), st.floats(-9, 0).map(
    lambda e: 10.0 ** e)), omega=log_uniform, periods=st.floats(0.01, 1e6))
def test_simulation_is_refused_or_ends(kd, delay, omega, periods):
    # Whatever the loop's speed, its delay and the leader's frequency, a run
    # is refused by its estimate (naming what drives it) or ends quickly.
    from avsat import CarFollowingModel, simulate_sinusoid

    model = CarFollowingModel(kd, 1.0, 1.0, accel_limits=(-3.0, 2.0),
                              actuation_delay=delay)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            out = simulate_sinusoid(model, omega, 1.0, periods=periods,
                                    max_steps=small_budget)
        except ValueError as error:
            _names(error, "max_steps=")
            _names(error, "omega=", "delay of", "the grid", "max_step=")
        else:
            assert out.outputs.shape[0] == len(model.system_outputs)
