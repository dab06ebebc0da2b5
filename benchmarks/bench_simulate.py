"""Benchmark: simulated frequency response, fast backend against python-control.

Run with ``python benchmarks/bench_simulate.py [--loop seed|lagged] [--grid 10]
[--control-every 1] [--large 100]``.

``--loop seed`` (default): the seed's default model with both saturations,
0.1-0.5 Hz x R/a_bound 0.8-8. ``--loop lagged``: the same controller with a
0.3 s actuator lag, a 3-state loop (``CarFollowingModel(1, 2, 1,
accel_limits=(-5, 5), velocity_limits=(-10, 10), actuator_lag=0.3)``),
0.1-0.5 Hz x R in [2.5, 20] m.

1. The simulated frequency response of a grid x grid of (omega, R), by
   ``simulated_frequency_response(backend='fast')``, serially and with a
   2-process pool. The serial run is timed three times: before the
   python-control loop, halfway through it and after it. The loop's time is
   a sum over many minutes, so the speed of the machine at those moments
   averages out of it; the median of three fast runs spread over the same
   minutes is the matching figure (all three are printed).
2. The same points one at a time with ``backend='control'``: a loop of
   `control.input_output_response` on the loop's `nonlinear_system()`
   (LSODA, rtol = atol = 1e-9, the leader on 2048 points per period), with
   the same steady-state test (rtol 1e-5, at most 400 periods). With
   ``--control-every k`` only every k-th point (grid order) is run and the
   time is extrapolated to the grid, and the output says so.
   Accuracy: both backends' first harmonic at every point where both are
   periodic, and whether they agree on the kind of response.
3. Memory: the fast backend on a large x large grid, in a child process
   whose peak resident memory (``resource.getrusage``) is reported.
"""

import argparse
import resource
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from avsat import CarFollowingModel, simulated_frequency_response
from avsat.scenarios import ACCEL_BOUND, default_model

FREQUENCY_HZ = (0.1, 0.5)
RATIO = (0.8, 8.0)
LAGGED_AMPLITUDE = (2.5, 20.0)
CONTROL_SOLVER = {"method": "LSODA", "rtol": 1e-9, "atol": 1e-9,
                  "input_points_per_period": 2048}
LOOPS = ("seed", "lagged")


def loop_model(loop):
    if loop == "lagged":
        return CarFollowingModel(1, 2, 1, accel_limits=(-5, 5),
                                 velocity_limits=(-10, 10), actuator_lag=0.3)
    return default_model(accel=True, velocity=True)


def grid(n, loop="seed"):
    omega = 2 * np.pi * np.linspace(*FREQUENCY_HZ, n)
    if loop == "lagged":
        return omega, np.linspace(*LAGGED_AMPLITUDE, n)
    amplitude = ACCEL_BOUND * np.linspace(*RATIO, n)
    return omega, amplitude


def fast_section(model, omega, amplitude):
    print(f"## 1. fast backend, {amplitude.size} x {omega.size} grid")
    fast, serial = serial_fast_run(model, omega, amplitude)
    print(f"serial:                 {serial:8.2f} s  "
          f"({1e3 * serial / fast.complex.size:7.1f} ms/point, "
          f"{int(fast.periods.sum())} periods simulated)")
    with ProcessPoolExecutor(2) as pool:
        start = time.perf_counter()
        pooled = simulated_frequency_response(model, omega, amplitude, executor=pool)
        parallel = time.perf_counter() - start
    same = (np.array_equal(fast.complex, pooled.complex, equal_nan=True)
            and np.array_equal(fast.periods, pooled.periods))
    print(f"ProcessPoolExecutor(2): {parallel:8.2f} s  (identical to serial: {same})")
    kinds, counts = np.unique(fast.kind, return_counts=True)
    print("kinds: " + ", ".join(f"{k} {c}" for k, c in zip(kinds, counts, strict=True)))
    return fast, serial


def serial_fast_run(model, omega, amplitude):
    """The fast backend's response on the grid, serially, and its time [s]."""
    start = time.perf_counter()
    response = simulated_frequency_response(model, omega, amplitude)
    return response, time.perf_counter() - start


def timed_fast_run(model, omega, amplitude, reference):
    """Time the serial fast run again; it must repeat `reference` exactly."""
    again, elapsed = serial_fast_run(model, omega, amplitude)
    if not (np.array_equal(again.complex, reference.complex, equal_nan=True)
            and np.array_equal(again.periods, reference.periods)):
        raise RuntimeError("the fast backend did not repeat its result")
    return elapsed


def control_section(model, omega, amplitude, fast, fast_time, every):
    n_points = fast.complex.size
    flat = list(np.ndindex(fast.shape))
    chosen = flat[::every]
    label = ("all points" if every == 1 else
             f"every {every}th point ({len(chosen)} of {n_points}), EXTRAPOLATED")
    print(f"\n## 2. python-control loop, {label}")
    print("control.input_output_response on nonlinear_system(), solver "
          f"{CONTROL_SOLVER}, steady-state test as the fast backend")
    elapsed = 0.0
    worst_magnitude = worst_phase = 0.0
    compared = agree = slow_periods = 0
    fast_times = [fast_time]
    for count, (i, j) in enumerate(chosen):
        if count == len(chosen) // 2:
            fast_times.append(timed_fast_run(model, omega, amplitude, fast))
        start = time.perf_counter()
        slow = simulated_frequency_response(model, omega[j], amplitude[i],
                                            backend="control",
                                            solver_options=CONTROL_SOLVER)
        elapsed += time.perf_counter() - start
        slow_periods += int(slow.periods[0])
        agree += slow.kind[0] == fast.kind[i, j]
        if slow.converged[0] and fast.converged[i, j]:
            compared += 1
            ratio = fast.complex[i, j] / slow.complex[0]
            worst_magnitude = max(worst_magnitude, abs(abs(ratio) - 1))
            worst_phase = max(worst_phase, abs(np.angle(ratio)))
    fast_times.append(timed_fast_run(model, omega, amplitude, fast))
    total = elapsed * n_points / len(chosen)
    word = "measured" if every == 1 else "extrapolated"
    print(f"control loop: {elapsed:8.1f} s for {len(chosen)} points "
          f"({elapsed / len(chosen):.2f} s/point); grid {word}: {total:8.1f} s")
    if every > 1:
        # The subset's points need other numbers of periods than the grid's
        # average; python-control's cost goes with the periods it simulates.
        by_periods = elapsed / slow_periods * int(fast.periods.sum())
        print(f"  by periods simulated: {slow_periods} periods in the subset "
              f"({slow_periods / len(chosen):.1f} per point, the fast grid "
              f"{fast.periods.mean():.1f}): grid extrapolated {by_periods:8.1f} s, "
              f"ratio {by_periods / float(np.median(fast_times)):.1f} x")
    median = float(np.median(fast_times))
    print("fast backend (serial, whole grid, measured before, halfway through and "
          "after the loop): " + ", ".join(f"{t:.2f}" for t in fast_times)
          + f" s; median {median:.2f} s")
    print(f"ratio control / fast: {total / median:8.1f} x  (goal >= 100 x; "
          f"{total / max(fast_times):.1f} x against the slowest fast run, "
          f"{total / min(fast_times):.1f} x against the fastest)")
    print(f"same kind of response at {agree}/{len(chosen)} points; first harmonic "
          f"at the {compared} points periodic in both: max | |F_fast| / "
          f"|F_control| - 1 | = {worst_magnitude:.1e}, max |phase difference| = "
          f"{worst_phase:.1e} rad (target 1e-4)")


def large_child(n, loop):
    model = loop_model(loop)
    omega, amplitude = grid(n, loop)
    baseline = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    resp = simulated_frequency_response(model, omega, amplitude)
    elapsed = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kinds, counts = np.unique(resp.kind, return_counts=True)
    print(f"{n} x {n} = {n * n} points: {elapsed:.1f} s "
          f"({1e3 * elapsed / (n * n):.2f} ms/point); peak resident memory "
          f"{peak / 1024:.0f} MB (after imports {baseline / 1024:.0f} MB; "
          "goal <= 2048 MB)")
    print("kinds: " + ", ".join(f"{k} {c}" for k, c in zip(kinds, counts, strict=True)))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loop", choices=LOOPS, default="seed")
    parser.add_argument("--grid", type=int, default=10)
    parser.add_argument("--control-every", type=int, default=1)
    parser.add_argument("--large", type=int, default=100)
    parser.add_argument("--large-child", type=int, default=None,
                        help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.large_child:
        large_child(args.large_child, args.loop)
        return
    model = loop_model(args.loop)
    omega, amplitude = grid(args.grid, args.loop)
    print(f"# bench_simulate --loop {args.loop}: {model!r} "
          f"(states {model.view.state_labels})")
    span = (f"R {LAGGED_AMPLITUDE} m" if args.loop == "lagged"
            else f"R/a_bound {RATIO}")
    print(f"# grid {args.grid} x {args.grid}: {FREQUENCY_HZ} Hz x {span}; "
          "simulated_frequency_response defaults (rtol 1e-5, at most 400 periods)\n")
    fast, fast_time = fast_section(model, omega, amplitude)
    control_section(model, omega, amplitude, fast, fast_time, args.control_every)
    if args.large:
        print(f"\n## 3. memory: fast backend on {args.large} x {args.large}, "
              "in a child process")
        sys.stdout.flush()
        subprocess.run([sys.executable, __file__, "--large-child", str(args.large),
                        "--loop", args.loop], check=True)


if __name__ == "__main__":
    main()
