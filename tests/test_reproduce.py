"""Tests of avsat.reproduce and the `avsat reproduce` command."""

import json

import pytest

from avsat.cli import main
from avsat.reproduce import FIGURES, reproduce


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


def test_quick_run_makes_every_figure_with_honest_summaries(tmp_path):
    summary = reproduce(tmp_path, quick=True, log=lambda message: None, jobs=2)
    assert list(summary["figures"]) == list(FIGURES)
    for name in FIGURES:
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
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
