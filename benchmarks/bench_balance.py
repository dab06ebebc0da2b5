"""Benchmark: the vectorised harmonic balance on the seed's sensitivity grid.

Run with ``python benchmarks/bench_balance.py [--grid N] [--subset K]
[--loop seed|lagged]``; ``--loop lagged`` runs the same on the seed's
controller with a 0.3 s actuator lag (three states, two saturations: the
general chain path of the balance, read off the loop's view).

1. `avsat.frequency_response` (``method='idf'``: every candidate of the
   harmonic balance plus its incremental-DF verdict) with both saturations
   on the seed's sensitivity grid, 0.1-0.5 Hz x R/a_bound 0-8 (a_bound =
   5 m/s^2, v~ bound 10 m/s), N x N points, serial and with a process pool.
2. Side by side, in the same run, the point-by-point way with python-control:
   the seed's Section 4.2.4 procedure (sweep initial brackets over
   ``[0, B_max]``, refine with Brent) with N from `control.describing_function`,
   at every K-th amplitude row (measured per point, extrapolated to the grid
   and labelled so), and avsat's own scalar `oscillation_candidates` in a
   Python loop on the same points. The roots are compared.
3. The linear method against `control.frequency_response` of the same
   transfer function, one call per amplitude row.
"""

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor

import control as ct
import numpy as np
from scipy.optimize import brentq

from avsat import frequency_response, oscillation_candidates
from avsat.balance import _root_range
from avsat.scenarios import (
    ACCEL_BOUND,
    SENSITIVITY_FREQUENCY_HZ,
    SENSITIVITY_RATIO,
    default_model,
)


def best_of(function, repeats=3):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        value = function()
        times.append(time.perf_counter() - start)
    return min(times), value


def _chain_terms(model, omega):
    """``(c, |Q|, |g_va|)``: loop gain, forcing per unit R and the transfer from
    the acceleration saturation's output to the speed saturation's input, read
    off the loop's view (for the seed ``c = k1/w^2 - j k3/w``, ``Q = k1 + j w
    k2``, ``g_va = 1/(j w)``)."""
    view = model.view
    G = view.frequency_matrices([omega])
    a, v = view.roles["accel"], view.roles["velocity"]
    W = view.leader_vector(G.s)[0]
    return (G.yu[0, a, v] * G.yu[0, v, a], abs(G.yw[0, a] @ W),
            abs(G.yu[0, v, a]))


def pycontrol_roots(model, omega, amplitude, n_sweep=200):
    """Seed Section 4.2.4 with python-control's DF: sweep brackets, then Brent."""
    c, q, g_va = _chain_terms(model, omega)
    forcing = amplitude * q
    if forcing == 0:
        return [0.0]
    sat_a, sat_v = model.accel_saturation, model.velocity_saturation

    def g(b):
        b = np.atleast_1d(b)
        n_a = ct.describing_function(sat_a, b).real
        n_v = ct.describing_function(sat_v, b * n_a * g_va).real
        out = b * np.abs(1 - n_a * n_v * c) - forcing
        return out if out.size > 1 else float(out[0])

    _, upper, _ = _root_range(model, np.array([omega]), np.array([forcing]),
                              np.array([c]))
    sweep = np.linspace(1e-9, 1.000001 * float(upper[0]), n_sweep)
    values = g(sweep)
    return [brentq(g, sweep[i], sweep[i + 1], xtol=1e-14, rtol=1e-14)
            for i in np.flatnonzero(values[:-1] * values[1:] < 0)]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", type=int, default=81)
    parser.add_argument("--subset", type=int, default=10,
                        help="point-by-point baselines on every K-th amplitude row")
    parser.add_argument("--loop", choices=("seed", "lagged"), default="seed",
                        help="the seed's default model, or the same with a 0.3 s "
                             "actuator lag (goal: 81 x 81 under 3 s)")
    args = parser.parse_args()
    n = args.grid
    model = default_model(accel=True, velocity=True,
                          actuator_lag=0.3 if args.loop == "lagged" else 0.0)
    omega = 2 * np.pi * np.linspace(*SENSITIVITY_FREQUENCY_HZ, n)
    amplitude = ACCEL_BOUND * np.linspace(*SENSITIVITY_RATIO, n)
    print(f"# bench_balance: {model!r}")
    print(f"# grid {n} x {n}: {SENSITIVITY_FREQUENCY_HZ} Hz x R/a_bound "
          f"{SENSITIVITY_RATIO}; cpu_count={os.cpu_count()}")

    frequency_response(model, omega, amplitude)  # warm-up (imports, caches)
    serial, resp = best_of(lambda: frequency_response(model, omega, amplitude))
    with ProcessPoolExecutor(2) as pool:
        frequency_response(model, omega, amplitude[:4], executor=pool)  # spawn
        pooled, resp_pool = best_of(
            lambda: frequency_response(model, omega, amplitude, executor=pool))
    assert np.array_equal(resp.complex, resp_pool.complex, equal_nan=True)
    points = n * n
    print("\n## 1. avsat.frequency_response(method='idf'), both saturations, best of 3")
    print(f"serial:                  {serial:8.3f} s  ({1e6 * serial / points:7.1f} "
          f"us/point)")
    print(f"ProcessPoolExecutor(2):  {pooled:8.3f} s  (identical result)")
    print(f"candidates per point: max {resp.n_candidates.max()}, "
          f"multivalued points {int(resp.multivalued.sum())}, "
          f"no stable {int(resp.no_stable.sum())}, saturated "
          f"{int(resp.saturated.sum())}/{points}")

    rows = np.arange(0, n, args.subset)
    sub_w, sub_r = np.meshgrid(omega, amplitude[rows])
    sub_w, sub_r = sub_w.ravel(), sub_r.ravel()
    start = time.perf_counter()
    baseline = [pycontrol_roots(model, w, r) for w, r in zip(sub_w, sub_r, strict=True)]
    t_pc = (time.perf_counter() - start) / sub_w.size
    start = time.perf_counter()
    scalar = [oscillation_candidates(model, w, r)
              for w, r in zip(sub_w, sub_r, strict=True)]
    t_scalar = (time.perf_counter() - start) / sub_w.size
    ours = [[c.accel_amplitude for c in point] for point in scalar]
    same_count = sum(len(a) == len(b) for a, b in zip(ours, baseline, strict=True))
    worst = max((abs(x - y) / max(abs(y), 1e-300)
                 for a, b in zip(ours, baseline, strict=True) if len(a) == len(b)
                 for x, y in zip(a, b, strict=True)), default=0.0)
    grid_scalar = [[c.accel_amplitude for c in resp.candidates[i][j]]
                   for i in rows for j in range(n)]
    assert grid_scalar == ours, "grid and scalar paths must agree exactly"
    print(f"\n## 2. point by point, on {sub_w.size} points (every {args.subset}th "
          "amplitude row), extrapolated to the grid")
    print(f"{'method':<52} {'us/point':>9} {'grid [s]':>9} {'ratio':>7}")
    ours_pp = serial / points
    for label, per_point in (
            ("seed 4.2.4 sweep + Brent, control.describing_function", t_pc),
            ("avsat.oscillation_candidates in a Python loop", t_scalar),
            ("avsat.frequency_response (vectorised grid, measured)", ours_pp)):
        print(f"{label:<52} {1e6 * per_point:9.1f} {per_point * points:9.2f} "
              f"{per_point / ours_pp:7.1f}")
    print(f"same number of roots at {same_count}/{sub_w.size} points; "
          f"max relative difference of B_a there {worst:.1e}; the grid path equals "
          "the scalar path exactly")

    tf = model.transfer_function()
    t_ct, _ = best_of(lambda: [ct.frequency_response(tf, omega) for _ in amplitude])
    t_lin, _ = best_of(lambda: frequency_response(model, omega, amplitude,
                                                  method="linear"))
    print("\n## 3. linear method on the grid, best of 3")
    print(f"control.frequency_response per amplitude row: {t_ct:8.4f} s")
    print(f"avsat.frequency_response(method='linear'):    {t_lin:8.4f} s  "
          f"(ratio {t_ct / t_lin:.1f})")


if __name__ == "__main__":
    main()
