"""Tests of avsat.loop: SaturatedLoop from blocks, its checks, python-control views."""

import math

import control as ct
import numpy as np
import pytest

import avsat
from avsat import (
    CarFollowingModel,
    DelayBlock,
    SaturatedLoop,
    Saturation,
    SaturationBlock,
)

INF = math.inf


def seed_blocks(kd=0.8, kv=1.0, gap=1.2, *, lag=0.0, kff=0.0, accel=(-3, 2),
                velocity=(-6, 4), jerk=None, delay=0.0):
    """The seed's loop composed by hand, as a python-control user writes it."""
    k1, k2, k3 = kd, kv, -kv - kd * gap
    blocks = [ct.ss([], [], [], [[k1, k2, kff, -k1, k3]],
                    inputs=["p_lead", "v_lead", "a_lead", "p", "v"],
                    outputs=["a_cmd"], name="controller")]
    command = "a_cmd"
    if delay:
        blocks.append(DelayBlock(delay, "a_cmd", "a_cmd_late", name="delay"))
        command = "a_cmd_late"
    accel_out = "a_sat" if lag else "a"
    blocks.append(SaturationBlock(Saturation(*accel), input=command, output=accel_out,
                                  name="sat_a"))
    if lag:
        blocks.append(ct.ss([], [], [], [[1 / lag, -1 / lag]], inputs=["a_sat", "a"],
                            outputs=["j_cmd"], name="lag_gain"))
        rate = "j_cmd"
        if jerk is not None:
            blocks.append(SaturationBlock(Saturation(*jerk), input="j_cmd", output="j",
                                          name="sat_j"))
            rate = "j"
        blocks.append(ct.tf([1], [1, 0], inputs=rate, outputs="a", name="lag_int"))
    blocks += [
        ct.tf([1], [1, 0], inputs="a", outputs="v_tilde", name="speed_int"),
        SaturationBlock(Saturation(*velocity), input="v_tilde", output="v",
                        name="sat_v"),
        ct.tf([1], [1, 0], inputs="v", outputs="p", name="position_int"),
    ]
    return blocks


CASES = {
    "lag": dict(lag=0.5, velocity=(-INF, INF)),
    "lag_speed": dict(lag=0.5),
    "feedforward_lag": dict(lag=0.5, kff=0.3),
    "lag_jerk": dict(lag=0.5, kff=0.3, jerk=(-3, 3)),
    "delay_lag": dict(lag=0.3, delay=0.2),
}


def model_for(case):
    options = CASES[case]
    return CarFollowingModel(
        0.8, 1.0, 1.2, accel_limits=(-3, 2),
        velocity_limits=options.get("velocity", (-6, 4)),
        actuator_lag=options.get("lag", 0.0),
        feedforward_gain=options.get("kff", 0.0),
        jerk_limits=options.get("jerk") or (-INF, INF),
        actuation_delay=options.get("delay", 0.0))


@pytest.mark.parametrize("case", sorted(CASES))
def test_composed_loop_equals_the_model(case):
    loop = SaturatedLoop(seed_blocks(**CASES[case]))
    model = model_for(case)
    w = np.linspace(0.05, 4.0, 23)
    np.testing.assert_allclose(loop.linear_frequency_response(w),
                               model.linear_frequency_response(w), rtol=1e-12,
                               atol=1e-14)
    # the same saturations (matched by role; ties in the evaluation order
    # follow the block order) see the same loop
    a, b = loop.view, model.view
    assert set(a.roles) == set(b.roles)
    ia = [a.roles[role] for role in sorted(a.roles)]
    ib = [b.roles[role] for role in sorted(b.roles)]
    assert [a.saturation_objects[i] for i in ia] == [b.saturation_objects[i]
                                                     for i in ib]
    Ga, Gb = a.frequency_matrices(w), b.frequency_matrices(w)
    np.testing.assert_allclose(Ga.yu[:, ia][:, :, ia], Gb.yu[:, ib][:, :, ib],
                               rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(Ga.yw[:, ia], Gb.yw[:, ib], rtol=1e-12, atol=1e-13)
    assert (a.chain() is None) == (b.chain() is None) == ("jerk" in case)


def test_linear_response_against_python_control():
    """The view's T(jw) against python-control's own frequency response."""
    model = model_for("feedforward_lag")
    w = np.linspace(0.1, 3.0, 12)
    T = model.transfer_function()
    np.testing.assert_allclose(model.linear_frequency_response(w), T(1j * w),
                               rtol=1e-11, atol=0)
    delayed = model_for("delay_lag")
    T = delayed.transfer_function(pade_order=10)
    np.testing.assert_allclose(delayed.linear_frequency_response(w), T(1j * w),
                               rtol=1e-9, atol=0)


def test_dc_gain_is_one():
    for case in sorted(CASES):
        assert model_for(case).linear_frequency_response(0.0) == pytest.approx(
            1.0, abs=1e-12)


@pytest.mark.parametrize("case", ["lag_jerk", "delay_lag"])
def test_evaluate_matches_nonlinear_system(case):
    """The view's batched right-hand side is the python-control system's."""
    loop = SaturatedLoop(seed_blocks(**CASES[case]))
    sys = loop.nonlinear_system(pade_order=2)
    view = loop.view
    rng = np.random.default_rng(3)
    n = view.n_states
    for _ in range(10):
        x = rng.normal(scale=4, size=sys.nstates)
        u = rng.normal(scale=4, size=len(sys.input_labels))
        dx = sys.dynamics(0.0, x, u)
        y = sys.output(0.0, x, u)
        leader = np.zeros(3)
        for j, label in enumerate(sys.input_labels):
            leader[avsat.loop.LEADER_SIGNALS.index(label)] = u[j]
        delayed = None
        if view.q:
            pade = next(s for s in sys.syslist if s.name == "delay")
            a_cmd = y[sys.output_labels.index("a_cmd")]
            delayed = [(pade.C @ x[n:] + pade.D[0, 0] * a_cmd).item()]
        out = view.evaluate(x[:n], leader, delayed, signals=sys.output_labels)
        np.testing.assert_allclose(out["dx"], dx[:n], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose([out[s] for s in sys.output_labels], y,
                                   rtol=1e-13, atol=1e-13)


def test_model_evaluate_with_lag_and_feedforward():
    model = model_for("lag_jerk")
    s = model.evaluate(1.0, 0.5, 0.2, 0.1, a=0.4, a_lead=2.0)
    a_cmd = 0.8 * (1.0 - 0.1) + 1.0 * 0.5 + (-1.0 - 0.8 * 1.2) * 0.2 + 0.3 * 2.0
    assert s["a_cmd"] == pytest.approx(a_cmd, rel=1e-14)
    assert s["a_sat"] == pytest.approx(min(a_cmd, 2.0), rel=1e-14)
    j_cmd = (s["a_sat"] - 0.4) / 0.5
    assert s["j_cmd"] == pytest.approx(j_cmd, rel=1e-14)
    assert s["d_a"] == pytest.approx(min(max(j_cmd, -3), 3), rel=1e-14)
    assert s["d_v_tilde"] == 0.4 and s["d_p"] == 0.2
    with pytest.raises(ValueError, match="the lag's state"):
        model.evaluate(1.0, 0.5, 0.2, 0.1)


def test_mode_system_is_the_flow_of_its_mode():
    """Affine flow of a mode equals the right-hand side where that mode holds."""
    view = model_for("lag_jerk").view
    rng = np.random.default_rng(5)
    for _ in range(40):
        x = rng.normal(scale=3, size=view.n_states)
        leader = rng.normal(scale=3, size=3)
        out = view.evaluate(x, leader)
        mode = []
        for sat, y in zip(view.saturation_objects, out["y"], strict=True):
            mode.append(-1 if y < sat.lower else (1 if y > sat.upper else 0))
        system = view.mode_system(mode)
        np.testing.assert_allclose(system["A"] @ x + system["Bw"] @ leader
                                   + system["b"], out["dx"], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(system["Cy"] @ x + system["Dyw"] @ leader
                                   + system["dy"], out["y"], rtol=1e-13, atol=1e-13)
        C, D, const = view.mode_rows(system, ["a_cmd", "j"])
        signals = view.evaluate(x, leader, signals=["a_cmd", "j"])
        np.testing.assert_allclose(C @ x + D @ leader + const,
                                   [signals["a_cmd"], signals["j"]],
                                   rtol=1e-13, atol=1e-13)


def test_chain_structure():
    from avsat.scenarios import default_model

    assert default_model(accel=True, velocity=True).view.chain() == (1, 0)
    assert default_model(accel=True).view.chain() == (0,)
    assert default_model().view.chain() is None        # no bounded saturation
    assert model_for("lag_speed").view.chain() == (1, 0)
    assert model_for("lag_jerk").view.chain() is None


def _tf(name, inputs, outputs, **kw):
    return ct.tf([1], [1, 0], inputs=inputs, outputs=outputs, name=name, **kw)


BAD = [
    ("missing p", [_tf("speed", "a", "v"), ct.ss([], [], [], [[1, -1]],
                                                 inputs=["p_lead", "v"],
                                                 outputs=["a"], name="ctl")],
     r"must produce .*'p'"),
    ("no producer", [_tf("pos", "v", "p"),
                     ct.ss([], [], [], [[1, -1]], inputs=["p_lead", "p"],
                           outputs=["a"], name="ctl")],
     r"signal 'v', an input of block 'pos', is produced by no block"),
    ("two producers", [_tf("pos", "v", "p"), _tf("pos2", "a", "p"),
                       _tf("speed", "a", "v"),
                       ct.ss([], [], [], [[1, -1]], inputs=["p_lead", "p"],
                             outputs=["a"], name="ctl")],
     r"signal 'p' is produced by two blocks, 'pos' and 'pos2'"),
    ("algebraic loop", [_tf("pos", "v", "p"),
                        ct.ss([], [], [], [[1, -1, 1]], inputs=["p_lead", "p", "a_s"],
                              outputs=["a"], name="ctl"),
                        SaturationBlock(Saturation(-1, 1), "a", "a_s", name="sat"),
                        _tf("speed", "a_s", "v")],
     r"algebraic loop through block .* and signal"),
    ("not LTI", [_tf("pos", "v", "p"), _tf("speed", "a", "v"),
                 ct.nlsys(lambda t, x, u, p: -x, lambda t, x, u, p: x,
                          inputs=["p_lead"], outputs=["a"], states=1, name="odd")],
     r"block 'odd' \(NonlinearIOSystem\) is neither a python-control LTI"),
    ("discrete", [_tf("pos", "v", "p"), ct.tf([1], [1, -0.5], dt=0.1, inputs="a",
                                              outputs="v", name="speed"),
                  ct.ss([], [], [], [[1, -1]], inputs=["p_lead", "p"], outputs=["a"],
                        name="ctl")],
     r"block 'speed' is discrete-time"),
    ("leader produced", [_tf("pos", "v", "p"), _tf("speed", "a", "v"),
                         ct.ss([], [], [], [[1]], inputs=["p"], outputs=["p_lead"],
                               name="echo")],
     r"block 'echo' produces 'p_lead', an exogenous input"),
    ("not a block", [_tf("pos", "v", "p"), "sat"],
     r"block '#1' \(str\) is neither"),
    ("duplicate name", [_tf("pos", "v", "p"), _tf("pos", "a", "v")],
     r"two blocks are named 'pos'"),
    ("undriven", [_tf("pos", "v", "p"), _tf("speed", "a", "v"),
                  ct.ss([], [], [], [[-1, -1]], inputs=["p", "v"], outputs=["a"],
                        name="ctl")],
     r"no block takes a leader signal"),
]


@pytest.mark.parametrize("label, blocks, message", BAD, ids=[b[0] for b in BAD])
def test_bad_blocks_are_refused(label, blocks, message):
    with pytest.raises(ValueError, match=message):
        SaturatedLoop(blocks)


@pytest.mark.parametrize("make, message", [
    (lambda: SaturationBlock((-1, 1), "a", "b"), "saturation must be an avsat"),
    (lambda: SaturationBlock(Saturation(-1, 1), "", "b"), "input must be a non-empty"),
    (lambda: SaturationBlock(Saturation(-1, 1), "a", 3), "output must be a non-empty"),
    (lambda: DelayBlock(-0.1, "a", "b"), "seconds must be finite and >= 0"),
    (lambda: DelayBlock(math.nan, "a", "b"), "seconds must be finite and >= 0"),
    (lambda: DelayBlock("x", "a", "b"), "seconds must be a real number"),
    (lambda: SaturatedLoop(5), "blocks must be a sequence"),
    (lambda: SaturatedLoop(seed_blocks(), name=3), "name must be a string"),
])
def test_bad_block_arguments(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_neutral_delay_loop_is_refused():
    blocks = [_tf("pos", "v", "p"), _tf("speed", "a", "v"),
              ct.ss([], [], [], [[1, -1, 0.5]], inputs=["p_lead", "p", "a_late"],
                    outputs=["a"], name="ctl"),
              DelayBlock(0.2, "a", "a_late")]
    loop = SaturatedLoop(blocks)
    with pytest.raises(ValueError, match="neutral delay loop"):
        loop.view  # noqa: B018


def test_zero_delay_and_unbounded_saturation_are_identities():
    plain = SaturatedLoop(seed_blocks(velocity=(-INF, INF), accel=(-INF, INF)))
    assert plain.view.m == 0
    zero = SaturatedLoop(seed_blocks(delay=0.0))
    w = np.linspace(0.1, 2, 5)
    blocks = seed_blocks()
    blocks.insert(1, DelayBlock(0.0, "a_cmd", "a_cmd_0", name="nothing"))
    blocks[2] = SaturationBlock(Saturation(-3, 2), "a_cmd_0", "a", name="sat_a")
    same = SaturatedLoop(blocks)
    assert same.view.q == 0
    np.testing.assert_allclose(same.linear_frequency_response(w),
                               zero.linear_frequency_response(w), rtol=1e-14, atol=0)


def test_python_control_systems_of_a_composed_loop():
    loop = SaturatedLoop(seed_blocks(**CASES["lag_jerk"]), name="truck")
    sys = loop.nonlinear_system()
    assert isinstance(sys, ct.InterconnectedSystem)
    assert sys.input_labels == ["p_lead", "v_lead", "a_lead"]
    assert sys.output_labels[:3] == ["p", "v", "a"]
    assert sys.name == "truck"
    lin = loop.linear_system()
    w = np.array([0.2, 0.9])
    T = loop.transfer_function()
    np.testing.assert_allclose(T(1j * w), loop.linear_frequency_response(w),
                               rtol=1e-11, atol=0)
    assert lin.nstates == 3
    with pytest.raises(ValueError, match="name must be a string"):
        loop.nonlinear_system(name=3)


def test_pade_block_is_well_scaled():
    """control.linearize at its default step gives linear_system (balanced Padé)."""
    model = CarFollowingModel(1, 2, 1, accel_limits=(-1, 1), velocity_limits=(-3, 3),
                              actuation_delay=0.3)
    for order in (4, 6):
        sys = model.nonlinear_system(pade_order=order)
        lin = model.linear_system(pade_order=order)
        x0 = np.zeros(sys.nstates)
        linearized = ct.linearize(sys, x0, [0.0, 0.0])
        w = np.array([0.3, 1.0, 2.5])
        for a, b in ((linearized, lin),):
            np.testing.assert_allclose(a(1j * w)[0], b(1j * w)[0], rtol=1e-6,
                                       atol=1e-9)
        pade = next(s for s in sys.syslist if s.name == "delay")
        assert np.abs(pade.C).max() < 1e3


def test_loops_pickle_for_process_pools():
    import pickle

    composed = SaturatedLoop(seed_blocks(**CASES["lag_jerk"]))
    for loop in (composed, model_for("lag_jerk")):
        loop.view  # noqa: B018  (caches are dropped, then rebuilt)
        copy = pickle.loads(pickle.dumps(loop))
        w = np.array([0.3, 1.7])
        np.testing.assert_allclose(copy.linear_frequency_response(w),
                                   loop.linear_frequency_response(w), rtol=0, atol=0)
        assert copy.view.state_labels == loop.view.state_labels
