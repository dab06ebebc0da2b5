"""Tests of avsat.cli."""

import io
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from avsat.cli import main
from avsat.scenarios import default_model


def run(argv):
    out = io.StringIO()
    status = main(argv, out=out)
    return status, out.getvalue()


def test_df_prints_tables_that_match_the_library():
    status, text = run(["df", "--amplitudes", "5", "--frequencies", "4"])
    assert status == 0
    assert "accel saturation, limits [-5, 5] m/s^2" in text
    assert "velocity saturation, limits [-10, 10] m/s" in text
    model = default_model()
    rows = [line.split() for line in text.splitlines()
            if line.strip() and line.split()[0] in {"0.010", "0.500"}]
    assert len(rows) == 2
    for row in rows:
        w = float(row[1])
        np.testing.assert_allclose(float(row[2]),
                                   abs(model.linear_frequency_response(w)),
                                   rtol=0, atol=1e-5)
    # B = 2 * bound: N = 0.60900 for a symmetric saturation.
    assert "0.60900" in text


@pytest.mark.parametrize("argv, message", [
    (["df", "--amplitudes", "1"], "must be >= 2"),
    (["df", "--fmin", "-1"], "must be > 0"),
    (["df", "--fmin", "0.4", "--fmax", "0.1"], "--fmin must be below --fmax"),
    ([], "required"),
])
def test_bad_arguments(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_module_help():
    done = subprocess.run([sys.executable, "-m", "avsat.cli", "df", "--help"],
                          capture_output=True, text=True, check=True)
    assert "describing functions" in done.stdout


def _console_script():
    # The script installed with this interpreter first (a venv's bin/ need
    # not be on PATH), then PATH.
    beside = Path(sys.executable).parent
    found = shutil.which("avsat", path=str(beside)) or shutil.which("avsat")
    assert found, (f"the 'avsat' console script is neither in {beside} nor on "
                   "PATH: install the package (pip install -e '.[test]')")
    return found


def test_console_script_runs():
    script = _console_script()
    done = subprocess.run([script, "df", "--help"], capture_output=True,
                          text=True, check=True)
    assert "describing functions" in done.stdout
    done = subprocess.run([script, "df", "--amplitudes", "2", "--frequencies", "2"],
                          capture_output=True, text=True, check=True)
    assert "accel saturation, limits [-5, 5] m/s^2" in done.stdout


def test_response_compares_methods_and_reports_progress(tmp_path, capsys):
    plot = tmp_path / "response.png"
    status, text = run(["response", "both", "--methods", "linear", "idf",
                        "simulation", "orbit", "--frequencies", "3",
                        "--plot", str(plot)])
    assert status == 0 and plot.stat().st_size > 10_000
    rows = [line.split() for line in text.splitlines()
            if line.strip()[:1].isdigit()]
    assert len(rows) == 3
    for row in rows:
        assert row[-1] == "periodic"
        # orbit and simulation agree; IDF is close in |F|
        np.testing.assert_allclose(float(row[5]), float(row[7]), rtol=1e-4, atol=0)
        np.testing.assert_allclose(float(row[3]), float(row[7]), rtol=0.02, atol=0)
    assert "simulated 3/3 cases" in capsys.readouterr().err


def test_response_sweeps_both_ways_with_progress(capsys):
    # R = 1 m stays below both limits: the sweeps must give the linear response.
    status, text = run(["response", "both", "--amplitude", "1", "--methods",
                        "linear", "--sweep", "up", "down", "--frequencies", "2"])
    assert status == 0
    header, *rows = [line for line in text.splitlines()
                     if line.lstrip().startswith("f [Hz]")
                     or line.strip()[:1].isdigit()]
    assert "sweep up |F|" in header and "sweep down |F|" in header
    assert len(rows) == 2
    for row in (line.split() for line in rows):
        linear, up, down = float(row[1]), float(row[3]), float(row[5])
        np.testing.assert_allclose([up, down], linear, rtol=1e-4, atol=0)
    assert "sweep down: <StringStability" in text
    assert capsys.readouterr().err.count("swept 2/2 cases") == 2


def test_sweep_direction_is_checked(capsys):
    with pytest.raises(SystemExit):
        main(["response", "both", "--sweep", "sideways"])
    assert "invalid choice: 'sideways'" in capsys.readouterr().err
