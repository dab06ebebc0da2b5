"""Simulation of a whole platoon: the string as one loop, one batched RK4.

Vehicle 1 follows ``p_lead = R sin(omega t)`` (``v_lead``, ``a_lead`` its
derivatives); vehicle k follows vehicle k-1: its ``(p_lead, v_lead,
a_lead)`` are vehicle k-1's ``(p, v, a)``. Every vehicle is any
`avsat.SaturatedLoop` (a `CarFollowingModel` included), with any number of
states, saturations and delays.

The string is integrated as one saturated loop (`avsat.platoon_string.
StringLoop`: every vehicle's own blocks, chained by signal name) by the
single-vehicle fast backend, `avsat.fastsim.BatchIntegrator`, unchanged:
the compiled plan of the string's view (`avsat.loopplan.plan_for`), RK4 on
the stacked states of all vehicles, a step in which any bounded saturation
of any vehicle switches taken again in pieces split at the switching times,
one exact delay line (`avsat.delayline.DelayLine`) per positive delay of
each vehicle, and every operation elementwise over cases, so that a case's
trajectory does not depend on the other cases of its batch (executor runs
equal serial runs bit for bit). A follower's leader signals are its
predecessor's outputs within the same algebraic evaluation, hence at the
same Runge-Kutta stage. No equation is written twice, and a one-vehicle
platoon *is* the single-vehicle fast backend (its own loop).

Step count
    `platoon_steps_per_period`: `avsat.fastsim.steps_per_period` of each
    vehicle (its fastest mode and its shortest delay), maximised over the
    vehicles. The string's view is block-triangular, so its modes'
    eigenvalues are the vehicles' own.

Delays
    Each positive delay is a `DelayLine` with the backend's treatment of
    the start-up jump (rest before ``t = 0``), of the kinks that saturation
    switches put into delay inputs and of the arrival of both at the delay
    output (`avsat.fastsim`, module notes). This changes the results of
    delayed vehicles against the seed's platoon integrator, which kept a
    plain cubic history that reached across the jump at ``t = 0``: its start-up
    transient was O(h) off (3.4e-2 m of a 6 m leader at 0.6 rad/s, 0.3 s
    delay, 616 steps per period; now 1e-6 m, ``tests/test_platoon_loops.py``).
    The steady state is unchanged: run to rtol 1e-10, delayed seed strings
    settle where the seed's integrator settled, to 2e-13 (tested against its
    values). At the default rtol the detector stops after the same few
    periods on transients that started differently, so the reported first
    harmonics differ by up to 6e-8 (relative; three seed vehicles with
    0.1-0.3 s delays), both within 5e-7 of the converged ones. A one-vehicle
    platoon with a delay is now the single-vehicle backend bit for bit (the
    seed's differed from it by 2e-12). Without delays
    the arithmetic is the seed platoon's: scenarios (a) and (b) of
    `avsat.scenarios` reproduce it bit for bit, and (c), whose third car has
    a 0.2 s delay, to 6e-14.

Steady state
    Every vehicle is judged by its own `avsat.steady_state.SteadyStateMonitor`
    on the signals the single-vehicle backend watches (`avsat.simulate_runs.
    Watch`: p, every other state of the vehicle, its delay inputs and its
    acceleration command), and a frequency ends when all of them are decided
    (or one has diverged).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import control as ct
import numpy as np

from . import steady_state as ss
from .budget import SimulationWork, check_steps, simulation_work
from .compiled import DELAYED, checked_choice
from .early_stop import EarlyVerdicts, checked_flag
from .fastsim import BatchIntegrator, hermite, steps_per_period
from .parallel import map_columns
from .platoon_string import StringLoop
from .simulate_runs import Watch, batch_width, leader_signals, refill

if TYPE_CHECKING:
    from collections.abc import Iterable, Sequence
    from concurrent.futures import Executor

    import numpy.typing as npt

    from .loop import SaturatedLoop
    from .loopplan import Stage
    from .platoon import Platoon
    from .platoon_response import PlatoonResponse

__all__ = ["PlatoonIntegrator", "platoon_steps_per_period", "simulate_platoon",
           "simulated_profile"]

#: Default period budget of a platoon steady-state run.
DEFAULT_MAX_PERIODS = 400
#: Default relative tolerance of the settled first harmonics.
DEFAULT_RTOL = 1e-5
#: Default output samples per leader period of `simulate_platoon`.
DEFAULT_OUTPUT_POINTS = 128


def platoon_steps_per_period(
    models: Iterable[SaturatedLoop],
    omega: npt.ArrayLike,
    *,
    minimum: int | None = None,
    max_step: float | None = None,
) -> npt.NDArray[np.int64]:
    """Steps per leader period for a string: the largest any vehicle needs.

    `avsat.fastsim.steps_per_period` of each vehicle (its time constants and
    its delays), maximised over the vehicles. The values lie on the same
    ladder, so the result does too.

    Examples
    --------
    >>> import numpy as np
    >>> from avsat.scenarios import default_model, misjudged_model
    >>> w = [0.1, 1.0]
    >>> models = [default_model(), misjudged_model(actuation_delay=0.05)]
    >>> bool(np.all(platoon_steps_per_period(models, w)
    ...             == np.maximum(steps_per_period(models[0], w),
    ...                           steps_per_period(models[1], w))))
    True
    """
    counts = [steps_per_period(model, omega, minimum=minimum, max_step=max_step)
              for model in models]
    return np.max(counts, axis=0)


def _string(models):
    return models if isinstance(models, StringLoop) else StringLoop(models)


class PlatoonIntegrator:
    """RK4 on a batch of platoon cases that share the steps per leader period.

    The `avsat.fastsim.BatchIntegrator` of the string's loop
    (`avsat.platoon_string.StringLoop`), with each vehicle's signals by name.

    Parameters
    ----------
    models : sequence of SaturatedLoop, or StringLoop
        The vehicles, first follower first.
    omega, amplitude : array_like
        Leader frequency [rad/s] and amplitude R [m] per case (1-D).
    n_steps : int
        Steps per leader period; case i steps with ``2 pi / (omega_i n_steps)``.

    Attributes
    ----------
    string : StringLoop
    run : BatchIntegrator
        The integrator of the string's loop (states ``run.x`` in the order
        of ``string.view.state_labels``, rest at t = 0).
    step : ndarray
        Step per case [s].

    Any signal that every vehicle has (``p``, ``v``, ``v_tilde``, ...) is an
    attribute too: the current grid values, shaped (n_vehicles, n_cases).

    Examples
    --------
    Two unlimited default AVs over one period of a 1 rad/s leader:

    >>> from avsat.scenarios import default_model
    >>> run = PlatoonIntegrator([default_model()] * 2, [1.0], [1.0], 64)
    >>> for _ in range(64):
    ...     run.advance()
    >>> run.p.shape, run.time.round(6).tolist()
    ((2, 1), [6.283185])
    """

    def __init__(
        self,
        models: Sequence[SaturatedLoop] | StringLoop,
        omega: npt.ArrayLike,
        amplitude: npt.ArrayLike,
        n_steps: int,
    ) -> None:
        self.string = _string(models)
        self.models = self.string.models
        self.run = BatchIntegrator(self.string.loop, omega, amplitude, n_steps)

    # (def properties rather than property(lambda ...), so they carry hints)
    @property
    def step(self) -> npt.NDArray[np.float64]:
        """Step per case [s]."""
        return self.run.step

    @property
    def time(self) -> npt.NDArray[np.float64]:
        """Current time per case [s]."""
        return self.run.time

    @property
    def size(self) -> int:
        """Number of cases."""
        return self.run.size

    @property
    def step_index(self) -> int:
        """Steps taken."""
        return self.run.step_index

    @property
    def splits(self) -> int:
        """Case-steps redone in pieces at a switching time."""
        return self.run.splits

    def sample(self) -> Stage:
        """The string's signals at the current grid point (a `loopplan.Stage`)."""
        return self.run.sample()

    def advance(self) -> None:
        """Take one step for every case, split at switching times where needed."""
        self.run.advance()

    def select(self, keep: npt.ArrayLike) -> None:
        """Drop every case not in `keep` (an index array or boolean mask)."""
        self.run.select(keep)

    def signal(self, name: str, stage: Stage | None = None) -> npt.NDArray[np.float64]:
        """Every vehicle's signal `name` at `stage` (default: now), (n_vehicles, n)."""
        stage = self.sample() if stage is None else stage
        return np.stack([stage[self.string.signal(k, name)]
                         for k in range(1, len(self.models) + 1)])

    def __getattr__(self, name: str) -> npt.NDArray[np.float64]:
        string = self.__dict__.get("string")
        if string is not None and all(name in model.view.signal_rows
                                      for model in string.models):
            return self.signal(name)
        raise AttributeError(name)


class _VehicleWatch:
    """`avsat.simulate_runs.Watch` of one vehicle, read from the string's stages."""

    def __init__(self, string, k):
        model = string.models[k - 1]
        self.own = Watch(model)
        self.names = self.own.names
        self.accel_key = self.own.accel_key
        states = string.states(k)
        self.p = string.signal(k, "p")
        self.states = [states[i] for i in self.own.states]
        self.delays = list(string.delays(k))
        self.command = (string.signal(k, self.own.command)
                        if "cmd" in self.names else None)

    def monitored(self, omega):
        return self.own.monitored(omega)

    def values(self, stage):
        values = [stage[self.p], *(stage.x[i] for i in self.states)]
        if self.delays:
            r = stage.r
            values += [r[j] for j in self.delays]
        if self.command is not None:
            values.append(stage[self.command])
        return values


# --------------------------------------------------------------------------
# options


def _settings(models, *, rtol=DEFAULT_RTOL, max_periods=DEFAULT_MAX_PERIODS,
              max_order=4, steps_per_period=None, max_step=None, early_stop=True,
              compiled=None):
    delayed = any(model.view.q for model in models)
    compiled = checked_choice(compiled, refused=DELAYED if delayed else None)
    rtol = float(rtol)
    if not 0 < rtol < 1:
        raise ValueError(f"rtol must be in (0, 1), got {rtol!r}")
    for name, value, least in (("max_periods", max_periods, 8),
                               ("max_order", max_order, 1)):
        if (isinstance(value, bool) or not isinstance(value, (int, np.integer))
                or value < least):
            raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
    if steps_per_period is not None and (
            isinstance(steps_per_period, bool)
            or not isinstance(steps_per_period, (int, np.integer))
            or steps_per_period < 8):
        raise ValueError(
            f"steps_per_period must be an integer >= 8, got {steps_per_period!r}")
    if max_step is not None:
        max_step = float(max_step)
        if not (math.isfinite(max_step) and max_step > 0):
            raise ValueError(f"max_step must be finite and > 0 [s], got {max_step!r}")
    return {"rtol": rtol, "max_periods": int(max_periods), "max_order": int(max_order),
            "steps_per_period": None if steps_per_period is None
            else int(steps_per_period), "max_step": max_step,
            "early_stop": checked_flag(early_stop), "compiled": compiled}


def _check_budget(platoon, omega, periods, settings, max_steps, what):
    """`avsat.budget`'s refusal for a string: its costliest vehicle, n times.

    The string steps at the largest step count any vehicle needs, with all
    its vehicles' states; the estimate is that vehicle's work times the
    number of vehicles (never the string's own modes, whose count grows as
    3^m).
    """
    options = {"steps_per_period": settings["steps_per_period"],
               "max_step": settings["max_step"]}
    works = [simulation_work(model, omega, periods, backend="fast", options=options)
             for model in platoon.models]
    k = max(range(len(works)), key=lambda i: works[i].estimate)
    check_steps(SimulationWork(works[k].estimate * len(works),
                               f"vehicle {k + 1}, {works[k].driver}"),
                max_steps, what=what)


# --------------------------------------------------------------------------
# steady states

_RESULT_KEYS = ("harmonic", "accel_harmonic", "p_mean", "thd", "status", "order",
                "peak", "periods", "change")


def _steady_states(string, omega, amplitude, settings):
    """Per case, each vehicle's settled harmonics (dict of (V, n) arrays)."""
    models = string.models
    n_vehicles, n = len(models), omega.size
    out = {"harmonic": np.full((n_vehicles, n), np.nan, dtype=complex),
           "accel_harmonic": np.full((n_vehicles, n), np.nan, dtype=complex),
           "p_mean": np.full((n_vehicles, n), np.nan),
           "thd": np.full((n_vehicles, n), np.nan),
           "status": np.zeros((n_vehicles, n), dtype=np.int8),
           "order": np.zeros((n_vehicles, n), dtype=np.int64),
           "peak": np.full((n_vehicles, n), np.nan),
           "periods": np.zeros((n_vehicles, n), dtype=np.int64),
           "change": np.full((n_vehicles, n), np.inf)}
    watches = [_VehicleWatch(string, k) for k in range(1, n_vehicles + 1)]
    positions = [watch.p for watch in watches]
    counts = platoon_steps_per_period(models, omega,
                                      minimum=settings["steps_per_period"],
                                      max_step=settings["max_step"])
    for count in np.unique(counts):
        group = np.flatnonzero(counts == count)
        # rows refilled as in `avsat.simulate_runs.fast_steady_states`
        width = batch_width(string.loop, group.size, settings["compiled"])
        rows, waiting = group[:width], group[width:]

        def open_rows(taken, count=count):
            return _open_batch(string, watches, omega[taken], amplitude[taken],
                               count, settings)

        run, monitors, verdicts = open_rows(rows)
        sums = [ss.PeriodSums(rows.size, count, watch.names) for watch in watches]
        while rows.size:
            size = rows.size
            for vehicle_sums in sums:
                vehicle_sums.reset(size)
            high = np.full((n_vehicles, size), -np.inf)
            low = np.full((n_vehicles, size), np.inf)
            for j in range(count):
                sample = run.sample()
                for watch, vehicle_sums in zip(watches, sums, strict=True):
                    vehicle_sums.add(j, *watch.values(sample))
                p = np.stack([sample[name] for name in positions])
                np.maximum(high, p, out=high)
                np.minimum(low, p, out=low)
                run.advance()
            summaries = [vehicle_sums.summary() for vehicle_sums in sums]
            for monitor, summary in zip(monitors, summaries, strict=True):
                monitor.update(summary)
            status = np.stack([monitor.status for monitor in monitors])
            if verdicts is not None:
                status = _string_verdicts(verdicts, monitors, status, run)
            decided = (np.all(status != ss.RUNNING, axis=0)
                       | np.any(status == ss.DIVERGED, axis=0))
            spent = monitors[0].age >= settings["max_periods"]
            if spent.any():
                for monitor in monitors:
                    monitor.give_up(spent)
                status = np.stack([monitor.status for monitor in monitors])
                decided |= spent
            if not decided.any():
                continue
            picked = np.flatnonzero(decided)
            index = rows[picked]
            for k, (watch, monitor, summary) in enumerate(
                    zip(watches, monitors, summaries, strict=True)):
                shaped = {key: value[picked] for key, value in summary.items()}
                response, thd = ss.response_from_sums(shaped, 1.0)
                out["harmonic"][k, index] = response
                if watch.accel_key is not None:
                    out["accel_harmonic"][k, index] = shaped[watch.accel_key]
                out["p_mean"][k, index] = shaped["p_mean"]
                out["thd"][k, index] = thd
                out["order"][k, index] = monitor.order[picked]
                out["periods"][k, index] = monitor.age[picked]
                out["change"][k, index] = monitor.change[picked]
            out["status"][:, index] = status[:, picked]
            out["peak"][:, index] = 0.5 * (high - low)[:, picked]
            keep = ~decided
            rows = rows[keep]
            run.select(keep)
            for monitor in monitors:
                monitor.select(keep)
            if verdicts is not None:
                verdicts.select(keep)
            rows, waiting = refill(rows, waiting, width, (run, monitors, verdicts),
                                   open_rows)
    return out


def _open_batch(string, watches, omega, amplitude, count, settings):
    """A batch of cases from rest: (integrator, a monitor per vehicle,
    early verdicts or None)."""
    run = BatchIntegrator(string.loop, omega, amplitude, count,
                          compiled=settings["compiled"])
    monitors = [ss.SteadyStateMonitor(omega, amplitude, rtol=settings["rtol"],
                                      max_order=settings["max_order"],
                                      monitored=watch.monitored(omega))
                for watch in watches]
    verdicts = (EarlyVerdicts(string.loop, omega.size, rtol=settings["rtol"],
                              max_periods=settings["max_periods"],
                              max_order=settings["max_order"])
                if settings["early_stop"] else None)
    return run, monitors, verdicts


def _string_verdicts(verdicts, monitors, status, run):
    """Mark the vehicles still running in a string given a verdict
    (`avsat.early_stop`).

    The string is one loop: its exact orbit is checked once per case, with
    the largest change over the vehicles still running.
    """
    running = status == ss.RUNNING
    changes = np.stack([monitor.last_change for monitor in monitors])
    change = np.max(np.where(running, changes, -np.inf), axis=0)
    decided = verdicts.update(monitors[0].age, running.any(axis=0), change,
                              run.omega, run.amplitude, run.x)
    if not decided.any():
        return status
    for monitor in monitors:
        now = decided & (monitor.status == ss.RUNNING)
        monitor.status[now] = verdicts.code[now]
    return np.stack([monitor.status for monitor in monitors])


def _steady_state_chunk(omega, amplitude, string, settings):
    """Top-level chunk function for `avsat.parallel.map_columns`.

    Each of `_RESULT_KEYS` as a (n_cases, n_vehicles) array (cases first).
    """
    with np.errstate(over="ignore", invalid="ignore"):   # diverging cases are flagged
        out = _steady_states(string, np.asarray(omega, dtype=float),
                             np.asarray(amplitude, dtype=float), settings)
    return {key: np.swapaxes(out[key], 0, 1) for key in _RESULT_KEYS}


def simulated_profile(
    platoon: Platoon,
    omega: npt.NDArray[np.float64],
    leader: npt.NDArray[np.float64],
    *,
    executor: Executor | None = None,
    chunk_size: int | None = None,
    **options: Any,
) -> PlatoonResponse:
    """`Platoon.amplitude_profile` with ``method='simulation'``.

    Every frequency is one case: the whole string starts at rest and is
    simulated period by period until every vehicle's first harmonic has
    settled (`avsat.steady_state.SteadyStateMonitor`, per vehicle), or the
    period budget is spent.

    Parameters
    ----------
    platoon : Platoon
    omega, leader : ndarray
        Frequencies [rad/s] and leader amplitudes R [m] (> 0), aligned 1-D.
    executor, chunk_size
        See `Platoon.amplitude_profile`. With an executor the default is one
        chunk per worker (`avsat.parallel.executor_workers`): a
        batch costs about as much as its slowest case, whatever its size.
    rtol : float, optional
        Relative tolerance of the settled harmonics (default 1e-5).
    max_periods : int, optional
        Period budget (default 400).
    max_order : int, optional
        Largest subharmonic order recognised (default 4).
    early_stop : bool, optional
        Stop a frequency early where the string is proved unable to settle
        (default True): by the exact orbit of the whole string that holds
        it, its vehicles still running end ``'neutral'``,
        ``'quasi-periodic'`` or ``'slow'`` within 100 periods
        (`avsat.early_stop`; never on a string with delays). A frequency at
        which the whole string settles gives the same result either way; at
        one stopped early, the vehicles that had settled report their
        harmonics over the period of the stop, as a string that runs its
        budget reports them over its last.
    steps_per_period : int, optional
        Least RK4 steps per period (default 256).
    max_step : float, optional
        Largest step [s] (default: 0.2 over the fastest linear pole of any
        vehicle).
    max_steps : float, optional
        Work budget, as for `simulate_platoon` (each frequency may run all
        `max_periods`).
    compiled : None, True or False, optional
        The string's steps in the compiled kernel of `avsat.compiled` (the
        same results). None (the default) takes it only where the kernel
        compiles in seconds (`avsat.compiled.worth_compiling`: at most 600
        lines, which a string of several vehicles exceeds), True always (a
        long kernel compiles once per machine and structure: a ten-truck
        string's took 44 s, and then ran a 49-frequency sweep 4.6 times
        faster), False never.

    Returns
    -------
    PlatoonResponse
        ``method='simulation'``. Values are NaN where a vehicle did not reach
        a periodic steady state (``converged`` False; ``kind`` says what
        happened: 'subharmonic', 'not settled', 'diverged', or an early
        verdict: 'neutral', 'quasi-periodic', 'slow'). Extra arrays
        (n_vehicles, n_omega): ``kind``, ``subharmonic_order``, ``thd``,
        ``dc_offset`` (mean of p [m]), ``peak_amplitude`` (half the
        peak-to-peak of p over the last period [m]), ``change``;
        ``periods`` (n_omega,): periods simulated.
    """
    from .platoon_response import PlatoonResponse

    unknown = set(options) - {"rtol", "max_periods", "max_order", "steps_per_period",
                              "max_step", "max_steps", "early_stop", "compiled"}
    if unknown:
        raise TypeError(f"amplitude_profile(method='simulation') got unexpected "
                        f"keyword(s) {sorted(unknown)}")
    if np.any(leader <= 0):
        raise ValueError("amplitude must be > 0 [m] for method='simulation'")
    max_steps = options.pop("max_steps", None)
    settings = _settings(platoon.models, **options)
    _check_budget(platoon, omega, settings["max_periods"], settings, max_steps,
                  "amplitude_profile(method='simulation')")
    # One chunk per worker: a string takes the numpy step (`avsat.compiled`),
    # whose batch costs about as much as its slowest case (per-step
    # overhead), so more chunks would repeat that cost.
    cases = map_columns(_steady_state_chunk, [omega, leader], executor=executor,
                        chunk_size=chunk_size, args=(platoon.string_loop, settings),
                        interleave=True, per_worker=1)
    columns = {key: np.swapaxes(value, 0, 1) for key, value in cases.items()}
    status = columns["status"]
    periodic = status == ss.PERIODIC
    harmonic = np.where(periodic, columns["harmonic"], np.nan)
    ahead = np.vstack([leader[None, :].astype(complex), harmonic[:-1]])
    with np.errstate(divide="ignore", invalid="ignore"):
        vehicle_response = harmonic / ahead
    return PlatoonResponse(
        platoon, omega, leader, "simulation", amplitude=np.abs(harmonic),
        response=harmonic / leader, vehicle_response=vehicle_response,
        accel_amplitude=np.where(periodic, np.abs(columns["accel_harmonic"]), np.nan),
        label="simulation", converged=periodic,
        kind=np.asarray(ss.KINDS, dtype=object)[status].astype(str),
        subharmonic_order=columns["order"],
        thd=np.where(periodic, columns["thd"], np.nan),
        dc_offset=np.where(periodic, columns["p_mean"], np.nan),
        peak_amplitude=np.where(periodic, columns["peak"], np.nan),
        change=columns["change"], periods=columns["periods"][0])


# --------------------------------------------------------------------------
# time responses


def simulate_platoon(
    platoon: Platoon,
    omega: float,
    amplitude: float,
    timepts: npt.ArrayLike | None = None,
    *,
    periods: float = 10,
    steps_per_period: int | None = None,
    max_step: float | None = None,
    max_steps: float | None = None,
    compiled: bool | None = None,
) -> ct.TimeResponseData:
    """Time response of the whole string to ``p_lead = R sin(omega t)``, from rest.

    Parameters
    ----------
    platoon : Platoon
    omega : float
        Leader frequency [rad/s], > 0.
    amplitude : float
        Leader amplitude R [m], >= 0.
    timepts : array_like, optional
        Output times [s], increasing, >= 0. Default: `periods` periods at
        128 points per period.
    periods : float, optional
        Length of the default `timepts` in leader periods.
    steps_per_period, max_step : optional
        Integration settings, as for `Platoon.amplitude_profile` with
        ``method='simulation'``.
    max_steps : float, optional
        Work budget (default `avsat.budget.MAX_STEPS`): a run estimated past
        it, its costliest vehicle's steps times the number of vehicles, is
        refused with a `ValueError` that names what drives it.
    compiled : None, True or False, optional
        As for `Platoon.amplitude_profile` with ``method='simulation'``.

    Returns
    -------
    control.TimeResponseData
        Outputs labelled as `Platoon.nonlinear_system` (``p[1]``, ``v[1]``,
        ... every vehicle's `SaturatedLoop.system_outputs`), inputs the
        first vehicle's leader signals (``p_lead``, ``v_lead``, and
        ``a_lead`` where it reads it), states `Platoon.state_labels`
        (``vehicle{k}_<state>`` in each vehicle's own state order).

    Notes
    -----
    Between grid points the states are the cubic Hermite dense output of
    RK4, each delay's output is interpolated from its input on the grid as
    the integrator does, and the outputs are evaluated from them by the
    string's compiled plan, so saturated signals stay in their limits.

    Examples
    --------
    >>> import numpy as np
    >>> from avsat import Platoon
    >>> from avsat.scenarios import default_model
    >>> platoon = Platoon([default_model(accel=True)] * 3)
    >>> resp = simulate_platoon(platoon, 1.0, 10.0, periods=2)
    >>> resp.outputs.shape
    (15, 257)
    >>> bool(np.max(np.abs(resp.outputs['a[3]'])) <= 5)
    True
    """
    for name, value in (("omega", omega), ("amplitude", amplitude)):
        if np.ndim(value) != 0:
            raise ValueError(f"{name} must be a scalar, got shape {np.shape(value)}; "
                             "for several frequencies use "
                             "Platoon.amplitude_profile(..., method='simulation')")
    w = float(omega)
    r = float(amplitude)
    if not (math.isfinite(w) and w > 0):
        raise ValueError(f"omega must be finite and > 0 [rad/s], got {omega!r}")
    if not (math.isfinite(r) and r >= 0):
        raise ValueError(f"amplitude must be finite and >= 0 [m], got {amplitude!r}")
    settings = _settings(platoon.models, steps_per_period=steps_per_period,
                         max_step=max_step, compiled=compiled)
    if timepts is None:
        if not (math.isfinite(periods) and periods > 0):
            raise ValueError(f"periods must be finite and > 0, got {periods!r}")
        count = math.ceil(periods * DEFAULT_OUTPUT_POINTS) + 1
        timepts = np.linspace(0.0, periods * 2 * np.pi / w, count)
    t = np.asarray(timepts, dtype=float)
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)) or t[0] < 0 \
            or np.any(np.diff(t) <= 0):
        raise ValueError("timepts must be a non-empty, strictly increasing 1-D array "
                         "of times >= 0 [s]")
    _check_budget(platoon, np.array([w]), t[-1] * w / (2 * np.pi), settings, max_steps,
                  "simulate_platoon")
    string = platoon.string_loop
    models = string.models
    count = int(platoon_steps_per_period(models, [w],
                                         minimum=settings["steps_per_period"],
                                         max_step=settings["max_step"])[0])
    run = BatchIntegrator(string.loop, [w], [r], count, compiled=settings["compiled"])
    last = math.ceil(t[-1] / run.step[0]) + 1
    record_x, record_dx, record_r = run.recorded(last)
    record_x, record_dx = record_x[:, 0], record_dx[:, 0]
    position = t / run.step[0]
    base = np.clip(np.floor(position).astype(np.int64), 0, last - 1)
    theta = position - base
    x_now = hermite(theta, run.step[0], record_x[:, base], record_x[:, base + 1],
                    record_dx[:, base], record_dx[:, base + 1])
    delayed = [value[0] for value in run.delayed_outputs(t[None, :], list(record_r))]
    leader = leader_signals(("p_lead", "v_lead", "a_lead"), w, r, t)
    stage = run.plan.evaluate(x_now, tuple(leader), delayed)
    outputs = [stage[string.signal(k, name)]
               for k, model in enumerate(models, start=1)
               for name in model.system_outputs]
    inputs = models[0].exogenous_inputs
    return ct.TimeResponseData(
        t, np.array(outputs), x_now,
        np.stack(leader_signals(inputs, w, r, t)), issiso=False,
        output_labels=platoon.output_labels,
        state_labels=platoon.state_labels, input_labels=list(inputs),
        sysname=platoon.name,
        title=f"Sinusoidal-leader response of {platoon.name} (fast platoon backend)")
