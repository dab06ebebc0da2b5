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


# -- any loop, and one line with exit 2 for input that cannot be used -------

LOOP_FILE = '''
import control as ct
import avsat

KD, KV, GAP, LAG = 0.8, 1.0, 1.2, 0.5


def lagged():
    """The seed's controller with a 0.5 s actuator lag, composed by hand."""
    return avsat.SaturatedLoop([
        ct.ss([], [], [], [[KD, KV, -KD, -KV - KD * GAP]],
              inputs=["p_lead", "v_lead", "p", "v"], outputs=["a_cmd"],
              name="controller"),
        avsat.SaturationBlock(avsat.Saturation(-3, 2), "a_cmd", "a_sat"),
        ct.tf([1], [LAG, 1], inputs="a_sat", outputs="a", name="lag"),
        ct.tf([1], [1, 0], inputs="a", outputs="v", name="speed"),
        ct.tf([1], [1, 0], inputs="v", outputs="p", name="position"),
    ])


loop = lagged()
seed = avsat.CarFollowingModel(KD, KV, GAP, accel_limits=(-3, 2))
not_a_loop = 42
'''


@pytest.fixture
def loop_file(tmp_path):
    path = tmp_path / "my_vehicle.py"
    path.write_text(LOOP_FILE)
    return path


def _rows(text):
    return [line.split() for line in text.splitlines() if line.strip()[:1].isdigit()]


def _error_line(capsys):
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    return captured.out, lines[0]


def _load(loop_file, name):
    import importlib.util

    spec = importlib.util.spec_from_file_location("reference_vehicle", loop_file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return getattr(module, name)


def _check_linear_rows(text, model):
    rows = _rows(text)
    assert len(rows) == 3
    freq = np.array([float(row[0]) for row in rows])
    expected = model.linear_frequency_response(2 * np.pi * freq)
    np.testing.assert_allclose([float(row[1]) for row in rows], np.abs(expected),
                               rtol=0, atol=1e-5)


def test_response_of_your_own_car_following_model(loop_file):
    status, text = run(["response", "--model", f"{loop_file}:seed", "--amplitude",
                        "2", "--methods", "linear", "--frequencies", "3"])
    assert status == 0
    assert f"--model {loop_file}:seed" in text.splitlines()[0]
    _check_linear_rows(text, _load(loop_file, "seed"))


@pytest.mark.parametrize("name", ["loop", "lagged"])
@pytest.mark.parametrize("method", ["linear", "idf", "didf", "df_approx", "orbit"])
def test_methods_on_a_general_loop_answer_or_refuse_in_one_line(
        loop_file, name, method, capsys):
    # The methods are being written for any loop (a function returning the
    # loop works as the loop itself): until a method takes this one, the CLI
    # says so in one line with exit 2.
    out = io.StringIO()
    argv = ["response", "--model", f"{loop_file}:{name}", "--amplitude", "2",
            "--methods", method, "--frequencies", "3", "--quiet"]
    try:
        status = main(argv, out=out)
    except SystemExit as exc:
        assert exc.code == 2
        _, line = _error_line(capsys)
        assert line.startswith(f"avsat response: error: {method}: ")
    else:
        assert status == 0
        if method == "linear":
            _check_linear_rows(out.getvalue(), _load(loop_file, "loop"))


def test_loop_flags_change_a_loaded_car_following_model(loop_file):
    import avsat

    status, text = run(["df", "--model", f"{loop_file}:seed", "--actuator-lag",
                        "0.5", "--frequencies", "2", "--amplitudes", "2"])
    assert status == 0
    model = avsat.CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
                                    actuator_lag=0.5)
    assert repr(model) in text
    rows = [row for row in _rows(text) if len(row) == 4]
    for row in rows:
        np.testing.assert_allclose(
            float(row[2]), abs(model.linear_frequency_response(float(row[1]))),
            rtol=0, atol=1e-5)


def test_loop_flags_change_a_scenario():
    status, text = run(["df", "control", "--kd", "0.8", "--kv", "1", "--time-gap",
                        "1.2", "--accel-limits", "-3", "inf", "--actuator-lag", "0.5",
                        "--jerk-limits", "-2", "2", "--speed-limits", "0", "20",
                        "--equilibrium-speed", "15", "--frequencies", "2",
                        "--amplitudes", "2"])
    assert status == 0
    head = text.splitlines()[0]
    assert "'control' scenario with --kd, --kv, --time-gap" in head
    assert ("CarFollowingModel(kd=0.8, kv=1.0, time_gap=1.2, "
            "accel_limits=(-3.0, inf), velocity_limits=(-15.0, 5.0)") in head
    # the bounded saturations only, each with its unit
    assert "accel saturation, limits [-3, inf] m/s^2" in text
    assert "velocity saturation, limits [-15, 5] m/s" in text
    assert "jerk saturation, limits [-2, 2] m/s^3" in text


def test_df_of_a_general_loop_lists_its_saturation_blocks(loop_file):
    status, text = run(["df", "--model", f"{loop_file}:loop", "--frequencies", "2",
                        "--amplitudes", "3"])
    assert status == 0
    assert "sat_a_sat (a_cmd) saturation, limits [-3, 2]" in text


def test_plot_without_suffix_writes_png_and_says_so(tmp_path):
    target = tmp_path / "response"
    status, text = run(["response", "both", "--methods", "linear", "--frequencies",
                        "2", "--plot", str(target)])
    assert status == 0
    assert (tmp_path / "response.png").stat().st_size > 10_000
    assert f"wrote {target}.png" in text


def test_no_verdict_when_simulation_does_not_settle(tmp_path):
    # The misjudged truck at R = 190 m needs far more than 8 periods: the
    # simulation has no value, its verdict says why, and the plot is made.
    plot = tmp_path / "x.png"
    status, text = run(["response", "misjudged", "--methods", "linear", "simulation",
                        "--frequencies", "2", "--max-periods", "8", "--plot",
                        str(plot), "--quiet"])
    assert status == 0
    assert "simulation: no verdict (not settled)" in text
    assert "linear: <StringStability" in text
    assert plot.stat().st_size > 10_000


def test_quiet_silences_progress(capsys):
    status, _ = run(["response", "both", "--amplitude", "1", "--methods", "linear",
                     "simulation", "--frequencies", "2", "--max-periods", "8",
                     "--quiet"])
    assert status == 0
    assert capsys.readouterr().err == ""


def test_progress_bar_over_the_steps(capsys):
    status, _ = run(["response", "both", "--amplitude", "1", "--methods", "linear",
                     "idf", "--frequencies", "2"])
    assert status == 0
    err = capsys.readouterr().err
    assert "avsat response: idf" in err and "2/2" in err


def test_platoon_of_your_own_loop(loop_file):
    status, text = run(["platoon", "--model", f"{loop_file}:seed", "--vehicles", "3",
                        "--amplitude", "1", "--frequencies", "2", "--methods",
                        "linear", "idf", "--quiet"])
    assert status == 0
    assert "3 x --model" in text and "3 vehicle(s), 2 frequencies" in text
    assert "## String stability" in text


@pytest.mark.parametrize("argv, message", [
    (["df", "--max-ratio", "inf"], "--max-ratio: must be finite"),
    (["df", "--max-ratio", "1e308"], "--max-ratio: must be <= 1e+06"),
    (["df", "--fmax", "inf"], "--fmax: must be finite"),
    (["df", "--fmax", "nan"], "--fmax: must be a number, got NaN"),
    (["df", "--frequencies", "100000000"], "--frequencies: must be <= 10000"),
    (["df", "--kd", "-1"], "kd must be > 0"),
    (["df", "--kd", "abc"], "--kd: must be a number"),
    (["df", "--accel-limits", "1", "2"], "accel_limits"),
    (["df", "--accel-limits", "-1"], "--accel-limits: expected 2 arguments"),
    (["df", "--speed-limits", "0", "20"], "go together"),
    (["df", "--jerk-limits", "-1", "1"], "jerk_limits need actuator_lag > 0"),
    (["response", "control", "--amplitude", "inf"], "--amplitude: must be finite"),
    (["response", "control", "--amplitude", "-2"], "--amplitude: must be > 0"),
    (["response", "control", "--fmax", "inf"], "--fmax: must be finite"),
    (["response", "control", "--fmin", "1e-9"], "--fmin: must be in [0.001, 100]"),
    (["response", "both", "--max-periods", "0"], "--max-periods: must be an integer"),
    (["response", "both", "--max-periods", "-5"], "--max-periods: must be an integer"),
    (["response", "both", "--frequencies", "100000000"],
     "--frequencies: must be <= 1000"),
    (["response", "both", "--jobs", "0"], "--jobs: must be an integer >= 1"),
    (["response", "both", "--methods", "df_approx"], "df_approx is undefined"),
    (["response", "both", "--methods", "nonsense"], "invalid choice: 'nonsense'"),
    (["response", "both", "--plot", "/proc/x/y.png"], "folder '/proc/x' does not"),
    (["response", "both", "--plot", "nodir/y.png"], "folder 'nodir' does not exist"),
    (["response", "both", "--plot", "y.xyz"], "unknown format '.xyz'"),
    (["response", "--model", "nofile.py:loop"], "no such file"),
    (["response", "--model", "nocolon"], "--model must be FILE.py:NAME"),
    (["platoon", "truck", "--max-periods", "0"], "--max-periods: must be an integer"),
    (["platoon", "unstable", "--max-periods", "-5"], "--max-periods: must be an"),
    (["platoon", "truck", "--methods", "df_approx"], "df_approx is undefined"),
    (["platoon", "mixed", "--methods", "df_approx"], "df_approx is undefined"),
    (["platoon", "truck", "--amplitude", "3"], "--amplitude goes with --model"),
    (["platoon"], "name a platoon scenario"),
    (["reproduce", "--out", "/proc/x"], "--out '/proc/x' cannot be written to"),
    (["reproduce", "--jobs", "-1"], "--jobs: must be an integer >= 1"),
])
def test_user_input_errors_are_one_line_with_status_2(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv, out=io.StringIO())
    assert exc.value.code == 2
    out, line = _error_line(capsys)
    assert out == ""
    assert line.startswith(f"avsat {argv[0]}: error: ") if argv else True
    assert message in line


def test_plot_folder_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["response", "both", "--plot", str(tmp_path)])
    assert exc.value.code == 2
    assert "is a folder; give a file name" in _error_line(capsys)[1]


def test_reproduce_refuses_an_existing_file_before_computing(tmp_path, capsys):
    target = tmp_path / "a_file"
    target.write_text("keep me")
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--out", str(target), "--only", "df_curves"])
    assert exc.value.code == 2
    assert "exists and is not a folder" in _error_line(capsys)[1]
    assert target.read_text() == "keep me"


@pytest.mark.parametrize("name, content, message", [
    ("not_a_loop", LOOP_FILE, "not_a_loop in"),
    ("missing", LOOP_FILE, "defines no 'missing'"),
    ("loop", "x = (\n", "SyntaxError"),
    ("loop", "import no_such_module_anywhere\n", "ModuleNotFoundError"),
    ("make", "def make():\n    raise ValueError('bad gain')\n", "make() raised "
     "ValueError: bad gain"),
])
def test_model_file_problems_are_one_line(tmp_path, name, content, message, capsys):
    path = tmp_path / "vehicle.py"
    path.write_text(content)
    with pytest.raises(SystemExit) as exc:
        main(["response", "--model", f"{path}:{name}", "--amplitude", "1"])
    assert exc.value.code == 2
    line = _error_line(capsys)[1]
    assert message in line
    if "raise" in content or "(\n" in content:
        assert f"{path}:" in line     # the line of the user's file


def test_loop_flags_on_a_general_loop_are_refused(loop_file, capsys):
    with pytest.raises(SystemExit):
        main(["response", "--model", f"{loop_file}:loop", "--amplitude", "1",
              "--kd", "2"])
    assert "change it in its file" in _error_line(capsys)[1]


def _this_checkout_first():
    # The console script imports avsat from wherever it was installed; put
    # this checkout first so that the test sees the code under test.
    import os

    root = str(Path(__file__).resolve().parents[1])
    paths = [root, *filter(None, [os.environ.get("PYTHONPATH")])]
    return {**os.environ, "PYTHONPATH": os.pathsep.join(paths)}


def test_console_script_error_is_one_line_without_traceback(tmp_path):
    done = subprocess.run([_console_script(), "response", "both", "--plot",
                           str(tmp_path / "nodir" / "y.png")],
                          capture_output=True, text=True, env=_this_checkout_first())
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines() == [
        f"avsat response: error: --plot: folder '{tmp_path / 'nodir'}' does not "
        "exist (see 'avsat response --help')"]


def test_platoon_simulation_shows_progress(capsys):
    status, _ = run(["platoon", "truck", "--quick", "--frequencies", "2",
                     "--methods", "simulation", "--max-periods", "20"])
    assert status == 0
    err = capsys.readouterr().err
    assert "avsat platoon: simulation" in err and "1/1" in err


def test_notebooks_subcommand_is_python_m_avsat_notebooks(tmp_path, capsys):
    from avsat import notebooks

    assert main(["notebooks", "--check"]) == notebooks.main(["--check"])
    import nbformat

    stale = tmp_path / "x.ipynb"
    book = nbformat.read(notebooks.default_notebooks()[0], as_version=4)
    code = next(cell for cell in book.cells if cell.cell_type == "code")
    code.source += "\n# edited after its outputs were stored"
    nbformat.write(book, stale)
    assert main(["notebooks", "--check", str(stale)]) == 1
    assert str(stale) in capsys.readouterr().out
