"""Sweeps at scale: a 200 x 200 simulated map, serial against 2 processes.

The map is `avsat.simulate.simulated_frequency_response` (fast backend, every
point simulated from rest to its periodic steady state: rtol 1e-5, at most 400
periods) of the seed's default model with both saturations, on the seed's
sensitivity range 0.1-0.5 Hz x R/a_bound in (0, 8] (R up to 40 m); with
``--loop lagged`` of the same controller with a 0.3 s actuator lag (three
states). Sections:

1. Serially with early verdicts (``early_stop=True``, the default) and
   without (``early_stop=False``, every unsettled point runs 400 periods);
   the script checks that every point either gets the same kind, F and
   periods in both runs, or an early verdict ('neutral', 'quasi-periodic'
   or 'slow') where the full run did not settle (a false verdict is one on
   a point that settles), and reports
   the periods the verdicts took and the peak resident memory; then once
   more with the numpy step (``AVSAT_COMPILED=0``) where numba is
   installed, which must give the same result.
2. On a `ProcessPoolExecutor(2)` (default chunks: two per worker, the points
   dealt out in turn, handed out as the workers come free; then one chunk
   per worker) and, if dask is installed, on a
   `dask.distributed.LocalCluster` of 2 worker processes; all must equal
   the serial result. Each is warmed first with a 4 x 4 map (imports and
   compiled kernels loaded in the workers, as in a long-lived pool). The
   serial and parallel runs alternate, in ``--rounds`` rounds (2 by
   default): each round times the serial map before and after its parallel
   runs, and each ratio is to the mean of those two, so that the drift of a
   shared machine's speed over minutes moves both sides of a ratio alike;
   the median over the rounds is reported.
3. python-control's own route (backend 'control', `control.input_output_response`
   point by point), timed on a few points and extrapolated to the grid.
4. Against a hand-written `scipy.integrate.solve_ivp` simulation of the
   seed's loop (RK45, rtol = atol = 1e-8 and 1e-10, max_step T/50, 40
   periods from rest) on a 10 x 10 grid (0.1-0.5 Hz x R in [2.5, 20] m),
   per case, with every error at the end of the 40 periods against the
   exact flow (`avsat.piecewise.PiecewiseLinearLoop.propagate`, exact to
   rounding); avsat with its default steps and with 64 steps per period,
   so that each side is also compared at equal accuracy.
5. A platoon sweep (scenario (b), ten trucks, 49 frequencies, simulated)
   serially and on 2 processes (seed loop only), with the numpy step (the
   default for a string), then serially with ``compiled=True`` (the
   string's kernel compiled once per machine, or loaded from the cache).
6. Working memory: the serial map at 200 x 200 and 400 x 400 in a fresh
   process each (its peak resident memory, ``VmHWM`` of ``/proc``: Linux
   only), in batches of `avsat.simulate_runs.BATCH_ROWS` rows
   (`NUMPY_BATCH_ROWS` for the numpy step) refilled as cases are decided
   (the default) and as one batch of the whole grid, with F compared.

All times are CPU seconds of this process (``time.process_time``) for the
serial runs and wall-clock seconds for the parallel ones, whose ratio is the
speed-up.

Usage: ``python benchmarks/bench_scale.py [--loop seed|lagged] [--size N]
[--control-points K] [--sections 1,2,3,4,5,6] [--rounds M]`` (sections 2 and
3 need 1;
4 and 5 run for the seed loop only).
"""

import argparse
import contextlib
import os
import resource
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from scipy.integrate import solve_ivp

from avsat import CarFollowingModel, compiled, simulate_runs, simulate_sinusoid
from avsat.piecewise import PiecewiseLinearLoop
from avsat.scenarios import ACCEL_BOUND, default_model, string_unstable_platoon
from avsat.simulate import simulated_frequency_response


def _same(a, b):
    arrays = ["complex", "converged", *a.extra]
    return all(np.array_equal(np.asarray(getattr(a, n)), np.asarray(getattr(b, n)),
                              equal_nan=np.asarray(getattr(a, n)).dtype.kind in "fc")
               for n in arrays)


def _timed(function, clock=time.perf_counter):
    start = clock()
    result = function()
    return result, clock() - start


def _loop_model(loop):
    if loop == "lagged":
        return CarFollowingModel(1, 2, 1, accel_limits=(-5, 5),
                                 velocity_limits=(-10, 10), actuator_lag=0.3)
    return default_model(accel=True, velocity=True)


#: The kinds of the early verdicts (`avsat.early_stop`).
VERDICTS = ("neutral", "slow", "quasi-periodic")


def _verdicts_checked(early, full):
    """Counts of a map with early verdicts against the same map without."""
    verdict = np.isin(early.kind, VERDICTS)
    false = int(np.sum(verdict & (full.kind != "not settled")))
    other = ~verdict
    same = (np.array_equal(early.kind[other], full.kind[other])
            and np.array_equal(early.complex[other], full.complex[other],
                               equal_nan=True)
            and np.array_equal(early.periods[other], full.periods[other]))
    return verdict, false, same


def _dask_executor(stack):
    """An executor on a 2-process dask LocalCluster, closed with `stack`;
    None without dask.distributed."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        return None
    cluster = stack.enter_context(LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"))
    client = stack.enter_context(Client(cluster))
    return client.get_executor()


def simulated_map(loop, size, control_points, sections, rounds):
    model = _loop_model(loop)
    omega = 2 * np.pi * np.linspace(0.1, 0.5, size)
    amplitude = ACCEL_BOUND * np.linspace(0, 8, size + 1)[1:]
    print(f"# bench_scale: {model!r}")
    print(f"# {size} x {size} simulated map: 0.1-0.5 Hz x R in (0, 40] m, fast "
          f"backend, rtol 1e-5, max 400 periods; cpu_count={os.cpu_count()}")
    print(f"\n## 1. simulated_frequency_response on {size * size} points, serial "
          "(CPU time)")
    # the loop's compiled kernels: built at first use on this machine (a few
    # seconds), then loaded from the on-disk cache
    _, t_warm = _timed(lambda: simulated_frequency_response(
        model, omega[:4], amplitude[:4]), clock=time.process_time)
    print(f"warm-up, a 4 x 4 map (loads or compiles the kernels): {t_warm:.1f} s")
    serial, t_serial = _timed(lambda: simulated_frequency_response(
        model, omega, amplitude), clock=time.process_time)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    full, t_full = _timed(lambda: simulated_frequency_response(
        model, omega, amplitude, early_stop=False), clock=time.process_time)
    periods = serial.periods
    print(f"early_stop=True (default):  {t_serial:7.1f} s  "
          f"({1e3 * t_serial / serial.complex.size:.2f} ms/point); peak resident "
          f"memory of the process after it {peak:.0f} MB")
    print(f"early_stop=False:           {t_full:7.1f} s  ratio {t_full / t_serial:.2f}")
    if compiled.by_default():
        os.environ["AVSAT_COMPILED"] = "0"
        try:
            numpy_step, t_numpy = _timed(lambda: simulated_frequency_response(
                model, omega, amplitude), clock=time.process_time)
        finally:
            del os.environ["AVSAT_COMPILED"]
        print(f"numpy step (AVSAT_COMPILED=0): {t_numpy:5.1f} s  ratio "
              f"{t_numpy / t_serial:.2f}  (identical result: "
              f"{_same(serial, numpy_step)})")
    else:
        print("numba not installed: the numpy step ran (pip install 'avsat[compiled]')")
    for name, resp in (("early_stop=True ", serial), ("early_stop=False", full)):
        print(f"{name}: kinds " + ", ".join(
            f"{k} {int(np.sum(resp.kind == k))}" for k in np.unique(resp.kind))
            + f"; periods mean {resp.periods.mean():.1f}, max {resp.periods.max()}")
    verdict, false, same = _verdicts_checked(serial, full)
    if verdict.any():
        print("verdicts: " + ", ".join(
            f"{int(np.sum(serial.kind == k))} {k}" for k in VERDICTS) + ", within "
              f"{periods[verdict].max()} periods (counts by period: " + ", ".join(
                  f"{p}: {int(c)}" for p, c in zip(*np.unique(periods[verdict],
                                                              return_counts=True),
                                                    strict=True)) + ")")
    unsettled = int(np.sum(full.kind == "not settled"))
    print(f"of the {unsettled} points the full run leaves not settled, "
          f"{int(np.sum(verdict))} got a verdict; false verdicts (on points that "
          f"settle within 400 periods): {false}; every other point identical "
          f"(kind, F, periods): {same}")
    if not sections & {2, 3}:
        return
    print(f"\n## 2. the same map on 2 processes (wall time), {rounds} "
          f"round{'s' if rounds > 1 else ''}")
    print("each round times the serial map before and after its parallel runs; "
          "a ratio is to the mean of those two (this machine's speed drifts over "
          "minutes)")

    def warm(executor):
        # a long-lived pool or cluster has its imports and kernels loaded
        simulated_frequency_response(model, omega[:4], amplitude[:4], executor=executor)

    half = -(-omega.size * amplitude.size // 2)
    with contextlib.ExitStack() as stack:
        pool = stack.enter_context(ProcessPoolExecutor(2))
        warm(pool)
        runs = {"ProcessPoolExecutor(2), default chunks": {"executor": pool},
                "ProcessPoolExecutor(2), one chunk per worker":
                {"executor": pool, "chunk_size": half}}
        dask = _dask_executor(stack)
        if dask is None:
            print("dask.distributed not installed: LocalCluster skipped")
        else:
            warm(dask)
            runs["dask LocalCluster(2 procs), default chunks"] = {"executor": dask}
        ratios = {name: [] for name in runs}
        identical = dict.fromkeys(runs, True)
        walls = []
        for round_ in range(1, rounds + 1):
            _, before = _timed(lambda: simulated_frequency_response(
                model, omega, amplitude))
            times = {}
            for name, keywords in runs.items():
                result, times[name] = _timed(lambda keywords=keywords:
                                             simulated_frequency_response(
                                                 model, omega, amplitude, **keywords))
                identical[name] &= _same(serial, result)
            _, after = _timed(lambda: simulated_frequency_response(
                model, omega, amplitude))
            wall = 0.5 * (before + after)
            walls += [before, after]
            print(f"round {round_}: serial {before:.1f} s before, {after:.1f} s after")
            for name, seconds in times.items():
                ratios[name].append(wall / seconds)
                print(f"  {name + ':':46s} {seconds:6.1f} s  ratio "
                      f"{wall / seconds:.2f}")
        for name, values in ratios.items():
            print(f"{name + ':':48s} median ratio serial/parallel "
                  f"{np.median(values):.2f} (rounds: "
                  f"{', '.join(f'{v:.2f}' for v in values)}; identical result in "
                  f"every round: {identical[name]})")
    t_wall = float(np.median(walls))
    # python-control, point by point, on points spread over the grid
    rng = np.random.default_rng(0)
    rows = rng.integers(0, size, control_points)
    cols = rng.integers(0, size, control_points)
    start = time.perf_counter()
    agree = []
    for i, j in zip(rows, cols, strict=True):
        ref = simulated_frequency_response(model, omega[j], amplitude[i],
                                           backend="control", max_periods=60)
        fast = serial.complex[i, j]
        value = complex(np.ravel(ref.complex)[0])
        if bool(np.ravel(ref.converged)[0]) and np.isfinite(fast):
            agree.append(abs(value - fast) / abs(fast))
    t_control = (time.perf_counter() - start) / control_points
    grid_control = t_control * size * size
    print(f"\n## 3. python-control route (backend='control', input_output_response), "
          f"{control_points} points, <= 60 periods each")
    print(f"per point {t_control:.2f} s; extrapolated to the grid "
          f"{grid_control / 3600:.1f} h; ratio to the serial fast map "
          f"{grid_control / t_wall:.0f}")
    if agree:
        print(f"relative difference of F where both converged: max {max(agree):.1e} "
              f"({len(agree)} points)")


def _seed_right_hand_side(omega, amplitude, kd=1.0, kv=2.0, time_gap=1.0,
                          accel=5.0, speed=10.0):
    """The seed's loop, written out by hand as a user would."""
    def rhs(t, x):
        v_tilde, p = x
        p_lead = amplitude * np.sin(omega * t)
        v_lead = amplitude * omega * np.cos(omega * t)
        command = kd * (p_lead - p) + kv * v_lead + (-kv - kd * time_gap) * min(
            max(v_tilde, -speed), speed)
        return [min(max(command, -accel), accel), min(max(v_tilde, -speed), speed)]
    return rhs


def against_solve_ivp(size=10, periods=40):
    model = default_model(accel=True, velocity=True)
    omega = 2 * np.pi * np.linspace(0.1, 0.5, size)
    amplitude = np.linspace(2.5, 20.0, size)
    grid_w, grid_r = (a.ravel() for a in np.meshgrid(omega, amplitude))
    print(f"\n## 4. against a hand-written solve_ivp: {grid_w.size} cases, "
          f"{periods} periods from rest (CPU time per case)")

    def by_hand(rtol, steps):
        ends = []
        for w, r in zip(grid_w, grid_r, strict=True):
            period = 2 * np.pi / w
            sol = solve_ivp(_seed_right_hand_side(w, r), (0, periods * period),
                            [0.0, 0.0], method="RK45", rtol=rtol, atol=rtol,
                            max_step=period / steps)
            ends.append(sol.y[:, -1])
        return np.array(ends)

    def exact():
        ends = []
        for w, r in zip(grid_w, grid_r, strict=True):
            loop = PiecewiseLinearLoop(model, w, periods=periods)
            ends.append(loop.propagate([0.0, 0.0], r).final_state[:2])
        return np.array(ends)

    reference = exact()
    scale = np.maximum(np.abs(reference), 1.0)

    def error(ends):
        return np.max(np.abs(ends - reference) / scale, axis=1)

    def fast(steps=None):
        ends = np.empty((grid_w.size, 2))
        for w in omega:
            at = grid_w == w
            run = simulate_sinusoid(model, w, grid_r[at],
                                    [0.0, periods * 2 * np.pi / w],
                                    steps_per_period=steps)
            ends[at] = run.states[:, :, -1].T
        return ends

    rows = []
    for name, run in (
            ("solve_ivp (RK45, rtol = atol = 1e-8, max_step T/50)",
             lambda: by_hand(1e-8, 50)),
            ("solve_ivp (RK45, rtol = atol = 1e-10, max_step T/50)",
             lambda: by_hand(1e-10, 50)),
            ("avsat fast backend (simulate_sinusoid, per frequency)", fast),
            ("avsat, steps_per_period=64", lambda: fast(64))):
        ends, seconds = _timed(run, clock=time.process_time)
        rows.append((name, seconds / grid_w.size, error(ends)))
    for name, seconds, err in rows:
        print(f"{name}: {seconds * 1e3:7.2f} ms/case; error of (v~, p) after "
              f"{periods} periods: median {np.median(err):.1e}, max {err.max():.1e}")
    (_, hand8, err8), (_, hand10, err10), (_, ours, err_ours), (_, coarse, err64) = rows
    print(f"ratio solve_ivp(1e-8) / avsat default: {hand8 / ours:.1f} (avsat's median "
          f"error {np.median(err8) / np.median(err_ours):.0f} times smaller)")
    print(f"at equal accuracy: solve_ivp(1e-10) / avsat default {hand10 / ours:.1f} "
          f"(median errors {np.median(err10):.1e} and {np.median(err_ours):.1e}); "
          f"solve_ivp(1e-8) / avsat at 64 steps {hand8 / coarse:.1f} (median errors "
          f"{np.median(err8):.1e} and {np.median(err64):.1e})")


def platoon_sweep():
    platoon, omega, amplitude = string_unstable_platoon()
    options = dict(method="simulation", steps_per_period=64, rtol=1e-4, max_periods=100)
    print(f"\n## 5. platoon sweep: scenario (b), {platoon.n_vehicles} trucks, "
          f"{omega.size} frequencies, simulated (64 steps/period, rtol 1e-4, "
          "<= 100 periods)")
    serial, t_serial = _timed(lambda: platoon.amplitude_profile(omega, amplitude,
                                                                **options))
    full, t_full = _timed(lambda: platoon.amplitude_profile(
        omega, amplitude, early_stop=False, **options))
    kinds = ", ".join(f"{k} {int(np.sum(serial.kind == k))}"
                      for k in np.unique(serial.kind))
    print(f"serial:                 {t_serial:7.1f} s  (vehicle-frequency pairs: "
          f"{kinds})")
    settled = np.all(full.kind == "periodic", axis=0)
    same = np.array_equal(serial.amplitude[:, settled], full.amplitude[:, settled])
    print(f"early_stop=False:       {t_full:7.1f} s  (frequencies where every vehicle "
          f"settles: {int(settled.sum())}, identical there: {same})")
    with ProcessPoolExecutor(2) as pool:
        pooled, t_pool = _timed(lambda: platoon.amplitude_profile(
            omega, amplitude, executor=pool, **options))
    same = np.array_equal(serial.amplitude, pooled.amplitude, equal_nan=True)
    print(f"ProcessPoolExecutor(2): {t_pool:7.1f} s  ratio serial/pool "
          f"{t_serial / t_pool:.2f}  (one chunk per worker, dealt out in turn; "
          f"identical result: {same})")
    _, t_load = _timed(lambda: platoon.amplitude_profile(omega[:2], amplitude,
                                                         compiled=True, **options))
    kernel, t_kernel = _timed(lambda: platoon.amplitude_profile(
        omega, amplitude, compiled=True, **options))
    same = np.array_equal(serial.amplitude, kernel.amplitude, equal_nan=True)
    print(f"compiled=True, serial:  {t_kernel:7.1f} s  ratio numpy step/kernel "
          f"{t_serial / t_kernel:.2f}  (identical result: {same}; the string's "
          f"kernel compiled or loaded first, in {t_load:.1f} s)")
    _, t_cascade = _timed(lambda: platoon.amplitude_profile(omega, amplitude))
    print(f"IDF cascade, serial:    {t_cascade:7.2f} s")


_MEMORY_RUN = """
import sys, time
import numpy as np
from avsat import simulate_runs
from avsat.scenarios import ACCEL_BOUND
from avsat.simulate import simulated_frequency_response
sys.path.insert(0, {here!r})
from bench_scale import _loop_model
size, rows = {size}, {rows}
if rows:
    simulate_runs.BATCH_ROWS = simulate_runs.NUMPY_BATCH_ROWS = rows
model = _loop_model({loop!r})
omega = 2 * np.pi * np.linspace(0.1, 0.5, size)
amplitude = ACCEL_BOUND * np.linspace(0, 8, size + 1)[1:]
simulated_frequency_response(model, omega[:4], amplitude[:4])
start = time.process_time()
resp = simulated_frequency_response(model, omega, amplitude, max_steps=1e12)
seconds = time.process_time() - start
# the high-water mark of this process image: ru_maxrss would keep the
# parent's, which survives the exec on Linux
with open("/proc/self/status") as status:
    peak = next(int(line.split()[1]) for line in status
                if line.startswith("VmHWM")) / 1024
np.save({out!r}, resp.complex)
print(f"{{seconds:.1f}} {{peak:.0f}}")
"""


def working_memory(loop, sizes=(200, 400)):
    """Peak memory of the serial map in a fresh process: batches of
    `avsat.simulate_runs.BATCH_ROWS` rows (`NUMPY_BATCH_ROWS` for the numpy
    step) against one batch of the grid."""
    import subprocess
    import sys
    import tempfile

    print(f"\n## 6. working memory: the serial map in a fresh process, batches of "
          f"{simulate_runs.BATCH_ROWS} rows refilled (the default; "
          f"{simulate_runs.NUMPY_BATCH_ROWS} for the numpy step) against one batch "
          "of the whole grid")
    here = os.path.dirname(os.path.abspath(__file__))
    with tempfile.TemporaryDirectory() as folder:
        for size in sizes:
            runs = {}
            for rows, name in ((0, "refilled"), (size * size, "one batch")):
                out = os.path.join(folder, f"{size}_{rows}.npy")
                code = _MEMORY_RUN.format(here=here, size=size, rows=rows, loop=loop,
                                          out=out)
                done = subprocess.run([sys.executable, "-c", code], check=True,
                                      capture_output=True, text=True)
                seconds, peak = done.stdout.split()
                runs[name] = np.load(out)
                print(f"{size} x {size}, {name + ':':10s} peak resident memory "
                      f"{peak:>5s} MB, {seconds:>6s} s CPU")
            same = np.array_equal(runs["refilled"], runs["one batch"], equal_nan=True)
            print(f"{size} x {size}: F identical: {same}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loop", choices=("seed", "lagged"), default="seed")
    parser.add_argument("--size", type=int, default=200)
    parser.add_argument("--control-points", type=int, default=4)
    parser.add_argument("--sections", default="1,2,3,4,5,6")
    parser.add_argument("--rounds", type=int, default=2,
                        help="rounds of section 2 (serial and parallel in turn)")
    args = parser.parse_args()
    if args.size < 2 or args.control_points < 1 or args.rounds < 1:
        parser.error("need --size >= 2, --control-points >= 1 and --rounds >= 1")
    try:
        sections = {int(part) for part in args.sections.split(",")}
    except ValueError:
        parser.error("--sections takes comma-separated numbers 1-6")
    if not sections <= {1, 2, 3, 4, 5, 6}:
        parser.error("--sections takes comma-separated numbers 1-6")
    if sections & {1, 2, 3}:
        simulated_map(args.loop, args.size, args.control_points, sections, args.rounds)
    if args.loop == "seed" and 4 in sections:
        against_solve_ivp()
    if args.loop == "seed" and 5 in sections:
        platoon_sweep()
    if 6 in sections:
        working_memory(args.loop)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
