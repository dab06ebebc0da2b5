"""Steady-state accuracy of the default fast backend on random seed-model points.

Each point is a seed model (kd, kv, time gap in [0.3, 2]; acceleration
limits -U(1, 5), U(1, 5) m/s^2; speed limits -U(1, 6), U(1, 6) m/s on 40 %
of them) under a leader at a random frequency and amplitude. The default
fast backend (256 steps per period or more, `avsat.fastsim.steps_per_period`)
is run from rest to its steady state at rtol 1e-10 (1500 periods at most),
and its F compared with two references: the exact periodic orbit reached
from rest (`avsat.periodic_orbits`, tol 1e-11) and the fast backend at 8
times the steps (and max_step / 8), started on the default run's steady
state. Points that do not settle are left out.

Usage: ``python benchmarks/bench_accuracy.py [--points 30] [--seed S]
[--low]`` (``--low``: 0.02-0.15 Hz log-uniform, R in [15, 60] m, where the
errors are largest; default 0.01-0.5 Hz, R log-uniform in [1, 60] m).
"""

import argparse
import json

import numpy as np

import avsat
from avsat.fastsim import default_max_step, steps_per_period


def point(rng, low):
    kd, kv, tau = rng.uniform(0.3, 2.0, 3)
    lo, hi = -rng.uniform(1.0, 5.0), rng.uniform(1.0, 5.0)
    use_v = rng.random() < 0.4
    vl = (-rng.uniform(1.0, 6.0), rng.uniform(1.0, 6.0)) if use_v else (-np.inf,
                                                                        np.inf)
    if low:
        f = float(np.exp(rng.uniform(np.log(0.02), np.log(0.15))))
        R = float(rng.uniform(15.0, 60.0))
    else:
        f = rng.uniform(0.01, 0.5)
        R = float(np.exp(rng.uniform(np.log(1.0), np.log(60.0))))
    model = avsat.CarFollowingModel(kd, kv, tau, accel_limits=(lo, hi),
                                    velocity_limits=vl)
    return model, 2 * np.pi * f, R


def errors(model, w, R):
    n = int(steps_per_period(model, [w])[0])
    fast = avsat.simulated_frequency_response(model, [w], R, rtol=1e-10,
                                              max_periods=1500)
    if not fast.converged[0]:
        return str(fast.kind[0]), np.nan, np.nan, np.nan
    ref8 = avsat.simulated_frequency_response(
        model, [w], R, steps_per_period=8 * n, max_step=default_max_step(model) / 8,
        rtol=1e-10, max_periods=300, initial_state=fast.final_state)
    orbit = avsat.primary_orbit(avsat.periodic_orbits(model, w, R, seeds="rest"))
    exact = orbit.response if orbit is not None and orbit.stable else np.nan
    F, F8 = complex(fast.complex[0]), complex(ref8.complex[0])
    return "periodic", abs(F - F8), abs(F - exact), abs(F8 - exact)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--points", type=int, default=30)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--low", action="store_true")
    args = parser.parse_args()
    seed = args.seed if args.seed is not None else (20250614 if args.low
                                                    else 20250613)
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(args.points):
        model, w, R = point(rng, args.low)
        kind, err8, err_exact, ref = errors(model, w, R)
        rows.append((err8, err_exact, ref))
        print(json.dumps(dict(model=repr(model), f=w / (2 * np.pi), R=R, kind=kind,
                              err8=err8, err_exact=err_exact, ref8_vs_exact=ref)),
              flush=True)
    e8, ee, ref = (np.array(x) for x in zip(*rows, strict=True))
    print(f"# {int(np.isfinite(e8).sum())} of {len(rows)} points settled")
    print(f"# max |F - F_8x| = {np.nanmax(e8):.2g} (median {np.nanmedian(e8):.2g}); "
          f"max |F - F_exact| = {np.nanmax(ee):.2g}; references agree to "
          f"{np.nanmax(ref):.2g}")


if __name__ == "__main__":
    main()
