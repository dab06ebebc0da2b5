"""Tests of avsat.multibalance: every fixed point of the gains, on any loop."""

import math

import control as ct
import numpy as np
import pytest

import avsat
from avsat import CarFollowingModel, frequency_response, oscillation_candidates
from avsat.balance import _general_candidates, candidate_grid
from avsat.didf import BIAS_AWARE, PLAIN
from avsat.multibalance import _kuhn_simplices, fixed_points
from avsat.phasors import _Fields, forced_zero_means
from avsat.scenarios import default_model, misjudged_model
from avsat.stability import determinant_verdicts

INF = math.inf


def jerk_loop():
    """The jerk-limited loop of the issue: not a chain (sat_j feeds itself)."""
    return CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
                             velocity_limits=(-6, 4), actuator_lag=0.5,
                             jerk_limits=(-3, 3))


def _balance_residual(view, cand):
    """max_i |B_i - |Y_i(N(B))|| / B_i, with Y from the view's matrices."""
    G = view.frequency_matrices([cand.omega])
    W = view.leader_vector(G.s)[0] * cand.amplitude
    gains = np.array([sat.describing_function(b) for sat, b in
                      zip(view.saturation_objects, cand.input_amplitudes, strict=True)])
    Y = np.linalg.solve(np.eye(view.m) - G.yu[0] * gains, G.yw[0] @ W)
    B = np.array(cand.input_amplitudes)
    return np.max(np.abs(np.abs(Y) - B) / B)


def test_kuhn_triangulation_fills_the_cube():
    for m, K in ((1, 4), (2, 3), (3, 2)):
        simplices = _kuhn_simplices(m, K)
        assert simplices.shape == (K**m * math.factorial(m), m + 1)
        # every simplex has volume 1/m! of a unit cell: together the cube
        axes = np.stack(np.meshgrid(*[np.arange(K + 1)] * m, indexing="ij"),
                        axis=-1).reshape(-1, m)
        corner = axes[simplices]
        edges = corner[:, 1:] - corner[:, :1]
        volume = np.abs(np.linalg.det(edges.astype(float))) / math.factorial(m)
        np.testing.assert_allclose(volume.sum(), K**m, rtol=1e-12, atol=0)


def test_jerk_loop_is_not_a_chain_and_uses_the_general_path():
    loop = jerk_loop()
    assert loop.view.chain() is None
    assert loop.view.saturation_names == ("velocity_saturation", "accel_saturation",
                                          "jerk_saturation")
    fields, _ = candidate_grid(loop, np.array([1.0]), np.array([5.0]))
    assert fields["analysis"] == "general"


def test_jerk_loop_candidates_satisfy_the_balance_and_the_index_sum():
    loop = jerk_loop()
    rng = np.random.default_rng(7)
    w = 2 * np.pi * rng.uniform(0.03, 0.5, 40)
    r = 10 ** rng.uniform(-0.5, 1.7, 40)
    found = fixed_points(loop.view, w, r)
    assert not found.incomplete.any() and not found.unbounded.any()
    valid = np.isfinite(found.gains[:, :, 0])
    np.testing.assert_array_equal(np.where(valid, found.index, 0).sum(axis=1), 1)
    assert np.nanmax(found.residual) < 1e-10
    for wi, ri in zip(w[:10], r[:10], strict=True):
        for cand in oscillation_candidates(loop, wi, ri):
            assert _balance_residual(loop.view, cand) < 1e-10
            assert isinstance(cand.stable, bool) and isinstance(cand.marginal, bool)
            assert len(cand.initial_state) == loop.view.n_states == 3
            np.testing.assert_allclose(
                cand.initial_state, np.imag(cand.state_phasors), rtol=0, atol=0)
            assert cand.saturation_names == loop.view.saturation_names
            assert len(cand.gains) == len(cand.regimes) == 3


def test_jerk_loop_response_is_defined_everywhere_on_a_grid():
    loop = jerk_loop()
    w = 2 * np.pi * np.linspace(0.05, 0.5, 10)
    resp = frequency_response(loop, w, [0.05, 5.0, 30.0])
    assert not resp.incomplete.any() and not resp.unbounded.any()
    assert np.isfinite(resp.complex).all()
    # small amplitudes are in the linear regime: F = T
    assert not resp.saturated[0].any() and resp.saturated[2].all()
    np.testing.assert_allclose(resp.complex[0], loop.linear_frequency_response(w),
                               rtol=1e-10, atol=0)


def _compare_paths(model, w, r):
    """Chain-path candidates against the general path on the same points."""
    fields, _ = candidate_grid(model, w, r)
    assert fields["analysis"] == "chain"
    view = model.view
    _, _, rows, gains, amps, _, extra = _general_candidates(view, w, r, PLAIN, {})
    general = _Fields(view, w[rows], r[rows], gains, amps, PLAIN)
    verdicts = determinant_verdicts(view, w[rows], general, PLAIN)
    compared = 0
    for i in range(w.size):
        chain = np.flatnonzero(fields["valid"][i])
        mine = np.flatnonzero(rows == i)
        assert chain.size == mine.size, (w[i], r[i])
        assert not extra["incomplete"][i]
        key = fields["input_amplitudes"][i][chain]
        order_chain = np.lexsort(key.T[::-1])
        order_general = np.lexsort(general.input_amplitudes[mine].T[::-1])
        np.testing.assert_allclose(general.input_amplitudes[mine][order_general],
                                   key[order_chain], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(general.response[mine][order_general],
                                   fields["response"][i][chain][order_chain],
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(verdicts["stable"][mine][order_general],
                                      fields["stable"][i][chain][order_chain])
        compared += chain.size
    return compared


@pytest.mark.parametrize("model", [
    misjudged_model(),
    misjudged_model(actuation_delay=0.1),
    misjudged_model().replace(velocity_limits=(-2.0, 2.0)),
    default_model(accel=True, velocity=True),
    default_model(velocity=True),
    CarFollowingModel(1, 2, 1, accel_limits=(-5, 5), velocity_limits=(-10, 10),
                      actuator_lag=0.3),
    CarFollowingModel(1, 0.4, 0.4, accel_limits=(-4, 1), velocity_limits=(-18, 2),
                      actuation_delay=0.3),
    CarFollowingModel(1, 2, 1, accel_limits=(-2, 2), feedforward_gain=0.5),
], ids=["jump", "jump_delay", "jump_speed", "seed_both", "seed_speed", "lag",
        "asymmetric_delay", "feedforward"])
def test_general_path_finds_the_chain_roots_and_verdicts(model):
    """Same roots to 1e-10, same verdict (det_R(I - K) vs the theta-locus)."""
    rng = np.random.default_rng(1)
    w = 2 * np.pi * rng.uniform(0.02, 0.5, 60)
    r = 10 ** rng.uniform(-0.5, 2.2, 60)
    w[:3] = 2 * np.pi * np.array([0.1, 0.1, 0.07])
    r[:3] = [1.8, 1.7, 3.364]
    assert _compare_paths(model, w, r) >= 60


def test_jump_resonance_has_indices_plus_minus_plus():
    found = fixed_points(misjudged_model().view, np.array([2 * np.pi * 0.1]),
                         np.array([1.8]))
    assert found.index[0].tolist() == [1, -1, 1]
    assert [c.stable for c in oscillation_candidates(
        misjudged_model(), 2 * np.pi * 0.1, 1.8)] == [True, False, True]


def test_general_loop_from_python_control_blocks_equals_the_model():
    kd, kv, gap, lag = 1.0, 2.0, 1.0, 0.3
    loop = avsat.SaturatedLoop([
        ct.ss([], [], [], [[kd, kv, -kd, -kv - kd * gap]],
              inputs=["p_lead", "v_lead", "p", "v"], outputs=["a_cmd"],
              name="controller"),
        avsat.SaturationBlock(avsat.Saturation(-2, 1.5), "a_cmd", "a_sat"),
        ct.tf([1], [lag, 1], inputs="a_sat", outputs="a", name="lag"),
        ct.tf([1], [1, 0], inputs="a", outputs="v_tilde", name="speed"),
        avsat.SaturationBlock(avsat.Saturation(-6, 3), "v_tilde", "v"),
        ct.tf([1], [1, 0], inputs="v", outputs="p", name="position"),
    ])
    model = CarFollowingModel(kd, kv, gap, accel_limits=(-2, 1.5),
                              velocity_limits=(-6, 3), actuator_lag=lag)
    w = 2 * np.pi * np.array([0.05, 0.2, 0.4])
    for method in ("idf", "didf", "linear"):
        a = frequency_response(loop, w, [3.0, 30.0], method=method)
        b = frequency_response(model, w, [3.0, 30.0], method=method)
        np.testing.assert_allclose(a.complex, b.complex, rtol=1e-10, atol=0)


def test_bias_aware_solves_loops_without_forced_zero_means():
    # was refused before the coupled DC balance (`avsat.dcbalance`)
    loop = jerk_loop()
    assert not forced_zero_means(loop.view)
    assert forced_zero_means(CarFollowingModel(1, 2, 1, accel_limits=(-4, 1),
                                               actuator_lag=0.3).view)
    cands = oscillation_candidates(loop, 1.0, 5.0, describing="bias_aware")
    assert cands and all(np.isfinite(c.input_biases).all() for c in cands)


def test_bias_aware_lag_loop_keeps_the_seed_offset():
    model = CarFollowingModel(1, 0.4, 0.4, accel_limits=(-4, 1), actuator_lag=0.3)
    for cand in oscillation_candidates(model, 2 * np.pi * 0.1, 20.0,
                                       describing="bias_aware"):
        assert cand.accel_bias != 0
        np.testing.assert_allclose(cand.position_offset, -cand.accel_bias / model.k1,
                                   rtol=1e-12, atol=0)
        # the lag's state (the realised acceleration) has zero mean
        assert abs(cand.state_offsets[model.view.state_labels.index("a")]) < 1e-12


def test_fixed_points_rule_and_zero_amplitude():
    loop = jerk_loop()
    found = fixed_points(loop.view, np.array([1.0, 1.0]), np.array([0.0, 2.0]),
                         rule=BIAS_AWARE)
    np.testing.assert_array_equal(found.gains[0, 0], [1.0, 1.0, 1.0])
    assert found.index[0, 0] == 1


def test_general_path_with_a_process_pool_is_the_serial_result():
    from concurrent.futures import ProcessPoolExecutor

    loop = jerk_loop()
    w = 2 * np.pi * np.linspace(0.05, 0.5, 7)
    serial = frequency_response(loop, w, [2.0, 20.0])
    with ProcessPoolExecutor(2) as pool:
        pooled = frequency_response(loop, w, [2.0, 20.0], executor=pool, chunk_size=5)
    np.testing.assert_array_equal(pooled.complex, serial.complex)
    assert pooled.candidates == serial.candidates
