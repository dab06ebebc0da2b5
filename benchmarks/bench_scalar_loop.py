"""Benchmark: the scalar `oscillation_candidates` loop of two checkouts, interleaved.

Run with ``python benchmarks/bench_scalar_loop.py OTHER [--repeats N]``,
OTHER the path of another checkout (e.g. the pre-redesign commit). Both
versions of avsat are imported into one process (their modules swapped in
``sys.modules`` before each batch), and batches of the same points alternate
between them, so that a loaded machine slows both alike. Each batch calls
``oscillation_candidates`` point by point on the seed's model (both
saturations) on two point sets: the sensitivity grid's range of
`bench_balance.py` (0.1-0.5 Hz x R 0-40 m) and a low-frequency range
(0.02-0.12 Hz x R 1-40 m), 9 x 9 points each. CPU time per point
(``time.process_time``) is reported, min and median over the batches, with
the median of the per-pair ratios, and the largest relative difference of
the roots B_a between the versions. ``--grid`` adds the same comparison for
the vectorised `frequency_response` on the 81 x 81 grid of
`bench_balance.py` (one call per batch).
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

POINT_SETS = {"0.1-0.5 Hz x R 0-40 m": ((0.1, 0.5), (0.0, 40.0)),
              "0.02-0.12 Hz x R 1-40 m": ((0.02, 0.12), (1.0, 40.0))}


def load(path):
    """Import avsat from `path`; its modules, removed from ``sys.modules``."""
    for name in [k for k in sys.modules if k == "avsat" or k.startswith("avsat.")]:
        del sys.modules[name]
    sys.path.insert(0, str(path))
    try:
        import avsat
        import avsat.balance
        import avsat.scenarios
        import avsat.stability  # noqa: F401
    finally:
        sys.path.remove(str(path))
    return {k: v for k, v in sys.modules.items()
            if k == "avsat" or k.startswith("avsat.")}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("other", help="path of the checkout to compare with")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--grid", action="store_true",
                        help="also time frequency_response on the 81 x 81 grid")
    args = parser.parse_args()
    here = Path(__file__).resolve().parents[1]
    versions = {"this": load(here), "other": load(Path(args.other).resolve())}
    print(f"# bench_scalar_loop: this={here} other={Path(args.other).resolve()}")
    for label, ((f_lo, f_hi), (r_lo, r_hi)) in POINT_SETS.items():
        points = [(w, r) for r in np.linspace(r_lo, r_hi, 9)
                  for w in 2 * np.pi * np.linspace(f_lo, f_hi, 9)]
        runs = {}
        for name, modules in versions.items():
            sys.modules.update(modules)
            model = modules["avsat.scenarios"].default_model(accel=True,
                                                             velocity=True)
            solve = modules["avsat"].oscillation_candidates
            solve(model, *points[0])                       # warm-up (caches)
            runs[name] = (solve, model, modules)
        times = {name: [] for name in runs}
        roots = {}
        for _ in range(args.repeats):
            for name, (solve, model, modules) in runs.items():
                sys.modules.update(modules)
                start = time.process_time()
                out = [solve(model, w, r) for w, r in points]
                times[name].append((time.process_time() - start) / len(points))
                roots[name] = [[c.accel_amplitude for c in point] for point in out]
        this, other = np.array(times["this"]), np.array(times["other"])
        worst = max(abs(a - b) / max(abs(b), 1e-300)
                    for x, y in zip(roots["this"], roots["other"], strict=True)
                    for a, b in zip(x, y, strict=True))
        print(f"\n## {label}, {len(points)} points, {args.repeats} batches each")
        print(f"this:  min {1e6 * this.min():7.0f} us/point, median "
              f"{1e6 * np.median(this):7.0f}")
        print(f"other: min {1e6 * other.min():7.0f} us/point, median "
              f"{1e6 * np.median(other):7.0f}")
        print(f"this / other: {this.min() / other.min():.3f} (min over min), "
              f"{np.median(this / other):.3f} (median of pairs); max relative "
              f"difference of B_a {worst:.1e}")
    if args.grid:
        grid_comparison(versions, args.repeats)


def grid_comparison(versions, repeats):
    """`frequency_response` (IDF) on the 81 x 81 grid, batches alternated."""
    runs = {}
    for name, modules in versions.items():
        sys.modules.update(modules)
        scenarios = modules["avsat.scenarios"]
        model = scenarios.default_model(accel=True, velocity=True)
        omega = 2 * np.pi * np.linspace(*scenarios.SENSITIVITY_FREQUENCY_HZ, 81)
        amplitude = scenarios.ACCEL_BOUND * np.linspace(
            *scenarios.SENSITIVITY_RATIO, 81)
        response = modules["avsat"].frequency_response
        response(model, omega, amplitude)                  # warm-up (caches)
        runs[name] = (response, model, omega, amplitude, modules)
    times = {name: [] for name in runs}
    for _ in range(repeats):
        for name, (response, model, omega, amplitude, modules) in runs.items():
            sys.modules.update(modules)
            start = time.process_time()
            response(model, omega, amplitude)
            times[name].append(time.process_time() - start)
    this, other = np.array(times["this"]), np.array(times["other"])
    print(f"\n## frequency_response (IDF), 81 x 81 grid, {repeats} batches each")
    print(f"this:  min {this.min():.3f} s, median {np.median(this):.3f}")
    print(f"other: min {other.min():.3f} s, median {np.median(other):.3f}")
    print(f"this / other: {this.min() / other.min():.3f} (min over min), "
          f"{np.median(this / other):.3f} (median of pairs)")


if __name__ == "__main__":
    main()
