"""Tests of avsat.reproduce and the `avsat reproduce` command."""

import json

import numpy as np
import pytest

from avsat import frequency_response, periodic_orbits
from avsat.cli import main
from avsat.reproduce import FIGURES, reproduce
from avsat.scenarios import (
    SENSITIVITY_FREQUENCY_HZ,
    SENSITIVITY_RATIO,
    VELOCITY_BOUND,
    default_model,
    jump_resonance,
    misjudged_amplitude,
    misjudged_model,
)


def test_reproduce_writes_figures_and_summaries(tmp_path):
    messages = []
    summary = reproduce(tmp_path, quick=True, only=["df_curves"], log=messages.append)
    assert (tmp_path / "df_curves.png").stat().st_size > 10_000
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk == summary
    assert on_disk["figures"]["df_curves"]["settings"]["a_max"] == [1.0, 2.0, 3.0, 5.0]
    assert "df_curves" in (tmp_path / "summary.md").read_text()
    assert any("done" in m for m in messages)


def test_reproduce_rejects_unknown_figure(tmp_path):
    with pytest.raises(ValueError, match="unknown figure"):
        reproduce(tmp_path, only=["nope"])


def test_cli_reproduce(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path), "--quick", "--only",
                 "df_curves", "--pdf"]) == 0
    assert (tmp_path / "df_curves.pdf").exists()
    captured = capsys.readouterr()
    assert "wrote 1 figure(s)" in captured.out
    assert "[df_curves]" in captured.err


def test_every_figure_is_registered_with_a_title():
    assert "df_curves" in FIGURES
    assert all(spec.title for spec in FIGURES.values())


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """One quick run of every figure, shared by the tests below."""
    folder = tmp_path_factory.mktemp("quick")
    return folder, reproduce(folder, quick=True, log=lambda message: None, jobs=2)


def test_quick_run_makes_every_figure_with_honest_summaries(quick_run):
    folder, summary = quick_run
    assert list(summary["figures"]) == list(FIGURES)
    for name in FIGURES:
        assert (folder / f"{name}.png").stat().st_size > 10_000
    figures = summary["figures"]
    # Every simulated figure reports each method's error against simulation.
    for name in ("control_saturation", "state_saturation", "both_saturations",
                 "idf_error_map"):
        errors = figures[name]["errors"]
        assert errors["idf"]["points"] > 0
        assert "nonconverged_points" in figures[name]
    # In the linear-regime panels IDF and simulation agree; linear does not
    # once the limits are reached: the IDF error is the smaller one.
    both = figures["both_saturations"]["errors"]
    assert both["idf"]["magnitude_max"] < both["linear"]["magnitude_max"]
    # The misjudged example: linear |F| > 1 somewhere, IDF and the exact
    # orbits never above 1 over the simulated range.
    misjudged = figures["misjudged_string_stability"]
    assert misjudged["linear_string_unstable_up_to_hz"] > 0.1
    assert misjudged["exact_orbit_max_magnitude"] <= 1.0
    locus = figures["locus_examples"]["candidates"]
    assert [c["stable"] for c in locus] == [True, False, True]


def _theory_grid(entry):
    start, stop, num = entry["settings"]["frequency_hz"]
    return 2 * np.pi * np.linspace(start, stop, num)


def test_multiple_candidates_are_counted_on_the_plotted_grid(quick_run):
    figures = quick_run[1]["figures"]
    for name, model in (("control_saturation", default_model(accel=True)),
                        ("state_saturation", default_model(velocity=True)),
                        ("both_saturations",
                         default_model(accel=True, velocity=True))):
        entry = figures[name]
        idf = frequency_response(model, _theory_grid(entry), entry["settings"]["R"])
        assert entry["idf_multivalued_frequencies"] == idf.multivalued.sum(
            axis=1).tolist()
        assert len(entry["idf_multivalued_frequencies_at_simulation"]) == 4
    # the speed-limited panel (d) has other stable branches, drawn off scale
    state = figures["state_saturation"]
    assert state["idf_multivalued_frequencies"][-1] > 0
    assert list(state["off_scale_branches"]) == [state["settings"]["panels"][-1]]
    misjudged = figures["misjudged_string_stability"]
    idf = frequency_response(misjudged_model(), _theory_grid(misjudged),
                             misjudged_amplitude())
    assert misjudged["idf_multivalued_frequencies"] == int(idf.multivalued.sum())
    assert "idf_multivalued_frequencies_at_simulation" in misjudged
    for name in ("sensitivity_maps", "idf_error_map", "idf_error_map_exact"):
        assert {"idf_multivalued_frequencies", "idf_multivalued_points"} <= set(
            figures[name])


def test_both_saturations_states_how_far_the_speed_limit_is_reached(quick_run):
    entry = quick_run[1]["figures"]["both_saturations"]
    model = default_model(accel=True, velocity=True)
    idf = frequency_response(model, _theory_grid(entry), entry["settings"]["R"])
    reach = np.nanmax(idf.velocity_amplitude, axis=1) / VELOCITY_BOUND
    np.testing.assert_allclose(entry["max_speed_amplitude_over_bound"], reach,
                               rtol=1e-12, atol=0)
    assert f"{reach.max():.2f} x its limit" in entry["speed_limit_note"]


def test_misjudged_errors_cover_every_drawn_method(quick_run):
    entry = quick_run[1]["figures"]["misjudged_string_stability"]
    methods = {"linear", "idf", "DF approx. (speed limit only)"}
    assert set(entry["errors"]) == methods
    assert set(entry["errors_against_exact_orbits"]) == methods
    exact = entry["errors_against_exact_orbits"]["idf"]
    assert exact["points"] > 0 and np.isfinite(exact["magnitude_max"])


def test_error_map_against_exact_orbits_reports_finite_errors(quick_run):
    entry = quick_run[1]["figures"]["idf_error_map_exact"]
    errors = entry["errors_against_exact_orbits"]["idf"]
    assert errors["points"] > 0
    for key in ("magnitude_max", "magnitude_median", "phase_max_deg",
                "phase_median_deg"):
        assert np.isfinite(errors[key])
    settings = entry["settings"]
    # the range of the sensitivity maps (figure 5)
    assert settings["R_over_a_bound"][:2] == list(SENSITIVITY_RATIO)
    assert settings["frequency_hz"][:2] == list(SENSITIVITY_FREQUENCY_HZ)
    n_freq, n_ratio = settings["frequency_hz"][2], settings["R_over_a_bound"][2]
    assert (errors["points"] + entry["neutral_points"] + entry["points_without_orbit"]
            == n_freq * n_ratio)
    assert quick_run[1]["figures"]["idf_error_map"]["settings"]["R_over_a_bound"][
        :2] == list(SENSITIVITY_RATIO)


def test_candidates_vs_orbits_verdicts_match_the_exact_orbits(quick_run):
    pairs = quick_run[1]["figures"]["candidates_vs_orbits"]["pairs"]
    assert [p["idf_stable"] for p in pairs] == [True, False, True]
    model, omega, amplitude = jump_resonance()
    orbits = periodic_orbits(model, omega, amplitude)
    for record in pairs:
        found = [o for o in orbits if abs(o.response - complex(*record["F_orbit"]))
                 < 1e-6]
        assert len(found) == 1
        assert record["floquet_stable"] == found[0].stable
        assert record["marginal"] == found[0].marginal
        assert record["max_multiplier"] == pytest.approx(found[0].max_multiplier,
                                                         rel=1e-6, abs=0)


def test_summary_md_prints_every_field(quick_run):
    folder, summary = quick_run
    text = (folder / "summary.md").read_text()
    for name, entry in summary["figures"].items():
        section = text.split(f"## {name}:")[1].split("\n## ")[0]
        for key in entry:
            if key in ("title", "settings"):
                continue
            heading = ("Errors against" if key.startswith("errors")
                       else key.replace("_", " "))
            assert heading in section, (name, key)
    misjudged = text.split("## misjudged_string_stability:")[1].split("\n## ")[0]
    if not any(e["points"] for e in summary["figures"][
            "misjudged_string_stability"]["errors"].values()):
        assert "Errors against simulation: none" in misjudged
        assert "n/a" not in misjudged
    assert "DF approx. (speed limit only)" in misjudged


# -- figure details (issue 14) -------------------------------------------------

def test_df_curves_is_titled_by_the_seed_section():
    from avsat.reproduce import Context

    fig, _ = FIGURES["df_curves"].function(Context(quick=True, log=print))
    (title,) = [ax.get_title() for ax in fig.axes]
    assert "Section 3.2" in title and "Fig." not in title


def test_off_scale_branches_have_a_legend_entry():
    import matplotlib.pyplot as plt

    from avsat.reproduce import OFF_SCALE_LABEL, _clip_other_branches

    _, ax = plt.subplots()
    ax.plot([0, 1], [0.5, 1.0], label="IDF")
    x = np.array([0.1, 0.2, 0.3])
    note = _clip_other_branches(ax, x, np.array([0.9, 3.0, 5.1]), 1.0,
                                colour="tab:blue")
    assert note == "^: off scale, |F| up to 5.1"
    handles, labels = ax.get_legend_handles_labels()
    assert labels == ["IDF", OFF_SCALE_LABEL]
    np.testing.assert_allclose(handles[1].get_xdata(), [0.2, 0.3], rtol=0, atol=0)
    assert handles[1].get_marker() == "^"
    # nothing off scale: no mark, no entry
    _, ax = plt.subplots()
    assert _clip_other_branches(ax, x, np.array([0.9, 1.0, 1.1]), 1.0,
                                colour="tab:blue") is None
    assert ax.get_legend_handles_labels() == ([], [])


def test_locus_arrows_point_in_the_direction_of_increasing_theta():
    import matplotlib.pyplot as plt

    from avsat.reproduce import _direction_of_travel

    theta = np.linspace(0, np.pi, 201)
    locus = -0.5 + 0.3 * np.exp(2j * theta)  # counter-clockwise, period pi
    _, ax = plt.subplots()
    _direction_of_travel(ax, locus, arrows=4)
    arrows = [child for child in ax.texts if child.arrow_patch is not None]
    assert len(arrows) == 4
    for arrow in arrows:
        tail, head = np.array(arrow.xyann), np.array(arrow.xy)
        (i,) = np.flatnonzero(np.isclose(locus.real, head[0], rtol=0, atol=1e-15)
                              & np.isclose(locus.imag, head[1], rtol=0, atol=1e-15))
        np.testing.assert_allclose(tail, [locus[i - 2].real, locus[i - 2].imag],
                                   rtol=0, atol=1e-15)
    assert {"theta = 0", "direction of increasing theta"} <= set(
        ax.get_legend_handles_labels()[1])
