"""Benchmark: the bias-aware balance (method='didf') against 'idf' on a grid.

Run with ``python benchmarks/bench_didf.py [--grid N] [--jerk-grid M]``.

1. `avsat.frequency_response` with ``method='idf'`` and ``method='didf'``
   side by side on the seed's sensitivity grid (0.1-0.5 Hz x R = 0-40 m,
   N x N points), for the seed's symmetric limits (where 'didf' is 'idf')
   and for three asymmetric settings. python-control has no dual-input DF,
   so the reference is avsat's own 'idf' on the same grid.
2. The zero-mean bias on N x N x 100 amplitudes (about the size of the
   balance's scan): `Saturation.zero_mean_bias` (bracketing root finder per
   call) against the tabulated-and-polished `avsat.didf.zero_mean_bias`
   used by the balance.
3. The whole 'didf' grid (`avsat.balance.candidate_lists`) with the
   bias-aware rule as shipped, and with a rule that takes the bias and gain
   from `Saturation.bias_aware_describing_function` instead.
4. Jerk-limited loops, whose DC balance couples the biases
   (`avsat.dcbalance`): 'idf' and 'didf' side by side on an M x M grid,
   points flagged incomplete, the largest relative DC residual at the
   candidates and the largest mean of the acceleration saturation's output
   (0 for symmetric jerk limits, ``tau_a b_j`` otherwise).
"""

import argparse
import time

import numpy as np

from avsat import CarFollowingModel, Saturation, frequency_response
from avsat.balance import candidate_lists
from avsat.dcbalance import coupled_biases
from avsat.didf import BIAS_AWARE, PLAIN, zero_mean_bias
from avsat.scenarios import default_model


class BracketingRule(type(BIAS_AWARE)):
    """The bias-aware rule with `Saturation`'s own bracketing bias solver."""

    def gain_and_bias(self, sat, A):
        if sat.is_symmetric:
            return PLAIN.gain_and_bias(sat, A)
        gain, bias = sat.bias_aware_describing_function(np.asarray(A, dtype=float))
        return np.asarray(gain, dtype=float), np.asarray(bias, dtype=float)


def best_of(function, repeats=3):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        value = function()
        times.append(time.perf_counter() - start)
    return min(times), value


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--grid", type=int, default=81)
    parser.add_argument("--jerk-grid", type=int, default=21)
    args = parser.parse_args()
    n = args.grid
    omega = 2 * np.pi * np.linspace(0.1, 0.5, n)
    amplitude = np.linspace(0.0, 40.0, n)
    speed = dict(speed_limits=(0, 20), equilibrium_speed=18)
    models = {
        "seed: a in +-5, v~ in +-10 (symmetric)": default_model(accel=True,
                                                                velocity=True),
        "v in [0, 20] at v_e = 18 (v~ in [-18, 2])":
            CarFollowingModel.from_speed_limits(1, 2, 1, **speed),
        "a in [-4, 1]": CarFollowingModel(1, 2, 1, accel_limits=(-4, 1)),
        "both": CarFollowingModel.from_speed_limits(1, 2, 1, accel_limits=(-4, 1),
                                                    **speed),
    }
    print(f"# bench_didf: default controller (kd=1, kv=2, tau=1); grid {n} x {n}: "
          "(0.1, 0.5) Hz x R (0, 40) m, best of 3")
    print("\n## 1. frequency_response, idf vs didf")
    print(f"{'limits':44s} {'idf [s]':>8s} {'didf [s]':>9s} {'ratio':>6s} "
          f"{'max cands':>9s} {'didf != idf':>11s}")
    for name, model in models.items():
        t_idf, idf = best_of(lambda m=model: frequency_response(m, omega, amplitude))
        t_didf, didf = best_of(lambda m=model: frequency_response(
            m, omega, amplitude, method="didf"))
        differ = int(np.sum(np.abs(didf.complex - idf.complex) > 1e-10))
        print(f"{name:44s} {t_idf:8.3f} {t_didf:9.3f} {t_didf / t_idf:6.2f} "
              f"{int(didf.n_candidates.max()):9d} {differ:11d}")
    print("\n## 2. zero-mean bias of Saturation(-18, 2) on "
          f"{n * n * 100} amplitudes in [0.1, 1000] m/s")
    sat = Saturation(-18, 2)
    amplitudes = np.geomspace(0.1, 1000, n * n * 100)
    zero_mean_bias(sat, np.array([10.0]))    # builds the per-saturation table
    t_fast, fast = best_of(lambda: zero_mean_bias(sat, amplitudes))
    t_root, root = best_of(lambda: sat.zero_mean_bias(amplitudes), repeats=1)
    t_df, _ = best_of(lambda: sat.describing_function(amplitudes))
    start = time.perf_counter()
    zero_mean_bias(Saturation(-18.5, 2.5), np.array([10.0]))   # a new table
    t_table = time.perf_counter() - start
    agree = np.max(np.abs(fast - root)[amplitudes < 1e4] / amplitudes[amplitudes < 1e4])
    print(f"Saturation.zero_mean_bias (find_root):       {t_root:7.3f} s")
    print(f"avsat.didf.zero_mean_bias (table + Newton):  {t_fast:7.3f} s  "
          f"(ratio {t_root / t_fast:.1f}; max |difference| / A = {agree:.1e})")
    print(f"  its table, built once per saturation:      {t_table:7.3f} s")
    print(f"Saturation.describing_function, for scale:   {t_df:7.3f} s")
    model = models["both"]
    grid_w, grid_r = (x.ravel() for x in np.meshgrid(omega, amplitude))
    print("\n## 3. the 'didf' grid, both limits, bias solver swapped")
    t_ship, (ship, _) = best_of(lambda: candidate_lists(model, grid_w, grid_r,
                                                        describing=BIAS_AWARE))
    t_slow, (slow, _) = best_of(lambda: candidate_lists(
        model, grid_w, grid_r, describing=BracketingRule()), repeats=1)
    worst = max(abs(a.response - b.response) for p, q in zip(ship, slow, strict=True)
                for a, b in zip(p, q, strict=True))
    print(f"table + Newton (shipped):  {t_ship:7.3f} s")
    print(f"bracketing per call:       {t_slow:7.3f} s  (ratio {t_slow / t_ship:.1f}; "
          f"max |dF| {worst:.1e})")
    coupled_loops(args.jerk_grid)


def coupled_loops(n):
    """Section 4: loops whose DC balance couples the biases (`avsat.dcbalance`)."""
    omega = 2 * np.pi * np.linspace(0.1, 0.5, n)
    amplitude = np.linspace(0.0, 40.0, n)
    print(f"\n## 4. jerk-limited loops (kd=0.8, kv=1, tau=1.2, a in [-3, 2], "
          f"tau_a = 0.5 s), grid {n} x {n}, best of 2: the coupled DC balance")
    print(f"{'jerk limits':16s} {'idf [s]':>8s} {'didf [s]':>9s} {'ratio':>6s} "
          f"{'incomplete':>10s} {'max DC residual':>15s} {'max |mean sat_a|':>16s}")
    for limits in ((-2.0, 2.0), (-4.0, 1.5), (-1.5, 4.0)):
        model = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
                                  actuator_lag=0.5, jerk_limits=limits)
        t_idf, _ = best_of(lambda m=model: frequency_response(m, omega, amplitude),
                           repeats=2)
        t_didf, didf = best_of(lambda m=model: frequency_response(
            m, omega, amplitude, method="didf"), repeats=2)
        cands = [c for row in didf.candidates for point in row for c in point]
        biases = np.array([c.input_biases for c in cands])
        sizes = np.array([c.input_amplitudes for c in cands])
        solution = coupled_biases(model.view).solve(sizes)
        drift = np.abs(solution.biases - biases).max()
        means = np.abs(solution.output_means[:, 0]).max()
        print(f"{limits!s:16s} {t_idf:8.3f} {t_didf:9.3f} {t_didf / t_idf:6.2f} "
              f"{int(didf.incomplete.sum()):10d} "
              f"{solution.residual.max():15.1e} {means:16.3f}"
              f"   (biases re-solved: max diff {drift:.1e})")


if __name__ == "__main__":
    main()
