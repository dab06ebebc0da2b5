"""Tests of avsat.steady_state: per-period harmonics and the steady-state verdict."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from avsat.steady_state import (
    DIVERGED,
    NOT_SETTLED,
    PERIODIC,
    RUNNING,
    SUBHARMONIC,
    PeriodSums,
    SteadyStateMonitor,
    response_from_sums,
)

N = 64


def _window(signal):
    """Summary of one period of samples of signal(phase) (p, v_tilde, a_cmd)."""
    sums = PeriodSums(1, N)
    for j in range(N):
        phase = 2 * np.pi * j / N
        p, v, a = signal(phase)
        sums.add(j, np.array([p]), np.array([v]), np.array([a]))
    return sums.summary()


def test_harmonics_of_sampled_sinusoids_are_exact():
    summary = _window(lambda x: (2.0 + 3 * np.sin(x + 0.4) + 0.5 * np.sin(3 * x),
                                 -1.0 + 4 * np.cos(x), 7 * np.sin(x - 1.0)))
    assert_allclose(summary["p_harmonic"], 3 * np.exp(0.4j), rtol=1e-13, atol=0)
    assert_allclose(summary["p_mean"], 2.0, rtol=1e-13, atol=0)
    assert_allclose(summary["v_harmonic"], 4j, rtol=1e-13, atol=0)
    assert_allclose(summary["v_mean"], -1.0, rtol=1e-13, atol=0)
    assert_allclose(summary["a_harmonic"], 7 * np.exp(-1j), rtol=1e-13, atol=0)
    response, thd = response_from_sums(summary, 1.5)
    assert_allclose(response, 2 * np.exp(0.4j), rtol=1e-13, atol=0)
    assert_allclose(thd, 0.5 / 3, rtol=1e-10, atol=0)


@pytest.mark.parametrize(("size", "n_samples"), [(1, 64), (3, 8), (10000, 16),
                                               (50000, 4)])
def test_sums_equal_running_sums_bit_for_bit(size, n_samples):
    # The sums of the buffered samples are the running sums (from 0, in
    # sample order) exactly, whatever the batch size: 10000 cases fill the
    # buffer (2**17 floats) after 4 samples, 50000 cases after each one.
    rng = np.random.default_rng(size)
    samples = rng.standard_normal((n_samples, 3, size)) * 10.0 ** rng.integers(
        -6, 6, (n_samples, 3, size))
    sums = PeriodSums(size, n_samples)
    angle = 2 * np.pi * np.arange(n_samples) / n_samples
    running = {key: np.zeros(size) for key in ("ps", "pc", "p", "pp", "vs", "vc", "v",
                                               "as", "ac", "a")}
    for j, (p, v, a) in enumerate(samples):
        sums.add(j, p, v, a)
        s, c = np.sin(angle)[j], np.cos(angle)[j]
        for key, term in (("ps", p * s), ("pc", p * c), ("p", p), ("pp", p * p),
                          ("vs", v * s), ("vc", v * c), ("v", v),
                          ("as", a * s), ("ac", a * c), ("a", a)):
            running[key] += term
    summary = sums.summary()
    n = n_samples
    expected = {
        "p_harmonic": 2 * (running["ps"] + 1j * running["pc"]) / n,
        "p_mean": running["p"] / n, "p_power": running["pp"] / n,
        "v_harmonic": 2 * (running["vs"] + 1j * running["vc"]) / n,
        "v_mean": running["v"] / n,
        "a_harmonic": 2 * (running["as"] + 1j * running["ac"]) / n,
        "a_mean": running["a"] / n}
    assert summary.keys() == expected.keys()
    for key, value in expected.items():
        assert np.array_equal(summary[key], value), key


def test_incomplete_period_is_an_error():
    sums = PeriodSums(1, 4)
    sums.add(0, np.zeros(1), np.zeros(1), np.zeros(1))
    with pytest.raises(RuntimeError, match="incomplete"):
        sums.summary()


def _summary(p1, p0=0.0, v1=1.0 + 0j, v0=0.0):
    return {"p_harmonic": np.array([complex(p1)]), "p_mean": np.array([p0]),
            "v_harmonic": np.array([complex(v1)]), "v_mean": np.array([v0]),
            "a_harmonic": np.array([0j]), "a_mean": np.array([0.0]),
            "p_power": np.array([abs(p1) ** 2 / 2 + p0**2])}


def _run(sequence, *, rtol=1e-5, periods=200):
    """Feed a sequence of summaries; returns (status, order, periods seen)."""
    monitor = SteadyStateMonitor(np.array([1.0]), np.array([1.0]), rtol=rtol)
    for k in range(periods):
        if monitor.update(sequence(k))[0]:
            break
    else:
        monitor.give_up()
    return int(monitor.status[0]), int(monitor.order[0]), monitor.periods


@pytest.mark.parametrize("name, sequence, status, order", [
    ("geometric decay", lambda k: _summary(1 + 0.5j + 0.3 * 0.6**k), PERIODIC, 1),
    ("exact from the start", lambda k: _summary(0.8 - 0.1j), PERIODIC, 1),
    ("period two", lambda k: _summary(1 + 0.2 * (-1) ** k + 0.1 * 0.5**k),
     SUBHARMONIC, 2),
    ("period three", lambda k: _summary(1 + 0.3 * np.exp(2j * np.pi * k / 3)),
     SUBHARMONIC, 3),
    ("quasi-periodic", lambda k: _summary(1 + 0.3 * np.exp(1j * np.sqrt(2) * k)),
     NOT_SETTLED, 0),
    ("slow drift of the mean of v_tilde (windup)",
     lambda k: _summary(1.0, v0=1e-3 * k), NOT_SETTLED, 0),
    ("slow drift of the mean of p", lambda k: _summary(1.0, p0=1e-4 * k),
     NOT_SETTLED, 0),
    ("growth", lambda k: _summary(1.3**k), DIVERGED, 0),
    ("NaN", lambda k: _summary(np.nan if k > 1 else 1.0 + 0.1 * k), DIVERGED, 0),
])
def test_monitor_classifies(name, sequence, status, order):
    got_status, got_order, _ = _run(sequence)
    assert (got_status, got_order) == (status, order), name


def test_slow_contraction_is_not_accepted_early():
    """A change below rtol per period is not enough when contraction is slow."""
    rho = 0.995
    status, _, periods = _run(lambda k: _summary(1 + 1e-4 * rho**k), rtol=1e-5,
                              periods=2000)
    assert status == PERIODIC
    # The distance to the limit, 1e-4 rho^k, is below rtol when it stops,
    # although the change per period, 1e-4 rho^k (1 - rho) <= 5e-7, was below
    # rtol from the start.
    assert 1e-4 * rho**periods <= 1e-5 * (1 + 1e-9)
    assert periods > 400


def test_monitor_select_and_running_state():
    monitor = SteadyStateMonitor(np.ones(3), np.ones(3), rtol=1e-5)
    both = {key: np.concatenate([value, value, value])
            for key, value in _summary(1.0).items()}
    monitor.update(both)
    assert np.all(monitor.status == RUNNING)
    monitor.select(np.array([0, 2]))
    assert monitor.status.shape == (2,)
    for _ in range(5):
        decided = monitor.update({key: value[:2] for key, value in both.items()})
    assert decided.all() and np.all(monitor.status == PERIODIC)


def test_admitted_cases_are_classified_as_if_alone():
    sequences = [lambda k: _summary(1 + 0.5j + 0.3 * 0.6**k),
                 lambda k: _summary(1 + 0.2 * (-1) ** k + 0.1 * 0.5**k),
                 lambda k: _summary(1.0, v0=1e-3 * k)]
    alone = [_run(sequence, periods=60) for sequence in sequences]
    monitor = SteadyStateMonitor(np.ones(1), np.ones(1), rtol=1e-5)
    started, decided_at = [0], {}
    for period in range(80):
        if period in (7, 9):       # the second and the third case come in
            monitor.admit(SteadyStateMonitor(np.ones(1), np.ones(1), rtol=1e-5))
            started.append(period)
        summaries = [sequences[i](period - start)
                     for i, start in enumerate(started)]
        monitor.update({key: np.concatenate([s[key] for s in summaries])
                        for key in summaries[0]})
        monitor.give_up(monitor.age >= 60)
        for i in np.flatnonzero(monitor.status != RUNNING):
            decided_at.setdefault(int(i), int(monitor.age[i]))
    assert monitor.periods == 80
    assert [int(age) for age in monitor.age] == [80, 73, 71]
    for i, (status, order, periods) in enumerate(alone):
        assert int(monitor.status[i]) == status and int(monitor.order[i]) == order
        assert decided_at[i] == periods
    assert sorted({status for status, _, _ in alone}) == [PERIODIC, SUBHARMONIC,
                                                          NOT_SETTLED]


def test_admit_needs_the_same_signals():
    monitor = SteadyStateMonitor(np.ones(1), np.ones(1), rtol=1e-5)
    with pytest.raises(ValueError, match="new monitor of the signals"):
        monitor.admit(SteadyStateMonitor(np.ones(1), np.ones(1), rtol=1e-5,
                                         monitored=[("x0", np.ones(1))]))
    running = SteadyStateMonitor(np.ones(1), np.ones(1), rtol=1e-5)
    running.update(_summary(1.0))
    with pytest.raises(ValueError, match="new monitor"):
        monitor.admit(running)


def test_recent_windows_hold_the_subharmonic_cycle():
    """Once a cycle of three periods is recognised, its three first harmonics
    are the last three windows, oldest first."""
    cycle = 1 + 0.3 * np.exp(2j * np.pi * np.arange(3) / 3)
    monitor = SteadyStateMonitor(np.array([1.0]), np.array([1.0]), rtol=1e-5)
    for k in range(200):
        if monitor.update(_summary(cycle[k % 3]))[0]:
            break
    assert monitor.status[0] == SUBHARMONIC and monitor.order[0] == 3
    last = (monitor.periods - 1) % 3
    recent = monitor.recent("p_harmonic", 3)
    assert recent.shape == (1, 3)
    assert_allclose(recent[0], np.roll(cycle, 2 - last), rtol=0, atol=0)
    # More windows than kept (max_order of them): NaN before the first kept.
    kept = monitor.max_order
    padded = monitor.recent("p_harmonic", kept + 2)
    assert np.isnan(padded[0, :2]).all() and np.isfinite(padded[0, 2:]).all()
    assert_allclose(padded[0, -3:], recent[0], rtol=0, atol=0)
    # Means are real; a signal the monitor does not test is refused.
    assert monitor.recent("p_mean", 2).dtype == float
    with pytest.raises(KeyError, match="keeps"):
        monitor.recent("p_power", 2)


# -- named signals (any loop) ----------------------------------------------------

def test_named_signals_give_named_harmonics_bit_for_bit():
    """PeriodSums of any signal list: the default's arithmetic per signal."""
    rng = np.random.default_rng(7)
    samples = rng.standard_normal((N, 3, 5))
    default, named = PeriodSums(5, N), PeriodSums(5, N, signals=("p", "x1", "r0"))
    for j, (p, v, a) in enumerate(samples):
        default.add(j, p, v, a)
        named.add(j, p, v, a)
    old, new = default.summary(), named.summary()
    assert new.keys() == {"p_harmonic", "p_mean", "p_power", "x1_harmonic", "x1_mean",
                          "r0_harmonic", "r0_mean"}
    for before, after in (("p", "p"), ("v", "x1"), ("a", "r0")):
        assert np.array_equal(old[before + "_harmonic"], new[after + "_harmonic"])
        assert np.array_equal(old[before + "_mean"], new[after + "_mean"])
    assert np.array_equal(old["p_power"], new["p_power"])


@pytest.mark.parametrize("signals, values, message", [
    (("p", "x0"), 3, "add\\(\\) takes 2 signals"),
    ((), 0, "at least one signal"),
])
def test_period_sums_refuse(signals, values, message):
    with pytest.raises(ValueError, match=message):
        sums = PeriodSums(1, 4, signals=signals)
        sums.add(0, *([np.zeros(1)] * values))


def test_monitored_signals_replace_the_seed_speed_state():
    """The default monitor watches ('v', omega); any named signals work alike,
    and a drifting mean of any of them (windup) keeps the case running."""
    def summary(k, drift):
        out = _summary(1.0)
        out.update(x2_harmonic=np.array([0.5 + 0j]),
                   x2_mean=np.array([drift * k]))
        return out

    for drift, status in ((0.0, PERIODIC), (1e-3, NOT_SETTLED)):
        monitor = SteadyStateMonitor(np.array([2.0]), np.array([1.0]), rtol=1e-5,
                                     monitored=[("v", 2.0), ("x2", 0.3)])
        for k in range(60):
            if monitor.update(summary(k, drift))[0]:
                break
        else:
            monitor.give_up()
        assert monitor.status[0] == status
    # The seed's default and its explicit form decide alike, with equal changes.
    seed = SteadyStateMonitor(np.array([2.0]), np.array([1.0]), rtol=1e-5)
    explicit = SteadyStateMonitor(np.array([2.0]), np.array([1.0]), rtol=1e-5,
                                  monitored=[("v", np.array([2.0]))])
    for k in range(8):
        window = _summary(1 + 0.3 * 0.5**k, v1=0.2 + 0.1 * 0.6**k)
        assert seed.update(window)[0] == explicit.update(window)[0]
        assert seed.change[0] == explicit.change[0]
