"""The statements of docs/theory.md that no other test file checks.

Each test names the section of the theory page whose claim it checks.
"""

import re
from pathlib import Path

import numpy as np
from numpy.testing import assert_allclose

from avsat import Saturation, oscillation_candidates, winding_number
from avsat.scenarios import default_model, misjudged_model
from avsat.stability import open_loop

THEORY = Path(__file__).parent.parent / "docs" / "theory.md"


def test_printed_inner_gain_misses_the_linear_loop_by_048():
    # "The seed's errata": with N_inc = 1 the printed gain k3 - k2 gives a
    # closed loop that differs from T(jw) by up to 0.48 (0.01-0.5 Hz).
    model = default_model()
    w = 2 * np.pi * np.linspace(0.01, 0.5, 50)
    s = 1j * w
    printed = (model.k1 + model.k2 * s) / (s * (s - (model.k3 - model.k2)))
    deviation = np.abs(printed / (1 + printed) - model.linear_frequency_response(w))
    assert 0.47 < deviation.max() < 0.49
    corrected = open_loop(model, w, np.ones_like(w))
    assert_allclose(corrected / (1 + corrected), model.linear_frequency_response(w),
                    rtol=1e-12, atol=0)


def _winding(model, candidate, denominator):
    """Winding number of 1 + T_o over theta in [0, 2 pi), inner gain k3 + k2."""
    sat_a, sat_v = model.accel_saturation, model.velocity_saturation
    theta = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    accel = sat_a.incremental_describing_function(candidate.accel_amplitude, theta)
    speed = sat_v.incremental_describing_function(candidate.velocity_amplitude,
                                                  theta + np.angle(accel))
    if denominator == "printed":  # the speed saturation's IDF at (B_a, theta_a)
        inner = sat_v.incremental_describing_function(candidate.accel_amplitude,
                                                      theta) * speed
    else:
        inner = accel * speed
    s = 1j * candidate.omega
    loop = (model.k1 + model.k2 * s) * accel * speed / (
        s * (s - (model.k3 + model.k2) * inner))
    return winding_number(1 + loop)


def test_printed_denominator_misses_the_unstable_candidate():
    # "The seed's errata": N_v,inc(B_a, theta_a) in the denominator of H
    # labels all three candidates of the jump resonance stable.
    model = misjudged_model()
    candidates = oscillation_candidates(model, 2 * np.pi * 0.1, 1.8)
    assert [c.stable for c in candidates] == [True, False, True]
    assert [_winding(model, c, "corrected") != 0 for c in candidates] == [
        False, True, False]
    assert [_winding(model, c, "printed") for c in candidates] == [0, 0, 0]


def test_derivative_formula_of_the_theory_page():
    # "Its derivative dN/dA": -(x_u f'(x_u) + x_l f'(x_l)) / (2B).
    sat = Saturation(-2.0, 1.0)
    B = np.array([0.5, 1.5, 3.0, 10.0])

    def x_fprime(x):
        x = np.minimum(x, 1.0)
        return x * (4 / np.pi) * np.sqrt(1 - x**2)

    formula = -(x_fprime(1.0 / B) + x_fprime(2.0 / B)) / (2 * B)
    assert_allclose(sat.describing_function_derivative(B), formula,
                    rtol=1e-12, atol=1e-15)


def test_theory_page_cites_no_outside_notes():
    text = THEORY.read_text(encoding="utf-8")
    assert "shared" + "/" not in text and "NOTES" + ".md" not in text
    # every test this page names exists
    names = set(re.findall(r"`(test_[a-z0-9_]+)`", text))
    sources = "".join(p.read_text(encoding="utf-8")
                      for p in Path(__file__).parent.glob("test_*.py"))
    assert names and all(f"def {name}(" in sources for name in names)
