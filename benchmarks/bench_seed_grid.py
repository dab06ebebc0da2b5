"""Benchmark: the fast backend on the seed's 10 x 10 grid, one serial run.

Run with ``python benchmarks/bench_seed_grid.py``; with ``PYTHONPATH`` set to
another checkout it times that checkout's avsat instead, so two versions can
be timed side by side, interleaved, in one shell loop (benchmarks/README.md,
"The seed benchmarks, before and after"). The grid is section 1 of
``bench_simulate.py``: both saturations, 0.1-0.5 Hz x R/a_bound 0.8-8,
default settings. The sum of |F| shows that the versions agree.
"""

import time

import numpy as np

import avsat
from avsat.scenarios import ACCEL_BOUND, default_model


def main():
    model = default_model(accel=True, velocity=True)
    omega = 2 * np.pi * np.linspace(0.1, 0.5, 10)
    amplitude = ACCEL_BOUND * np.linspace(0.8, 8.0, 10)
    start = time.perf_counter()
    resp = avsat.simulated_frequency_response(model, omega, amplitude)
    seconds = time.perf_counter() - start
    total = np.nansum(np.abs(resp.complex))
    print(f"{seconds:.2f} s  {avsat.__file__}  sum|F|={total:.15g}")


if __name__ == "__main__":
    main()
