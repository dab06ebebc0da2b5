"""Work budgets: estimate a computation before running it, refuse past a budget.

A call that would run for hours or fill the memory is refused at once with a
`ValueError` that names what drives the work and gives the estimate; a
keyword raises the budget for those who mean it (``max_steps=`` for the
simulators, ``max_points=`` for the grids). The budgets are module
constants, chosen so that every test, notebook, benchmark and ``avsat
reproduce`` stays well within them:

`MAX_STEPS` (1e10 integration steps)
    The simulators (`avsat.simulate_sinusoid`,
    `avsat.simulated_frequency_response`, `avsat.frequency_sweep`). A case
    takes ``N`` steps per period (`avsat.fastsim.steps_per_period`: at
    least 256, at most ``max_step`` long, five per shortest delay) for the
    periods it may simulate (all of ``max_periods`` for a steady state that
    never settles: the estimate is the worst case). The cases of one batch
    step together, and numpy's overhead per step makes a step of one case
    cost about as much as a step of `BATCH_FLOOR` cases (measured: 15 to
    50 us per step for one case, 0.07 to 0.15 us per case and step for
    batches of 1000 to 10000), so a batch counts at least that many cases.
    The control backend runs one case at a time through scipy; a case
    counts ``max(64, T / max_step, 5 T / delay)`` steps per period (the
    fast backend's rule with its floor of 64 samples, and the loop's
    fastest mode bounding the step as for the fast backend: a stiff mode
    stalls the solver at its tolerances too), each at the cost of
    `CONTROL_STEP_COST` fast case-steps. The largest estimate in the
    project is the 200 x 200 map of ``benchmarks/bench_scale.py``, 4.1e9
    (its real run settles long before 400 periods); at 1e10 a batch of
    one case may run about 4e7 steps (half an hour at worst).
`MAX_GRID_POINTS` (200 000 IDF points)
    The describing-function and exact-orbit grids (`avsat.frequency_response`,
    `avsat.periodic_orbit_response`): points ``n_amplitude x n_omega``, each
    weighed by its cost relative to an IDF point (`GRID_POINT_COST`:
    measured about 0.3 ms and 40 kB of peak memory per IDF point, 10 to 20
    us and 1 kB per linear point, 10 ms per exact-orbit point). The largest
    grids in the project are the 81 x 81 IDF map of ``avsat reproduce``
    (6561) and its 41 x 41 exact-orbit map (54 000 weighed).

The estimate is made in one place, `simulation_work` and `grid_work`, for
every entry point.

Examples
--------
>>> import numpy as np
>>> from avsat.scenarios import default_model
>>> model = default_model(accel=True)
>>> work = simulation_work(model, np.array([1e-4]), 10.0, backend='fast')
>>> f"{work.estimate:.2g}"
'2.3e+09'
>>> try:
...     check_grid(10**4 * 10**3, 'idf', max_points=None)
... except ValueError as error:
...     print(error)         # doctest: +NORMALIZE_WHITESPACE
a grid of 10000000 points needs ~3e+03 s and ~4e+11 B of memory with
method='idf' (budget 2e+05 IDF points, weighed 1 each); pass max_points= to
raise it
"""

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["BATCH_FLOOR", "BUFFER_SLOT_COST", "CONTROL_STEP_COST", "GRID_POINT_BYTES",
           "GRID_POINT_COST",
           "MAX_GRID_POINTS", "MAX_STEPS", "SimulationWork", "check_grid",
           "check_steps", "grid_work", "resolve_budget", "simulation_work"]

#: Budget of integration steps of one simulator call (see the module notes).
MAX_STEPS = 1e10
#: Budget of one grid, in IDF-point equivalents (see the module notes).
MAX_GRID_POINTS = 200_000
#: A batch of the fast backend counts at least this many cases per step.
BATCH_FLOOR = 256
#: One slot of a delay's history buffer (8 B), in fast case-steps.
BUFFER_SLOT_COST = 16
#: One control-backend step, in fast case-steps.
CONTROL_STEP_COST = 256
#: Least samples per period of the control backend (``max_step = T / 64``).
CONTROL_STEPS_PER_PERIOD = 64
#: Cost of a grid point relative to an IDF point, per method.
GRID_POINT_COST = {"linear": 1 / 32, "df_approx": 1 / 32, "idf": 1.0, "didf": 1.0,
                   "orbit": 32.0}
#: Peak memory of a grid point [B], per method (measured, rounded up).
GRID_POINT_BYTES = {"linear": 1e3, "df_approx": 1e3, "idf": 4e4, "didf": 4e4,
                    "orbit": 2e4}
#: Seconds per IDF point (measured on the project's 2-core machine, serial).
_SECONDS_PER_IDF_POINT = 3e-4


def resolve_budget(value, default, name):
    """The budget to use: `default` for None, else a number > 0 (inf allowed)."""
    if value is None:
        return float(default)
    if isinstance(value, bool) or not isinstance(
            value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number > 0 or None, got {value!r}")
    value = float(value)
    if not value > 0:       # NaN too
        raise ValueError(f"{name} must be > 0 (math.inf for no budget), got {value!r}")
    return value


@dataclass(frozen=True)
class SimulationWork:
    """The estimate of a simulator call and what drives it.

    Attributes
    ----------
    estimate : float
        Integration steps, weighed as in the module notes.
    driver : str
        The parameter behind the costliest case, in words.
    """

    estimate: float
    driver: str


def _step_terms(model, omega, options, backend):
    """Per case: steps per period N and its three terms (floor, step, delay)."""
    from .delayline import DELAY_STEPS
    from .fastsim import DEFAULT_STEPS_PER_PERIOD, default_max_step, steps_per_period

    omega = np.asarray(omega, dtype=float)
    period = 2 * np.pi / omega
    user_step = options.get("max_step")
    step = default_max_step(model) if user_step is None else float(user_step)
    delays = model.view.delays
    shortest = float(delays.min()) if delays.size else math.inf
    floor = ((options.get("steps_per_period") or DEFAULT_STEPS_PER_PERIOD)
             if backend == "fast" else CONTROL_STEPS_PER_PERIOD)
    with np.errstate(over="ignore"):
        count = np.maximum(floor, np.ceil(period / step - 1e-9))
        if delays.size:
            count = np.maximum(count, np.ceil(DELAY_STEPS * period / shortest))
    if backend == "fast":
        # the integrator's own count where it fits its integers (beyond,
        # the run is refused anyway, and the float is estimate enough)
        fits = count < 2.0**52
        count[fits] = steps_per_period(model, omega[fits], minimum=floor,
                                       max_step=user_step)
    terms = {"floor": np.full(omega.shape, float(floor)),
             "step": period / step,
             "delay": (DELAY_STEPS * period / shortest if delays.size
                       else np.zeros(omega.shape))}
    return count, terms, step, user_step is not None, shortest


def simulation_work(model, omega, periods, *, backend, options=None, groups=None,
                    periods_name="max_periods"):
    """Integration steps a simulator call needs at most, and what drives them.

    Parameters
    ----------
    model : SaturatedLoop
    omega : ndarray
        Frequency of every case [rad/s], flat.
    periods : float or ndarray
        Periods each case may simulate (per case or one for all).
    backend : {'fast', 'control'}
    options : dict, optional
        ``steps_per_period`` and ``max_step`` as the simulators take them.
    groups : ndarray of int, optional
        Fast backend: which cases step together; by default the cases of
        equal steps per period (a frequency sweep steps one frequency at a
        time: its groups are the frequencies).
    periods_name : str, optional
        The parameter that sets `periods`, for the message.

    Returns
    -------
    SimulationWork
    """
    options = options or {}
    omega = np.asarray(omega, dtype=float).ravel()
    periods = np.broadcast_to(np.asarray(periods, dtype=float), omega.shape)
    count, terms, step, user_step, shortest = _step_terms(model, omega, options,
                                                          backend)
    case_steps = count * periods
    if backend == "fast":
        keys = count if groups is None else np.asarray(groups).ravel()
        _, inverse, sizes = np.unique(keys, return_inverse=True, return_counts=True)
        longest = np.zeros(sizes.size)
        np.maximum.at(longest, inverse, case_steps)
        estimate = float(np.sum(longest * np.maximum(sizes, BATCH_FLOOR)))
        # each delay's history buffer: lag / step slots per case
        slots = model.view.delays.sum() * count * omega / (2 * np.pi)
        buffer = BUFFER_SLOT_COST * float(np.sum(slots))
        if buffer > estimate:
            longest_delay = float(model.view.delays.max())
            worst = int(np.argmax(slots))
            estimate += buffer
            return SimulationWork(estimate, (
                f"the delay of {longest_delay:.3g} s at omega={omega[worst]:.3g} "
                f"rad/s: histories of ~{slots[worst]:.2g} steps per case x "
                f"{omega.size} case(s), ~{8 * float(np.sum(slots)):.2g} B"))
        estimate += buffer
        n_groups = sizes.size
    else:
        estimate = float(np.sum(case_steps)) * CONTROL_STEP_COST
        n_groups = omega.size
    worst = int(np.argmax(case_steps)) if omega.size else 0
    return SimulationWork(estimate, _driver(
        model, omega, worst, count, terms, step, user_step, shortest, periods,
        periods_name, n_groups, backend))


def _driver(model, omega, worst, count, terms, step, user_step, shortest, periods,
            periods_name, n_groups, backend):
    w, n = float(omega[worst]), float(count[worst])
    cases = f"{omega.size} case(s)"
    if backend == "fast" and n_groups > 1 and omega.size > 1:
        cases += f" in {n_groups} batch(es)"
    tail = f"{periods[worst]:g} periods ({periods_name}) x {cases}"
    floor = terms["floor"][worst]
    if n <= 4 * floor:
        # no case needs many steps per period: the grid or the periods do it
        return f"the grid of omega and amplitude: ~{n:.3g} steps per period x {tail}"
    which = max(("step", "delay"), key=lambda key: terms[key][worst])
    if which == "delay":
        cause = (f"the delay of {shortest:.3g} s (steps of at most {shortest / 5:.2g} "
                 f"s)")
    elif user_step:
        cause = f"max_step={step:.3g} s"
    else:
        rate = 0.2 / step
        cause = (f"omega={w:.3g} rad/s (a period of {2 * np.pi / w:.3g} s) with the "
                 f"loop's fastest mode, {rate:.3g} 1/s (steps of at most {step:.2g} s)")
    return f"{cause}: ~{n:.3g} steps per period x {tail}"


def check_steps(work, max_steps, *, what):
    """Raise the budget's `ValueError` when `work` exceeds `max_steps`.

    Parameters
    ----------
    work : SimulationWork
    max_steps : float or None
        The caller's ``max_steps`` (None: `MAX_STEPS`).
    what : str
        The function, for the message.
    """
    budget = resolve_budget(max_steps, MAX_STEPS, "max_steps")
    if work.estimate > budget:
        raise ValueError(
            f"{what}: {work.driver}: ~{work.estimate:.2g} integration steps (budget "
            f"{budget:.2g}; a batch of fewer than {BATCH_FLOOR} cases counts as "
            f"{BATCH_FLOOR}); pass max_steps= to raise it")


def grid_work(points, method):
    """``(weighed points, seconds, bytes)`` of a grid of `points` by `method`."""
    cost = GRID_POINT_COST[method]
    weighed = float(points) * cost
    return weighed, weighed * _SECONDS_PER_IDF_POINT, float(points) * GRID_POINT_BYTES[
        method]


def check_grid(points, method, *, max_points):
    """Raise the budget's `ValueError` for a grid past `max_points` IDF points.

    Parameters
    ----------
    points : int
        Grid points, ``n_amplitude x n_omega``.
    method : str
        A key of `GRID_POINT_COST`.
    max_points : float or None
        The caller's ``max_points`` (None: `MAX_GRID_POINTS`).
    """
    budget = resolve_budget(max_points, MAX_GRID_POINTS, "max_points")
    weighed, seconds, memory = grid_work(points, method)
    if weighed > budget:
        raise ValueError(
            f"a grid of {int(points)} points needs ~{seconds:.1g} s and "
            f"~{memory:.1g} B of memory with method={method!r} (budget "
            f"{budget:.3g} IDF points, weighed {GRID_POINT_COST[method]:g} each); "
            "pass max_points= to raise it")
