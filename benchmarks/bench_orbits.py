"""Benchmark: exact periodic orbits against simulation to steady state.

Run with ``python benchmarks/bench_orbits.py [--grid N] [--workers W]``.

1. One orbit: `avsat.periodic_orbits` (default seeds: rest and every DF
   candidate) at representative points of the seed's sensitivity grid.
   The same for a 3-state loop (the seed's default controller with a 0.3 s
   actuator lag), with the default seeds and with the rest seed alone
   (``--sections three``).
2. The sensitivity map, both saturations (0.1-0.5 Hz x R/a_bound 0-8,
   a_bound = 5 m/s^2, v~ bound 10 m/s), N x N, serial and with a process pool.
3. The same numbers by simulation with python-control's
   `input_output_response`, measured on a few points and extrapolated to the
   grid (labelled as such): the periods each point needs to settle to 1e-6
   from rest follow from its exact Floquet multiplier,
   ``log(1e-6 / |x_orbit|) / log max|mu|``; points with a neutral orbit
   (windup, ``|mu| = 1``) never settle.
4. The fast batched backend of `avsat.simulate`, when present, on the whole
   grid.
"""

import argparse
import math
import time
from concurrent.futures import ProcessPoolExecutor
from functools import partial

import control as ct
import numpy as np

from avsat import CarFollowingModel
from avsat.orbits import periodic_orbit_response, periodic_orbits
from avsat.scenarios import (
    ACCEL_BOUND,
    SENSITIVITY_FREQUENCY_HZ,
    SENSITIVITY_RATIO,
    default_model,
)

SETTLE = 1e-6
SECTIONS = ("one", "three", "grid", "python-control", "fast")
# Representative points (f [Hz], R [m]) of the sensitivity grid.
POINTS = ((0.1, 5.0), (0.3, 10.0), (0.2, 20.0), (0.3, 20.0), (0.5, 40.0), (0.1, 40.0),
          (0.1, 19.0))


def best_of(function, repeats=3):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        value = function()
        times.append(time.perf_counter() - start)
    return min(times), value


def one_orbit(model):
    print("## One orbit (periodic_orbits, default seeds), best of 3")
    print(f"{'f [Hz]':>7} {'R [m]':>6} {'orbits':>6} {'max|mu|':>8} "
          f"{'regimes (a, v)':>16} {'time [ms]':>10}")
    worst = 0.0
    for f_hz, amplitude in POINTS:
        omega = 2 * np.pi * f_hz
        periodic_orbits(model, omega, amplitude)        # build the mode tables
        elapsed, orbits = best_of(partial(periodic_orbits, model, omega, amplitude))
        worst = max(worst, elapsed)
        o = orbits[-1]
        print(f"{f_hz:7.2f} {amplitude:6.1f} {len(orbits):6d} {o.max_multiplier:8.4f} "
              f"{o.accel_regime + ', ' + o.velocity_regime:>16} {1e3 * elapsed:10.1f}")
    print(f"worst: {1e3 * worst:.1f} ms (target < 50 ms)")
    # The last row has two stable orbits: the saddle search's share.
    elapsed, _ = best_of(partial(periodic_orbits, model, omega, amplitude,
                                 saddles=False))
    print(f"last row with saddles=False: {1e3 * elapsed:.1f} ms\n")


def three_state():
    """One orbit of a 3-state loop: the seed's default controller with a
    0.3 s actuator lag, a in +-5 m/s^2, v~ in +-10 m/s."""
    model = CarFollowingModel(1, 2, 1, accel_limits=(-5, 5), velocity_limits=(-10, 10),
                              actuator_lag=0.3)
    print(f"## One orbit of a 3-state loop, {model!r}, best of 3")
    print(f"{'f [Hz]':>7} {'R [m]':>6} {'orbits':>6} {'max|mu|':>8} "
          f"{'regimes (a, v)':>16} {'default [ms]':>13} {'rest seed [ms]':>15}")
    worst = {"default": 0.0, "rest": 0.0}
    settled = dict(worst)       # over the points with a stable orbit from rest
    for f_hz, amplitude in POINTS:
        omega = 2 * np.pi * f_hz
        periodic_orbits(model, omega, amplitude)        # build the mode tables
        elapsed, orbits = best_of(partial(periodic_orbits, model, omega, amplitude))
        rest, _ = best_of(partial(periodic_orbits, model, omega, amplitude,
                                  seeds="rest"))
        worst = {"default": max(worst["default"], elapsed),
                 "rest": max(worst["rest"], rest)}
        if any(o.stable and "rest" in o.seeds for o in orbits):
            settled = {"default": max(settled["default"], elapsed),
                       "rest": max(settled["rest"], rest)}
        o = orbits[-1]
        print(f"{f_hz:7.2f} {amplitude:6.1f} {len(orbits):6d} {o.max_multiplier:8.4f} "
              f"{o.accel_regime + ', ' + o.velocity_regime:>16} {1e3 * elapsed:13.1f} "
              f"{1e3 * rest:15.1f}")
    print(f"worst: {1e3 * worst['default']:.1f} ms with the default seeds, "
          f"{1e3 * worst['rest']:.1f} ms from rest; where the orbit from rest is "
          f"stable {1e3 * settled['default']:.1f} ms and {1e3 * settled['rest']:.1f} "
          "ms (target < 50 ms). Where it is not (the lag makes the windup orbit "
          "at 0.1 Hz, 40 m unstable), the run from rest circles the orbit, and "
          "its transient hands over to Newton once it stops settling.\n")


def grid(model, n, workers):
    f_hz = np.linspace(*SENSITIVITY_FREQUENCY_HZ, n)
    amplitude = np.linspace(*SENSITIVITY_RATIO, n) * ACCEL_BOUND
    omega = 2 * np.pi * f_hz
    print(f"## Sensitivity map, both saturations, {n} x {n} = {n * n} points")
    start = time.perf_counter()
    resp = periodic_orbit_response(model, omega, amplitude)
    serial = time.perf_counter() - start
    print(f"periodic_orbit_response serial: {serial:.2f} s "
          f"({1e3 * serial / n**2:.1f} ms per point; target < 60 s)")
    if workers > 1:
        start = time.perf_counter()
        with ProcessPoolExecutor(workers) as pool:
            parallel = periodic_orbit_response(model, omega, amplitude, executor=pool)
        elapsed = time.perf_counter() - start
        same = np.array_equal(parallel.complex, resp.complex, equal_nan=True)
        print(f"periodic_orbit_response, {workers} processes: {elapsed:.2f} s "
              f"(identical to serial: {same})")
    print(f"points: {resp.converged.sum()} with a primary orbit, "
          f"{resp.marginal.sum()} neutral (windup, |mu| = 1), "
          f"{resp.multivalued.sum()} with two stable orbits, "
          f"max orbits at a point {resp.n_orbits.max()}\n")
    return resp, serial


def settle_periods(max_multiplier, distance):
    """Periods until a disturbance of size `distance` decays to SETTLE."""
    if not np.isfinite(max_multiplier) or max_multiplier >= 1 - 1e-6:
        return math.inf
    ratio = SETTLE / max(distance, SETTLE)
    return max(1.0, math.log(ratio) / math.log(max(max_multiplier, 1e-300)))


def forced_loop(model, omega):
    """The nonlinear system closed with the leader as a harmonic oscillator.

    python-control interpolates sampled inputs linearly, which alone costs
    about 1e-3 accuracy at 100 samples per period; generating the leader
    inside the system removes that error.
    """
    leader = ct.ss([[0.0, omega], [-omega, 0.0]], np.zeros((2, 0)),
                   [[1.0, 0.0], [0.0, omega]], np.zeros((2, 0)),
                   outputs=["p_lead", "v_lead"], states=["s", "c"], name="leader")
    loop = model.nonlinear_system()
    return ct.interconnect([loop, leader], inputs=[], outputs=list(loop.output_labels),
                           states=[*loop.state_labels, "s", "c"])


def python_control(model, resp, serial):
    print("## Simulation with python-control input_output_response "
          "(leader generated inside the system; solve_ivp RK45, rtol 1e-10, "
          "atol 1e-10)")
    per_period = []
    # Cost per period on 10 periods; accuracy on one full run to steady state.
    for f_hz, amplitude, full in ((0.1, 5.0, False), (0.3, 10.0, False),
                                  (0.2, 20.0, True)):
        omega = 2 * np.pi * f_hz
        (orbit,) = periodic_orbits(model, omega, amplitude)
        settle = math.ceil(settle_periods(orbit.max_multiplier,
                                          np.max(np.abs(orbit.initial_state))))
        periods = settle if full else 10
        t = np.linspace(0, periods * 2 * np.pi / omega, 20 * periods + 1)
        system = forced_loop(model, omega)
        start = time.perf_counter()
        out = ct.input_output_response(
            system, t, 0, X0=[0.0, 0.0, 0.0, amplitude],
            solve_ivp_kwargs=dict(rtol=1e-10, atol=1e-10))
        elapsed = time.perf_counter() - start
        per_period.append(elapsed / periods)
        line = (f"f = {f_hz} Hz, R = {amplitude} m: {periods} periods in "
                f"{elapsed:.2f} s ({elapsed / periods:.3f} s per period)")
        if full:
            error = np.max(np.abs(out.states[:2, -1] - orbit.initial_state))
            line += (f", the {settle} periods to settle from rest: "
                     f"max |x(end) - orbit| = {error:.1e}")
        print(line)
    cost = float(np.mean(per_period))
    needed = np.array([
        settle_periods(multiplier, np.max(np.abs(orbit.initial_state)))
        if orbit is not None else math.inf
        for multiplier, orbit in zip(resp.max_multiplier.ravel(),
                                     _primary_orbits(resp), strict=True)])
    finite = np.isfinite(needed)
    total = cost * needed[finite].sum()
    print(f"EXTRAPOLATED to the grid: {needed[finite].sum():.0f} periods for the "
          f"{finite.sum()} points that settle (to {SETTLE:g} from rest, from their "
          f"exact multipliers) x {cost:.3f} s = {total:.0f} s = {total / 3600:.1f} h "
          f"({total / serial:.0f} x the exact orbits); {(~finite).sum()} points "
          "never settle (neutral windup orbits)\n")


def _primary_orbits(resp):
    from avsat.orbits import primary_orbit

    return [primary_orbit(point) for row in resp.candidates for point in row]


def fast_backend(model, resp, serial, n):
    try:
        from avsat.simulate import simulated_frequency_response
    except ImportError:
        print("## Fast backend: avsat.simulate not available in this tree\n")
        return
    f_hz = np.linspace(*SENSITIVITY_FREQUENCY_HZ, n)
    # The simulated response needs R > 0: the R = 0 row is left out.
    amplitude = (np.linspace(*SENSITIVITY_RATIO, n) * ACCEL_BOUND)[1:]
    print("## Fast backend: simulated_frequency_response(backend='fast'), "
          f"default settings (rtol 1e-5, at most 400 periods), R > 0: {n - 1} x {n}")
    start = time.perf_counter()
    sim = simulated_frequency_response(model, 2 * np.pi * f_hz, amplitude)
    elapsed = time.perf_counter() - start
    exact, neutral = resp.complex[1:], resp.marginal[1:]
    both = sim.converged & ~neutral
    error = np.abs(sim.complex - exact)[both]
    print(f"{elapsed:.2f} s ({elapsed / serial:.1f} x the exact orbits' whole grid); "
          f"settled at {sim.converged.sum()} of {sim.converged.size} points; "
          f"max |F_sim - F_orbit| over them: "
          f"{error.max() if error.size else math.nan:.1e}; neutral orbits: "
          f"{neutral.sum()}, of which the simulation settled at "
          f"{(sim.converged & neutral).sum()}\n")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", type=int, default=41)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--sections", default=",".join(SECTIONS),
                        help=f"comma-separated, among {', '.join(SECTIONS)} "
                             "(python-control and fast need grid)")
    args = parser.parse_args()
    sections = set(args.sections.split(","))
    unknown = sections - set(SECTIONS)
    if unknown:
        parser.error(f"unknown sections {sorted(unknown)}")
    model = default_model(accel=True, velocity=True)
    print(f"# bench_orbits: {model!r}\n")
    if "one" in sections:
        one_orbit(model)
    if "three" in sections:
        three_state()
    if "grid" in sections:
        resp, serial = grid(model, args.grid, args.workers)
        if "python-control" in sections:
            python_control(model, resp, serial)
        if "fast" in sections:
            fast_backend(model, resp, serial, args.grid)


if __name__ == "__main__":
    main()
