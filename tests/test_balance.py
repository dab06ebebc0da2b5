"""Tests of avsat.balance: every candidate of the harmonic balance."""

import math

import numpy as np
import pytest

from avsat import (
    CarFollowingModel,
    OscillationCandidate,
    delay_margin,
    oscillation_candidates,
)
from avsat.balance import _root_range, loop_coefficients, loop_gains, solve_balance
from avsat.scenarios import default_model, misjudged_model

INF = math.inf

#: The three-candidate (jump-resonance) case: the seed's misjudged truck
#: (tau = 0.4 s, kd = 1, kv = 0.4, |a| <= 1 m/s^2, v~ in [-10, 10] m/s).
JUMP_OMEGA = 2 * np.pi * 0.1
JUMP_AMPLITUDE = 1.8


def _models():
    """All four saturation cases, with and without delay (below the margin)."""
    accel, velocity = (-1.0, 1.5), (-10.0, 2.0)
    out = []
    for delay in (0.0, 0.2):
        for a_lim in ((-INF, INF), accel):
            for v_lim in ((-INF, INF), velocity):
                out.append(CarFollowingModel(1.0, 0.4, 0.4, accel_limits=a_lim,
                                             velocity_limits=v_lim,
                                             actuation_delay=delay))
    return out


def balance_residual(model, cand):
    """Relative residual of A (1 - Nd k1/w^2 + j Nd k3/w) = R (k1 + j w k2)."""
    w, r = cand.omega, cand.amplitude
    delay = np.exp(-1j * w * model.actuation_delay)
    gain = cand.accel_gain * cand.velocity_gain * delay
    lhs = cand.accel_phasor * (1 - gain * model.k1 / w**2 + 1j * gain * model.k3 / w)
    rhs = r * (model.k1 + 1j * w * model.k2)
    return abs(lhs - rhs) / abs(rhs)


@pytest.mark.parametrize("omega, amplitude, message", [
    (0.0, 1.0, "omega must be > 0"),
    (-1.0, 1.0, "omega must be > 0"),
    (math.nan, 1.0, "omega must be finite"),
    (math.inf, 1.0, "omega must be finite"),
    (1.0, math.nan, "amplitude R must be finite"),
    (1.0, math.inf, "amplitude R must be finite"),
    (1.0, -0.1, "amplitude R must be >= 0"),
    ([1.0, 2.0], 1.0, "scalar omega and amplitude"),
    (1.0, [[1.0]], "amplitude must be a scalar or 1-D"),
])
def test_invalid_input(omega, amplitude, message):
    with pytest.raises(ValueError, match=message):
        oscillation_candidates(default_model(accel=True), omega, amplitude)


@pytest.mark.parametrize("kwargs, message", [
    (dict(n_scan=3), "n_scan must be an integer >= 8"),
    (dict(n_scan=20.5), "n_scan must be an integer >= 8"),
    (dict(marginal_tolerance=-1.0), "marginal_tolerance must be finite and >= 0"),
    (dict(marginal_tolerance=math.nan), "marginal_tolerance must be finite"),
])
def test_invalid_options(kwargs, message):
    with pytest.raises(ValueError, match=message):
        oscillation_candidates(default_model(accel=True), 1.0, 1.0, **kwargs)


def test_unknown_keyword_is_type_error():
    with pytest.raises(TypeError):
        oscillation_candidates(default_model(), 1.0, 1.0, tolerance=1)


@pytest.mark.parametrize("model", _models(), ids=repr)
def test_every_candidate_satisfies_the_complex_balance(model):
    rng = np.random.default_rng(3)
    for _ in range(25):
        w = 2 * np.pi * rng.uniform(0.01, 0.5)
        r = 10 ** rng.uniform(-1, 2.5)
        cands = oscillation_candidates(model, w, r)
        assert cands
        for cand in cands:
            assert balance_residual(model, cand) < 1e-9
            # F = -Nd A / (w^2 R), |F| = B_a N / (w^2 R)
            n = cand.accel_gain * cand.velocity_gain
            np.testing.assert_allclose(cand.magnitude,
                                       cand.accel_amplitude * n / (w**2 * r),
                                       rtol=1e-12, atol=0)
            np.testing.assert_allclose(
                cand.response,
                -n * np.exp(-1j * w * model.actuation_delay) * cand.accel_phasor
                / (w**2 * r), rtol=1e-12, atol=0)


@pytest.mark.parametrize("delay", [0.0, 0.3])
def test_no_limits_gives_the_linear_response(delay):
    model = default_model(actuation_delay=delay)
    for w in 2 * np.pi * np.array([0.01, 0.07, 0.2, 0.5, 2.0]):
        (cand,) = oscillation_candidates(model, w, 7.5)
        np.testing.assert_allclose(cand.response, model.linear_frequency_response(w),
                                   rtol=1e-10, atol=0)
        assert (cand.accel_regime, cand.velocity_regime) == ("linear", "linear")
        assert cand.stable and not cand.marginal


def test_zero_amplitude_gives_the_zero_oscillation():
    model = default_model(accel=True, velocity=True)
    w = 2 * np.pi * 0.2
    (cand,) = oscillation_candidates(model, w, 0.0)
    assert cand.accel_amplitude == 0 and cand.velocity_amplitude == 0
    assert cand.position_phasor == 0 and cand.initial_state == (0.0, 0.0)
    # F itself is the small-signal limit, the response of the linear loop
    np.testing.assert_allclose(cand.response, model.linear_frequency_response(w),
                               rtol=1e-12, atol=0)


def test_fields_are_consistent():
    model = misjudged_model(actuation_delay=0.1)
    w = 2 * np.pi * 0.05
    for cand in oscillation_candidates(model, w, 30.0):
        assert isinstance(cand, OscillationCandidate)
        n_a, b_v, n_v = loop_gains(model, w, cand.accel_amplitude)
        np.testing.assert_allclose([cand.accel_gain, cand.velocity_amplitude,
                                    cand.velocity_gain], [n_a, b_v, n_v],
                                   rtol=1e-14, atol=0)
        assert cand.accel_regime == model.accel_saturation.regime(cand.accel_amplitude)
        assert cand.velocity_regime == model.velocity_saturation.regime(b_v)
        # v~ lags the saturated acceleration by the delay and the integrator
        expected = cand.accel_phase - w * model.actuation_delay - np.pi / 2
        assert abs(np.angle(np.exp(1j * (cand.velocity_phase - expected)))) < 1e-12
        np.testing.assert_allclose(
            cand.velocity_phasor,
            n_a * cand.accel_phasor * np.exp(-1j * w * model.actuation_delay)
            / (1j * w),
            rtol=1e-12, atol=0)
        np.testing.assert_allclose(cand.position_phasor, cand.response * 30.0,
                                   rtol=1e-15, atol=0)
        assert -np.pi < cand.accel_phase <= np.pi


def _dense_root_count(model, w, r, points=400_000, top=50.0):
    """Independent count: sign changes of g on a very fine linear grid."""
    c, q = loop_coefficients(model, w)
    b = np.linspace(1e-6, top, points)
    n_a, _, n_v = loop_gains(model, w, b)
    g = b * np.abs(1 - n_a * n_v * c) - r * abs(q)
    return int(np.sum(g[:-1] * g[1:] < 0))


def test_three_candidate_case_is_found_completely():
    model = misjudged_model()
    cands = oscillation_candidates(model, JUMP_OMEGA, JUMP_AMPLITUDE)
    b = [c.accel_amplitude for c in cands]
    assert len(cands) == 3 == _dense_root_count(model, JUMP_OMEGA, JUMP_AMPLITUDE)
    np.testing.assert_allclose(b, [0.9313, 2.0865, 4.1251], rtol=0, atol=5e-4)
    assert [c.accel_regime for c in cands] == ["linear", "both", "both"]
    assert np.all(np.diff(b) > 0)
    for cand in cands:
        assert balance_residual(model, cand) < 1e-9


def _fold_amplitude(model, w, r_lo, r_hi):
    """Bisect the R at which the two upper candidates merge (count 3 -> 1)."""
    for _ in range(60):
        r = 0.5 * (r_lo + r_hi)
        if len(oscillation_candidates(model, w, r)) == 3:
            r_lo = r
        else:
            r_hi = r
    return r_lo


def test_nearly_tangent_pair_is_not_missed():
    model = misjudged_model()
    r_fold = _fold_amplitude(model, JUMP_OMEGA, JUMP_AMPLITUDE, 2.5)
    r = r_fold * (1 - 1e-9)
    roots, _, _ = solve_balance(model, np.array([JUMP_OMEGA]), np.array([r]))
    roots = roots[0][np.isfinite(roots[0])]
    assert roots.size == 3
    # the merging pair is far closer than the scan step (ratio ~ 1.05)
    assert np.min(roots[1:] / roots[:-1]) - 1 < 1e-3
    cands = oscillation_candidates(model, JUMP_OMEGA, r)
    for cand in cands:
        assert balance_residual(model, cand) < 1e-9
    # near the fold the locus of the merging pair touches -1
    assert min(c.locus_distance for c in cands[1:]) < 1e-2


def test_pair_at_the_top_of_the_proven_range_is_found():
    # Found by a randomised comparison with a dense scan: the upper bound is
    # nearly tight here and both roots of a pair sit in the last scan step.
    model = CarFollowingModel(0.863, 0.104, 0.527, velocity_limits=(-4.55, 3.53))
    w, r = 0.0509, 4.62
    c, q = loop_coefficients(model, w)
    _, upper, _ = _root_range(model, np.array([w]), np.array([r * abs(q)]),
                              np.array([c]))
    cands = oscillation_candidates(model, w, r)
    assert len(cands) == 3 == _dense_root_count(model, w, r, top=100.0)
    assert cands[1].accel_amplitude > 0.9 * upper[0]
    assert [c.stable for c in cands] == [True, False, True]


def _random_model(rng):
    def limits():
        lower, upper = -10 ** rng.uniform(-1, 1.3), 10 ** rng.uniform(-1, 1.3)
        kind = rng.integers(4)  # none, two-sided, upper only, lower only
        return ((-INF, INF), (lower, upper), (-INF, upper), (lower, INF))[kind]
    model = CarFollowingModel(10 ** rng.uniform(-1, 0.5), 10 ** rng.uniform(-1, 0.5),
                              rng.uniform(0, 2), accel_limits=limits(),
                              velocity_limits=limits())
    if rng.random() < 0.4:
        model = model.replace(actuation_delay=rng.uniform(0, 0.95)
                              * delay_margin(model))
    return model


def test_roots_match_a_dense_scan_on_random_models():
    """No root missed: compare with 200 000 log-spaced samples of g."""
    rng = np.random.default_rng(2024)
    for _ in range(12):
        model = _random_model(rng)
        w = 2 * np.pi * 10 ** rng.uniform(-2.3, 0, 8)
        r = 10 ** rng.uniform(-1, 3, 8)
        roots, _, tangent = solve_balance(model, w, r)
        c, q = loop_coefficients(model, w)
        lower, upper, _ = _root_range(model, w, r * np.abs(q), c)
        for i in range(w.size):
            b = np.geomspace(lower[i] * 0.999, upper[i] * 1.001, 200_000)
            n_a, _, n_v = loop_gains(model, w[i], b)
            g = b * np.abs(1 - n_a * n_v * c[i]) - r[i] * abs(q[i])
            dense = int(np.sum(g[:-1] * g[1:] < 0))
            found = int(np.isfinite(roots[i]).sum())
            assert found == dense or (found > dense and tangent[i].any())


def test_root_count_is_odd_and_roots_lie_in_the_proven_range():
    rng = np.random.default_rng(11)
    for model in _models():
        w = 2 * np.pi * rng.uniform(0.01, 0.5, 40)
        r = 10 ** rng.uniform(-1, 2.5, 40)
        roots, unbounded, tangent = solve_balance(model, w, r)
        assert not unbounded.any()
        c, q = loop_coefficients(model, w)
        lower, upper, _ = _root_range(model, w, r * np.abs(q), c)
        count = np.isfinite(roots).sum(axis=1)
        simple = ~tangent.any(axis=1)
        assert np.all(count[simple] % 2 == 1)
        finite = np.isfinite(roots)
        lo = np.broadcast_to(lower[:, None], roots.shape)[finite]
        hi = np.broadcast_to(upper[:, None], roots.shape)[finite]
        assert np.all((roots[finite] >= lo * (1 - 1e-12))
                      & (roots[finite] <= hi * (1 + 1e-12)))


def test_root_range_without_a_bound_is_flagged():
    # 1 - N c = 0 with N at its large-amplitude limit: no bound on B_a
    model = default_model()  # N = 1 always
    _, upper, delta = _root_range(model, np.array([1.0]), np.array([2.0]),
                                  np.array([1.0 + 0j]))
    assert delta[0] == 0 and upper[0] == INF
    roots, unbounded, _ = solve_balance(model, np.array([1.0]), np.array([0.0]))
    assert roots[0, 0] == 0 and not unbounded[0]


def test_candidates_are_sorted_by_amplitude_and_magnitude():
    model = misjudged_model()
    cands = oscillation_candidates(model, JUMP_OMEGA, JUMP_AMPLITUDE)
    assert np.all(np.diff([c.magnitude for c in cands]) > 0)
    with pytest.raises(AttributeError):
        cands[0].stable = False  # frozen


def test_indexed_arguments_give_the_solvers_the_same_values():
    """One index argument instead of many: the same roots, bit for bit."""
    from scipy.optimize import elementwise

    from avsat.chainbalance import indexed_arguments

    def residual(x, target, scale):
        return scale * x**3 - target

    target = np.array([1.0, 8.0, 27.0, 2.0])
    scale = np.array([1.0, 1.0, 1.0, 0.5])
    callback, args = indexed_arguments(residual, (target, scale))
    assert np.array_equal(callback(np.ones(4), *args), residual(np.ones(4), target,
                                                                scale))
    rows = np.array([1, 3])                    # as after scipy compresses them
    assert np.array_equal(callback(np.ones(2), rows),
                          residual(np.ones(2), target[rows], scale[rows]))
    bracket = (np.zeros(4), np.full(4, 4.0))
    direct = elementwise.find_root(residual, bracket, args=(target, scale))
    indexed = elementwise.find_root(callback, bracket, args=args)
    assert np.array_equal(indexed.x, direct.x)
    np.testing.assert_allclose(indexed.x, [1.0, 2.0, 3.0, 4.0**(1 / 3)], rtol=1e-12)


def test_scalar_calls_equal_the_grid_records_exactly():
    """A point's scalar candidates are its grid records, field by field."""
    from avsat.balance import candidate_lists

    model = misjudged_model()
    omega = 2 * np.pi * np.array([0.1, 0.1, 0.3])
    amplitude = np.array([1.8, 0.0, 20.0])
    grid, _ = candidate_lists(model, omega, amplitude)
    for w, r, records in zip(omega, amplitude, grid, strict=True):
        scalar = oscillation_candidates(model, w, r)
        assert len(scalar) == len(records)
        for one, other in zip(scalar, records, strict=True):
            assert one == other
            assert one.locus_distance == other.locus_distance
            assert one.input_amplitudes == other.input_amplitudes
            assert one.state_phasors == other.state_phasors
