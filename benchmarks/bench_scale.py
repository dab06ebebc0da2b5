"""Sweeps at scale: a 200 x 200 simulated map, serial against 2 processes.

The map is `avsat.simulate.simulated_frequency_response` (fast backend, every
point simulated from rest to its periodic steady state: rtol 1e-5, at most 400
periods) of the seed's default model with both saturations, on the seed's
sensitivity range 0.1-0.5 Hz x R/a_bound in (0, 8] (R up to 40 m). It runs
serially, then on a `ProcessPoolExecutor(2)`, and, if dask is installed, on a
`dask.distributed.LocalCluster` of 2 worker processes; the script checks that
the three results are identical. python-control's own route (backend
'control', `control.input_output_response` point by point) is timed on a few
points and extrapolated to the grid.

A second section times a platoon sweep (scenario (b), ten trucks, 49
frequencies, simulated) serially and on 2 processes.

Usage: ``python benchmarks/bench_scale.py [--size N] [--control-points K]``
"""

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from avsat.scenarios import ACCEL_BOUND, default_model, string_unstable_platoon
from avsat.simulate import simulated_frequency_response


def _same(a, b):
    arrays = ["complex", "converged", *a.extra]
    return all(np.array_equal(np.asarray(getattr(a, n)), np.asarray(getattr(b, n)),
                              equal_nan=np.asarray(getattr(a, n)).dtype.kind in "fc")
               for n in arrays)


def _timed(function):
    start = time.perf_counter()
    result = function()
    return result, time.perf_counter() - start


def simulated_map(size, control_points):
    model = default_model(accel=True, velocity=True)
    omega = 2 * np.pi * np.linspace(0.1, 0.5, size)
    amplitude = ACCEL_BOUND * np.linspace(0, 8, size + 1)[1:]
    print(f"# bench_scale: {model!r}")
    print(f"# {size} x {size} simulated map: 0.1-0.5 Hz x R in (0, 40] m, fast "
          f"backend, rtol 1e-5, max 400 periods; cpu_count={os.cpu_count()}")
    print(f"\n## 1. simulated_frequency_response on {size * size} points")
    serial, t_serial = _timed(lambda: simulated_frequency_response(model, omega,
                                                                   amplitude))
    periods = serial.periods
    print(f"serial:                                         {t_serial:7.1f} s  "
          f"({1e3 * t_serial / serial.complex.size:.2f} ms/point)")
    print(f"points converged {serial.converged.mean():.2%}; periods simulated: mean "
          f"{periods.mean():.1f}, max {periods.max()}; kinds: "
          + ", ".join(f"{k} {int(np.sum(serial.kind == k))}"
                      for k in np.unique(serial.kind)))
    half = -(-size * size // 2)
    eighth = -(-size * size // 8)
    with ProcessPoolExecutor(2) as pool:
        pooled, t_pool = _timed(lambda: simulated_frequency_response(
            model, omega, amplitude, executor=pool))
        print(f"ProcessPoolExecutor(2), default (one chunk per worker): "
              f"{t_pool:7.1f} s  ratio serial/pool {t_serial / t_pool:.2f}  "
              f"(identical result: {_same(serial, pooled)})")
        pooled, t_pool = _timed(lambda: simulated_frequency_response(
            model, omega, amplitude, executor=pool, chunk_size=eighth))
        print(f"ProcessPoolExecutor(2), 8 chunks of {eighth}:            "
              f"{t_pool:7.1f} s  ratio serial/pool {t_serial / t_pool:.2f}  "
              f"(identical result: {_same(serial, pooled)})")
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        print("dask.distributed not installed: LocalCluster skipped")
    else:
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          dashboard_address=":0") as cluster, Client(cluster) as client:
            executor = client.get_executor()
            on_dask, t_dask = _timed(lambda: simulated_frequency_response(
                model, omega, amplitude, executor=executor, chunk_size=half))
        print(f"dask LocalCluster(2 procs), 2 chunks of {half}:  "
              f"{t_dask:7.1f} s  ratio serial/dask {t_serial / t_dask:.2f}  "
              f"(identical result: {_same(serial, on_dask)})")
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
    print(f"\n## 2. python-control route (backend='control', input_output_response), "
          f"{control_points} points, <= 60 periods each")
    print(f"per point {t_control:.2f} s; extrapolated to the grid "
          f"{grid_control / 3600:.1f} h; ratio to the serial fast map "
          f"{grid_control / t_serial:.0f}")
    if agree:
        print(f"relative difference of F where both converged: max {max(agree):.1e} "
              f"({len(agree)} points)")


def platoon_sweep():
    platoon, omega, amplitude = string_unstable_platoon()
    options = dict(method="simulation", steps_per_period=64, rtol=1e-4, max_periods=100)
    print(f"\n## 3. platoon sweep: scenario (b), {platoon.n_vehicles} trucks, "
          f"{omega.size} frequencies, simulated (64 steps/period, rtol 1e-4, "
          "<= 100 periods)")
    serial, t_serial = _timed(lambda: platoon.amplitude_profile(omega, amplitude,
                                                                **options))
    print(f"serial:                 {t_serial:7.1f} s  (converged: "
          f"{serial.converged.mean():.1%} of vehicle-frequency pairs)")
    with ProcessPoolExecutor(2) as pool:
        pooled, t_pool = _timed(lambda: platoon.amplitude_profile(
            omega, amplitude, executor=pool, **options))
    same = np.array_equal(serial.amplitude, pooled.amplitude, equal_nan=True)
    print(f"ProcessPoolExecutor(2): {t_pool:7.1f} s  ratio serial/pool "
          f"{t_serial / t_pool:.2f}  (one chunk per worker; identical result: {same})")
    _, t_cascade = _timed(lambda: platoon.amplitude_profile(omega, amplitude))
    print(f"IDF cascade, serial:    {t_cascade:7.2f} s")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=200)
    parser.add_argument("--control-points", type=int, default=4)
    parser.add_argument("--skip-platoon", action="store_true")
    args = parser.parse_args()
    if args.size < 2 or args.control_points < 1:
        parser.error("need --size >= 2 and --control-points >= 1")
    simulated_map(args.size, args.control_points)
    if not args.skip_platoon:
        platoon_sweep()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
