"""Tests of avsat.response: frequency_response, methods, string stability, plot."""

from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import control as ct
import numpy as np
import pytest

from avsat import (
    NonlinearFrequencyResponse,
    OscillationCandidate,
    frequency_response,
    oscillation_candidates,
    string_stability,
)
from avsat.balance import loop_coefficients
from avsat.response import METHODS, StringStability
from avsat.scenarios import (
    ACCEL_BOUND,
    VELOCITY_BOUND,
    default_model,
    frequency_grid_hz,
    misjudged_amplitude,
    misjudged_model,
)

OMEGA = 2 * np.pi * frequency_grid_hz(0.01, 0.5, 50)


@pytest.mark.parametrize("kwargs, message", [
    (dict(method="simulation"), "method must be one of 'linear', 'idf', 'df_approx'"),
    (dict(omega=[0.0, 1.0]), "omega must be > 0"),
    (dict(omega=[[1.0]]), "omega must be a scalar or 1-D"),
    (dict(omega=[np.nan]), "omega must be finite"),
    (dict(amplitude=-1.0), "amplitude R must be >= 0"),
    (dict(amplitude=[1.0, np.inf]), "amplitude R must be finite"),
])
def test_invalid_input(kwargs, message):
    args = dict(omega=OMEGA, amplitude=1.0) | kwargs
    with pytest.raises(ValueError, match=message):
        frequency_response(default_model(accel=True), args.pop("omega"),
                           args.pop("amplitude"), **args)


def test_df_approx_rejects_two_saturations_and_unknown_keywords():
    with pytest.raises(ValueError, match="undefined with both saturations"):
        frequency_response(default_model(accel=True, velocity=True), OMEGA, 1.0,
                           method="df_approx")
    with pytest.raises(TypeError):
        frequency_response(default_model(), OMEGA, 1.0, methods="idf")


@pytest.mark.parametrize("method", METHODS)
def test_shapes_and_fields(method):
    model = default_model(accel=True)
    amplitudes = [0.5, 10.0, 40.0]
    resp = frequency_response(model, OMEGA, amplitudes, method=method)
    assert isinstance(resp, NonlinearFrequencyResponse)
    assert resp.shape == (3, OMEGA.size) and resp.method == method
    for name in ("magnitude", "phase", "multivalued", "accel_amplitude",
                 "velocity_amplitude", "saturated"):
        assert np.shape(getattr(resp, name)) == (3, OMEGA.size)
    np.testing.assert_allclose(resp.magnitude, np.abs(resp.complex), rtol=0, atol=0)
    # phase unwrapped along omega
    assert np.all(np.abs(np.diff(resp.phase, axis=1)) < np.pi)
    squeezed = frequency_response(model, OMEGA, 10.0, method=method)
    assert squeezed.shape == (OMEGA.size,)
    np.testing.assert_array_equal(squeezed.complex, resp.complex[1])
    if method in ("idf", "didf"):
        assert len(resp.candidates) == 3 and len(resp.candidates[0]) == OMEGA.size
        cand = resp.candidates[2][7][0]
        assert isinstance(cand, OscillationCandidate)
        assert cand.omega == OMEGA[7] and cand.amplitude == 40.0
        assert len(squeezed.candidates) == OMEGA.size
    else:
        assert resp.candidates is None


def test_linear_method_is_the_exact_delayed_response():
    model = default_model(accel=True, actuation_delay=0.3)
    resp = frequency_response(model, OMEGA, [1.0, 100.0], method="linear")
    for row in resp.complex:
        np.testing.assert_allclose(row, model.linear_frequency_response(OMEGA),
                                   rtol=1e-15, atol=0)


@pytest.mark.parametrize("accel, bound", [(True, ACCEL_BOUND), (False, VELOCITY_BOUND)])
def test_linear_regime_all_methods_agree(accel, bound):
    model = default_model(accel=accel, velocity=not accel)
    amplitude = 0.1 * bound
    responses = [frequency_response(model, OMEGA, amplitude, method=m) for m in METHODS]
    assert not responses[1].saturated.any()
    for resp in responses[1:]:
        np.testing.assert_allclose(resp.complex, responses[0].complex,
                                   rtol=1e-9, atol=0)


#: Largest excess of |F_IDF| over |T| (frequency_response Notes): 8.6 %
#: measured over R/bound in [1, 30] on a 0.00025 Hz grid; 1.8 % on OMEGA.
EXCESS_BOUND = 0.09
EXCESS_BOUND_ON_OMEGA = 0.0181
#: Widest band (measured 0.0143 Hz acceleration, 0.0295 Hz speed).
EXCESS_BAND_HZ = 0.03
FINE_OMEGA = 2 * np.pi * np.linspace(0.01, 0.5, 491)


@pytest.mark.parametrize("accel, velocity",
                         [(True, False), (False, True), (True, True)])
@pytest.mark.parametrize("ratio", [1.4, 2.0, 2.7, 4.0, 7.6])
@pytest.mark.parametrize("omega", [OMEGA, FINE_OMEGA], ids=["seed_grid", "fine"])
def test_saturated_regime_lowers_magnitude_and_phase(accel, velocity, ratio, omega):
    """Seed Section 6.1/6.3: saturation lowers |F| and makes the phase more negative.

    Except |F|, just past the onset: F / T = (c - 1) / (c - 1/N), so
    |F| > |T| exactly where N > 1 / (2 Re c - 1) (frequency_response Notes).
    """
    model = default_model(accel=accel, velocity=velocity)
    amplitude = ratio * (ACCEL_BOUND if accel else VELOCITY_BOUND)
    idf = frequency_response(model, omega, amplitude)
    lin = frequency_response(model, omega, amplitude, method="linear")
    sat = idf.saturated
    assert sat.sum() > 10
    lag = np.angle(idf.complex / lin.complex)
    assert np.all(lag[sat] < 0)
    assert np.all(idf.phase[sat] < lin.phase[sat])
    # the closed form of the excess band, point by point
    c, _ = loop_coefficients(model, omega)
    gain = (model.accel_saturation.describing_function(idf.accel_amplitude)
            * model.velocity_saturation.describing_function(idf.velocity_amplitude))
    np.testing.assert_allclose(idf.complex[sat] / lin.complex[sat],
                               ((c - 1) / (c - 1 / gain))[sat], rtol=1e-12, atol=0)
    with np.errstate(divide="ignore"):
        threshold = np.where(c.real > 1, 1 / (2 * c.real - 1), np.inf)
    band = sat & (gain > threshold)
    assert np.all(idf.magnitude[sat & ~band] < lin.magnitude[sat & ~band])
    assert np.all(idf.magnitude[band] > lin.magnitude[band])
    if band.any():
        # one contiguous band that starts at the onset, and narrow
        index = np.flatnonzero(band)
        assert index[0] == np.flatnonzero(sat)[0]
        np.testing.assert_array_equal(np.diff(index), 1)
        assert np.ptp(idf.frequency_hz[index]) <= EXCESS_BAND_HZ
    bound = EXCESS_BOUND_ON_OMEGA if omega is OMEGA else EXCESS_BOUND
    assert np.all(idf.magnitude[sat] <= (1 + bound) * lin.magnitude[sat])


def test_df_approx_keeps_the_linear_phase():
    model = default_model(accel=True)
    resp = frequency_response(model, OMEGA, 20.0, method="df_approx")
    lin = frequency_response(model, OMEGA, 20.0, method="linear")
    np.testing.assert_allclose(resp.phase, lin.phase, rtol=0, atol=1e-12)
    n = model.accel_saturation.describing_function(lin.accel_amplitude)
    np.testing.assert_allclose(resp.magnitude, n * lin.magnitude, rtol=1e-14, atol=0)
    assert resp.saturated.any() and "our reading" in resp.label
    np.testing.assert_allclose(lin.accel_amplitude,
                               OMEGA**2 * 20.0 * np.abs(lin.complex),
                               rtol=1e-14, atol=0)


def test_misjudged_string_stability():
    """Seed Section 6.5: the linear method calls a string-stable truck unstable."""
    model, amplitude = misjudged_model(), misjudged_amplitude()
    low = 2 * np.pi * np.linspace(0.01, 0.15, 30)
    lin = frequency_response(model, low, amplitude, method="linear")
    assert np.all(lin.magnitude > 1)
    assert not string_stability(lin)
    band = 2 * np.pi * np.linspace(0.03, 0.5, 60)
    idf = frequency_response(model, band, amplitude)
    assert np.all(np.isfinite(idf.complex)) and np.all(idf.saturated)
    assert np.all(idf.magnitude <= 1)
    verdict = string_stability(idf)
    assert verdict.stable and verdict.worst_amplitude == amplitude
    # below ~0.0102 Hz the nearly linear candidate (|F| ~ |T| > 1) comes back
    # and coexists with a saturated stable one (scenarios.misjudged_model)
    very_low = frequency_response(model, 2 * np.pi * np.array([0.005, 0.009]),
                                  amplitude)
    assert np.all(very_low.magnitude > 1) and np.all(very_low.multivalued)


def test_string_stability_verdict_and_repr():
    model = misjudged_model()
    resp = frequency_response(model, OMEGA, [1.0, misjudged_amplitude()],
                              method="linear")
    verdict = resp.string_stability()
    assert isinstance(verdict, StringStability) and not verdict
    worst = np.unravel_index(np.argmax(resp.magnitude), resp.shape)
    assert verdict.max_magnitude == resp.magnitude[worst]
    assert verdict.worst_omega == OMEGA[worst[1]]
    assert verdict.worst_amplitude == [1.0, misjudged_amplitude()][worst[0]]
    assert abs(verdict.worst_frequency_hz - verdict.worst_omega / (2 * np.pi)) < 1e-15
    assert "UNSTABLE" in repr(verdict) and "Hz" in repr(verdict)
    stable = string_stability(frequency_response(default_model(), OMEGA, 1.0,
                                                 method="linear"))
    assert stable and "string stable" in repr(stable)
    gap = NonlinearFrequencyResponse(OMEGA[:2], 1.0, [0.5, np.nan], method="idf")
    assert string_stability(gap).undefined == 1
    assert "left out" in repr(string_stability(gap))
    with pytest.raises(ValueError, match="no finite value"):
        string_stability(NonlinearFrequencyResponse(OMEGA[:1], 1.0, [np.nan],
                                                    method="idf"))


def test_multivalued_marks_jump_resonance():
    model = misjudged_model()
    w = 2 * np.pi * np.linspace(0.05, 0.15, 41)
    resp = frequency_response(model, w, 1.8)
    assert resp.multivalued.any()
    for j in np.flatnonzero(resp.multivalued):
        stable = [c for c in resp.candidates[j] if c.stable]
        assert len(stable) >= 2 and resp.n_stable[j] == len(stable)
        # the value shown is the stable candidate of least amplitude
        assert resp.complex[j] == stable[0].response
    (j,) = np.flatnonzero(np.isclose(w, 2 * np.pi * 0.1, rtol=1e-12, atol=0))
    assert [c.accel_amplitude for c in resp.candidates[j]] == [
        c.accel_amplitude for c in oscillation_candidates(model, w[j], 1.8)]


def test_executor_gives_the_serial_result():
    model = misjudged_model()
    w = 2 * np.pi * np.linspace(0.01, 0.5, 23)
    amplitudes = np.geomspace(0.5, 200, 9)
    serial = frequency_response(model, w, amplitudes)
    with ThreadPoolExecutor(2) as pool:
        threaded = frequency_response(model, w, amplitudes, executor=pool)
    with ProcessPoolExecutor(2) as pool:
        processed = frequency_response(model, w, amplitudes, executor=pool,
                                       chunk_size=17)
    for other in (threaded, processed):
        np.testing.assert_array_equal(other.complex, serial.complex)
        np.testing.assert_array_equal(other.multivalued, serial.multivalued)
        assert other.candidates == serial.candidates


def test_zero_amplitude_row_is_the_linear_response():
    model = default_model(accel=True, velocity=True)
    resp = frequency_response(model, OMEGA, [0.0, 3.0])
    np.testing.assert_allclose(resp.complex[0], model.linear_frequency_response(OMEGA),
                               rtol=1e-12, atol=0)
    assert np.all(resp.accel_amplitude[0] == 0)


def test_constructor_stays_compatible():
    resp = NonlinearFrequencyResponse(
        OMEGA[:3], [1.0, 2.0], np.ones((2, 3)), method="simulation",
        candidates=[[[], [], []], [[], [], []]], multivalued=np.zeros((2, 3)),
        converged=np.array([[True, False, True], [True, True, True]]),
        model=default_model(), thd=np.zeros((2, 3)))
    assert resp.extra == ("thd",) and resp.converged.shape == (2, 3)
    assert "simulation" in repr(resp)


def test_plot_overlays_methods_and_branches():
    model = misjudged_model()
    w = 2 * np.pi * np.linspace(0.05, 0.15, 41)
    idf = frequency_response(model, w, 1.8)
    lin = frequency_response(model, w, 1.8, method="linear")
    cplt = idf.plot(lin, title="jump")
    assert isinstance(cplt, ct.ControlPlot) and cplt.axes.shape == (2, 1)
    labels = [line.get_label() for line in cplt.lines[0, 0]]
    assert "idf" in labels and "linear" in labels and "idf: other stable" in labels
    marks = [line for line in cplt.lines[0, 0]
             if line.get_label() == "idf: other stable"]
    assert len(marks[0].get_xdata()) == idf.multivalued.sum()
    # rad/s axis, no branches
    cplt = idf.plot(hz=False, branches=False)
    assert "rad/s" in cplt.axes[1, 0].get_xlabel()
    assert "idf: other stable" not in [ln.get_label() for ln in cplt.lines[0, 0]]
