"""Benchmark: `avsat.limit_cycles` on chain loops and on loops that are not.

Run with ``python benchmarks/bench_limit_cycles.py [--repeats N]``.

1. Chain loops (the seed's): the chain's one-equation solver against the
   general m-dimensional solver (``method='general'``), interleaved, best of
   N; the cycles they find and their largest relative difference.
2. Loops that are not chains (the jerk-limited loop with actuation delay,
   with and without a speed limit): the general solver, best of N, and the
   cycles found. python-control's `describing_function_response` handles one
   nonlinearity in a SISO loop only, so there is no reference for these.
"""

import argparse
import os
import time

import numpy as np

from avsat import CarFollowingModel, limit_cycles
from avsat.scenarios import default_model, misjudged_model


def timed(function):
    start = time.perf_counter()
    out = function()
    return time.perf_counter() - start, out


def describe(cycles):
    return "; ".join(
        f"w={c.omega:.4f} B=({', '.join(f'{b:.3f}' for b in c.input_amplitudes)}) "
        f"{'stable' if c.stable else 'unstable'}" for c in cycles) or "none"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"# bench_limit_cycles: best of {args.repeats}; cpu_count={os.cpu_count()}, "
          f"load {os.getloadavg()[0]:.1f}")
    print("\n## 1. chain loops: chain solver vs general solver (interleaved)")
    print(f"{'loop':52s} {'chain [s]':>10s} {'general [s]':>12s} {'max rel diff':>13s}")
    chains = {
        "default accel, delay 1.2 s": default_model(accel=True, actuation_delay=1.2),
        "default accel+speed, delay 1.2 s": default_model(
            accel=True, velocity=True, actuation_delay=1.2),
        "misjudged truck, delay 0.7 s": misjudged_model(actuation_delay=0.7),
    }
    for name, model in chains.items():
        best_chain = best_general = np.inf
        for _ in range(args.repeats):
            t, chain = timed(lambda m=model: limit_cycles(m))
            best_chain = min(best_chain, t)
            t, general = timed(lambda m=model: limit_cycles(m, method="general"))
            best_general = min(best_general, t)
        diff = max(np.max(np.abs(np.array([a.omega, *a.input_amplitudes])
                                 / np.array([b.omega, *b.input_amplitudes]) - 1))
                   for a, b in zip(chain, general, strict=True))
        print(f"{name:52s} {best_chain:10.3f} {best_general:12.3f} {diff:13.1e}")
        print(f"    {describe(chain)}")
    print("\n## 2. loops that are not chains: general solver")
    jerk = dict(accel_limits=(-3, 2), actuator_lag=0.5, jerk_limits=(-2, 2))
    loops = {
        "jerk loop, no delay": CarFollowingModel(0.8, 1.0, 1.2, **jerk),
        "jerk loop, delay 0.5 s": CarFollowingModel(0.8, 1.0, 1.2, **jerk,
                                                    actuation_delay=0.5),
        "jerk loop, delay 1.0 s": CarFollowingModel(0.8, 1.0, 1.2, **jerk,
                                                    actuation_delay=1.0),
        "jerk + speed limit (3 saturations), delay 0.5 s": CarFollowingModel(
            0.8, 1.0, 1.2, accel_limits=(-3, 2), velocity_limits=(-6, 4),
            actuator_lag=0.5, jerk_limits=(-3, 3), actuation_delay=0.5),
    }
    print(f"{'loop':52s} {'best [s]':>10s}")
    for name, model in loops.items():
        best = np.inf
        for _ in range(args.repeats):
            t, cycles = timed(lambda m=model: limit_cycles(m))
            best = min(best, t)
        print(f"{name:52s} {best:10.3f}")
        print(f"    {describe(cycles)}")


if __name__ == "__main__":
    main()
