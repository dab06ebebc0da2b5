"""Simulation of a whole platoon: one stacked, batched RK4 over all vehicles.

Vehicle 1 follows ``p_lead = R sin(omega t)``; vehicle k follows vehicle
k-1's position ``p`` and saturated speed ``v``. The state of a case is every
vehicle's ``(v_tilde, p)``, stacked (n_vehicles, n_cases), and the
right-hand side at every Runge-Kutta stage walks the string in order,
evaluating each vehicle's own compiled view (`_vehicle_signals`, the plan of
the single-vehicle backend, behind `CarFollowingModel.nonlinear_system` too)
with the outputs of the vehicle ahead at the same stage. No equation is
written twice.

The pieces of the single-vehicle fast backend are reused, not copied: the
step-count choice (`avsat.fastsim.steps_per_period`, here the largest over
the vehicles, so every vehicle's delay and time constants are resolved), the
phase table of the leader, the cubic Hermite dense output and the
switching-time root finder, the delay interpolation weights, and the
per-period harmonics and steady-state detection of `avsat.steady_state`.
As there, a step in which any vehicle's saturation switches is taken again
in pieces split at the switching times, so RK4 keeps its order; and every
operation is elementwise over cases, so a case's trajectory does not depend
on the other cases of its batch (hence executor runs equal serial runs bit
for bit).

Each vehicle with an actuation delay keeps its own history of ``a_cmd`` on
the time grid (rest before ``t = 0``), interpolated by cubic Lagrange
polynomials; the step obeys ``h <= delay / 3`` for every delayed vehicle.
"""

import math

import control as ct
import numpy as np

from . import steady_state as ss
from .fastsim import (
    _MIN_PIECE,
    DELAY_STEPS,
    _cubic_root,
    _lagrange_weights,
    hermite,
    phase_table,
    rk4_step,
    steps_per_period,
)
from .loopplan import plan_for
from .nonlinear import Saturation
from .parallel import executor_workers, map_chunks

__all__ = ["PlatoonIntegrator", "platoon_steps_per_period", "simulate_platoon",
           "simulated_profile"]

#: Default period budget of a platoon steady-state run.
DEFAULT_MAX_PERIODS = 400
#: Default relative tolerance of the settled first harmonics.
DEFAULT_RTOL = 1e-5
#: Default output samples per leader period of `simulate_platoon`.
DEFAULT_OUTPUT_POINTS = 128


def _vehicle_signals(model, p_lead, v_lead, v_tilde, p, a_cmd_delayed=None):
    """`CarFollowingModel.evaluate`'s signals, from the vehicle's compiled plan.

    The arithmetic of the single-vehicle fast backend
    (`avsat.loopplan.LoopPlan`, as `avsat.fastsim.BatchIntegrator` takes
    it), so that a one-vehicle platoon is that backend bit for bit, and a
    saturated signal is the clip of the very value named as its input.
    """
    view = model.view
    states = {"v_tilde": v_tilde, "p": p}
    x = np.stack(np.broadcast_arrays(*(np.asarray(states[label], dtype=float)
                                       for label in view.state_labels)))
    stage = plan_for(view).evaluate(
        x, (p_lead, v_lead, None), [] if a_cmd_delayed is None else [a_cmd_delayed])
    out = {"p_lead": p_lead, "v_lead": v_lead, "v_tilde": v_tilde, "p": p}
    for name in model.signals:
        if name not in out:
            out[name] = stage[name]
    for i, label in enumerate(view.state_labels):
        out["d_" + label] = stage.dx[i]
    return out


class _Signals:
    """Per-vehicle `CarFollowingModel.evaluate` dicts of one stage.

    ``signals[name]`` stacks a signal over the vehicles, shape (n_vehicles,
    n_cases), on first use; ``signals.vehicle(k)[name]`` is one vehicle's.
    """

    __slots__ = ("_stacked", "outs")

    def __init__(self, outs):
        self.outs = outs
        self._stacked = {}

    def __getitem__(self, name):
        value = self._stacked.get(name)
        if value is None:
            value = self._stacked[name] = np.array([out[name] for out in self.outs],
                                                   dtype=float)
        return value

    def vehicle(self, k):
        return self.outs[k]


def platoon_steps_per_period(models, omega, *, minimum=None, max_step=None):
    """Steps per leader period for a string: the largest any vehicle needs.

    `avsat.fastsim.steps_per_period` of each vehicle (its time constants and
    its delay), maximised over the vehicles. The values lie on the same
    ladder, so the result does too.

    Examples
    --------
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


class _DelayLine:
    """History of one vehicle's ``a_cmd`` on the grid, and its interpolation."""

    def __init__(self, delay, step):
        self.delay = delay
        self.lag = delay / step                      # in steps, >= DELAY_STEPS
        self.base, self.weights = [], []
        for stage in (0.0, 0.5, 1.0):
            shift = stage - self.lag
            base = np.floor(shift)
            self.base.append(base.astype(np.int64))
            self.weights.append(_lagrange_weights(shift - base))
        self.ring = int(np.max(np.ceil(self.lag))) + DELAY_STEPS + 1
        self.rows = np.arange(self.lag.size)
        self.buffer = np.zeros((self.lag.size, self.ring))   # rest before t = 0

    def _interpolate(self, rows, base, weights):
        total = 0.0
        for node in range(4):
            total = total + weights[..., node] * self.buffer[
                rows, (base + node - 1) % self.ring]
        return total

    def stage(self, index, k, rows=None):
        """``a_cmd(t - delay)`` at stage `index` (0, 1/2, 1) of step k."""
        if rows is None:
            return self._interpolate(self.rows, k + self.base[index],
                                     self.weights[index])
        return self._interpolate(rows, k + self.base[index][rows],
                                 self.weights[index][rows])

    def at(self, rows, k, theta):
        """``a_cmd(t - delay)`` at ``t = (k + theta) step`` for some cases."""
        position = (k + theta) - self.lag[rows]
        base = np.floor(position)
        return self._interpolate(rows, base.astype(np.int64),
                                 _lagrange_weights(position - base))

    def write(self, k, values, rows=None):
        if rows is None:
            self.buffer[:, k % self.ring] = values
        else:
            self.buffer[rows, k % self.ring] = values

    def select(self, keep):
        self.lag = self.lag[keep]
        self.base = [base[keep] for base in self.base]
        self.weights = [weights[keep] for weights in self.weights]
        self.buffer = self.buffer[keep]
        self.rows = np.arange(self.lag.size)


class PlatoonIntegrator:
    """RK4 on a batch of platoon cases that share the steps per leader period.

    Parameters
    ----------
    models : sequence of CarFollowingModel
        The vehicles, first follower first.
    omega, amplitude : array_like
        Leader frequency [rad/s] and amplitude R [m] per case (1-D).
    n_steps : int
        Steps per leader period; case i steps with ``2 pi / (omega_i n_steps)``.

    Attributes
    ----------
    v_tilde, p : ndarray, shape (n_vehicles, n_cases)
        Every vehicle's state (rest at t = 0).
    step : ndarray
        Step per case [s].
    step_index : int
        Steps taken.
    splits : int
        Case-steps redone in pieces at a switching time.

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

    def __init__(self, models, omega, amplitude, n_steps):
        self.models = tuple(models)
        self.omega = np.asarray(omega, dtype=float).ravel()
        self.amplitude = np.broadcast_to(np.asarray(amplitude, dtype=float),
                                         self.omega.shape).copy()
        self.n_steps = int(n_steps)
        self.step = 2 * np.pi / (self.omega * self.n_steps)
        self._sin, self._cos = phase_table(self.n_steps)
        shape = (len(self.models), self.omega.size)
        self.v_tilde, self.p = np.zeros(shape), np.zeros(shape)
        self.step_index = 0
        self.splits = 0
        self._sample = None
        self._switches = [
            (k, block.inputs[0], bound)
            for k, model in enumerate(self.models) for block in model.blocks
            if isinstance(block.function, Saturation)
            for bound in (block.function.lower, block.function.upper)
            if math.isfinite(bound)]
        self._delays = [_DelayLine(model.actuation_delay, self.step)
                        if model.actuation_delay > 0 else None
                        for model in self.models]

    @property
    def size(self):
        """Number of cases."""
        return self.omega.size

    @property
    def time(self):
        """Current time of each case [s]."""
        return self.step_index * self.step

    # -- right-hand side -----------------------------------------------------
    def _chain(self, p_lead, v_lead, v_tilde, p, delayed):
        """Every vehicle's signals, in string order (a `_Signals`)."""
        outs = []
        for k, model in enumerate(self.models):
            out = _vehicle_signals(model, p_lead, v_lead, v_tilde[k], p[k], delayed[k])
            outs.append(out)
            p_lead, v_lead = out["p"], out["v"]
        return _Signals(outs)

    def _grid(self, half_step, v_tilde, p, delayed):
        j = half_step % (2 * self.n_steps)
        return self._chain(self.amplitude * self._sin[j],
                           self.amplitude * self.omega * self._cos[j],
                           v_tilde, p, delayed)

    def _rows(self, rows, k, theta, v_tilde, p):
        angle = (2 * np.pi / self.n_steps) * ((k % self.n_steps) + theta)
        amplitude = self.amplitude[rows]
        delayed = [None if line is None else line.at(rows, k, theta)
                   for line in self._delays]
        return self._chain(amplitude * np.sin(angle),
                           amplitude * self.omega[rows] * np.cos(angle),
                           v_tilde, p, delayed)

    def _stage_delays(self, index, k):
        return [None if line is None else line.stage(index, k) for line in self._delays]

    def sample(self):
        """Every vehicle's signals at the current grid point (stacked arrays).

        Also the first Runge-Kutta stage of the next step.
        """
        if self._sample is None:
            k = self.step_index
            self._sample = self._grid(2 * k, self.v_tilde, self.p,
                                      self._stage_delays(0, k))
            for vehicle, line in enumerate(self._delays):
                if line is not None:
                    line.write(k, self._sample.vehicle(vehicle)["a_cmd"])
        return self._sample

    def advance(self):
        """Take one step for every case, split at switching times where needed."""
        first = self.sample()
        k = self.step_index
        mid, end = self._stage_delays(1, k), self._stage_delays(2, k)
        v0, p0 = self.v_tilde, self.p
        self.v_tilde, self.p = rk4_step(
            first,
            lambda v, p: self._grid(2 * k + 1, v, p, mid),
            lambda v, p: self._grid(2 * k + 2, v, p, end),
            v0, p0, self.step)
        self.step_index = k + 1
        self._sample = None
        if self._switches:
            self._split_at_switches(k, first, v0, p0)

    # -- switching -------------------------------------------------------------
    def _split_at_switches(self, k, first, v0, p0):
        last = self.sample()
        crossed = [(first.vehicle(vehicle)[name] > bound)
                   != (last.vehicle(vehicle)[name] > bound)
                   for vehicle, name, bound in self._switches]
        rows = np.flatnonzero(np.logical_or.reduce(crossed))
        if rows.size == 0:
            return
        self.splits += rows.size
        h = self.step[rows]
        ends = [(v0[:, rows], last["v_tilde"][:, rows], first["d_v_tilde"][:, rows],
                 last["d_v_tilde"][:, rows]),
                (p0[:, rows], last["p"][:, rows], first["d_p"][:, rows],
                 last["d_p"][:, rows])]
        inner = [self._rows(rows, k, theta,
                            *(hermite(theta, h, *end) for end in ends))
                 for theta in (1 / 3, 2 / 3)]
        # One root-finding call for every (case, switch) pair that crossed.
        cuts = np.ones((rows.size, len(self._switches)))
        where, columns, values = [], [], []
        for column, ((vehicle, name, bound), mask) in enumerate(
                zip(self._switches, crossed, strict=True)):
            hit = np.flatnonzero(mask[rows])
            if hit.size == 0:
                continue
            signals = (first.vehicle(vehicle)[name][rows[hit]],
                       inner[0].vehicle(vehicle)[name][hit],
                       inner[1].vehicle(vehicle)[name][hit],
                       last.vehicle(vehicle)[name][rows[hit]])
            values.append(np.stack(signals, axis=1) - bound)
            where.append(hit)
            columns.append(np.full(hit.size, column))
        where, columns = np.concatenate(where), np.concatenate(columns)
        theta = _cubic_root(np.concatenate(values))
        usable = (theta > _MIN_PIECE) & (theta < 1 - _MIN_PIECE)
        cuts[where, columns] = np.where(usable, theta, 1.0)
        cuts = np.sort(cuts, axis=1)
        edge = np.ones((rows.size, 1))
        pieces = np.concatenate([0 * edge, cuts, edge], axis=1)
        used = int(np.max(np.sum(cuts < 1.0, axis=1))) + 1
        v, p = v0[:, rows], p0[:, rows]
        for i in range(used):
            v, p = self._substep(rows, k, pieces[:, i], pieces[:, i + 1] - pieces[:, i],
                                 v, p)
        self.v_tilde[:, rows], self.p[:, rows] = v, p
        self._resample(rows)

    def _substep(self, rows, k, start, length, v, p):
        """RK4 over ``[start, start + length]`` steps of step k, for some cases."""
        mid = start + 0.5 * length
        return rk4_step(
            self._rows(rows, k, start, v, p),
            lambda vm, pm: self._rows(rows, k, mid, vm, pm),
            lambda ve, pe: self._rows(rows, k, start + length, ve, pe),
            v, p, length * self.step[rows])

    def _resample(self, rows):
        """Recompute the grid sample of some cases after their step was redone."""
        k = self.step_index
        j = (2 * k) % (2 * self.n_steps)
        amplitude = self.amplitude[rows]
        delayed = [None if line is None else line.stage(0, k, rows)
                   for line in self._delays]
        fresh = self._chain(amplitude * self._sin[j],
                            amplitude * self.omega[rows] * self._cos[j],
                            self.v_tilde[:, rows], self.p[:, rows], delayed)
        outs = []
        for old, new in zip(self._sample.outs, fresh.outs, strict=True):
            merged = {}
            for key, value in old.items():
                updated = np.array(value, dtype=float)    # never alias the state
                updated[rows] = new[key]
                merged[key] = updated
            outs.append(merged)
        self._sample = _Signals(outs)
        for vehicle, line in enumerate(self._delays):
            if line is not None:
                line.write(k, fresh.vehicle(vehicle)["a_cmd"], rows)

    def select(self, keep):
        """Drop every case not in `keep` (an index array or boolean mask)."""
        keep = np.arange(self.size)[keep]
        self.omega, self.amplitude = self.omega[keep], self.amplitude[keep]
        self.step = self.step[keep]
        self.v_tilde, self.p = self.v_tilde[:, keep], self.p[:, keep]
        if self._sample is not None:
            self._sample = _Signals([{key: np.asarray(value)[keep]
                                      for key, value in out.items()}
                                     for out in self._sample.outs])
        for line in self._delays:
            if line is not None:
                line.select(keep)

    def delayed_command(self, vehicle, times, a_cmd_grid):
        """Vehicle's ``a_cmd(t - delay)`` at `times`, from its grid record.

        Parameters
        ----------
        vehicle : int
            0-based index of a delayed vehicle.
        times : ndarray, shape (n, m)
            Output times per case [s].
        a_cmd_grid : ndarray, shape (n, K + 1)
            That vehicle's ``a_cmd`` at grid points 0..K (rest before 0).
        """
        line = self._delays[vehicle]
        prefix = line.ring
        grid = np.concatenate([np.zeros((self.size, prefix)), a_cmd_grid], axis=1)
        position = (times - line.delay) / self.step[:, None]
        base = np.floor(position)
        weights = _lagrange_weights(position - base)
        base = base.astype(np.int64) + prefix
        last = grid.shape[1] - 1
        rows = np.arange(self.size)[:, None]
        total = 0.0
        for node in range(4):
            column = np.clip(base + node - 1, 0, last)
            total = total + weights[..., node] * grid[rows, column]
        return total


# --------------------------------------------------------------------------
# options


def _settings(models, *, rtol=DEFAULT_RTOL, max_periods=DEFAULT_MAX_PERIODS,
              max_order=4, steps_per_period=None, max_step=None):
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
            else int(steps_per_period), "max_step": max_step}


# --------------------------------------------------------------------------
# steady states

_RESULT_KEYS = ("harmonic", "accel_harmonic", "p_mean", "thd", "status", "order",
                "peak", "periods", "change")


def _steady_states(models, omega, amplitude, settings):
    """Per case, each vehicle's settled harmonics (dict of (V, n) arrays)."""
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
    counts = platoon_steps_per_period(models, omega,
                                      minimum=settings["steps_per_period"],
                                      max_step=settings["max_step"])
    for count in np.unique(counts):
        rows = np.flatnonzero(counts == count)
        run = PlatoonIntegrator(models, omega[rows], amplitude[rows], count)
        monitor = ss.SteadyStateMonitor(np.tile(omega[rows], n_vehicles),
                                        np.tile(amplitude[rows], n_vehicles),
                                        rtol=settings["rtol"],
                                        max_order=settings["max_order"])
        sums = ss.PeriodSums(n_vehicles * rows.size, count)
        for period in range(settings["max_periods"]):
            size = rows.size
            sums.reset(n_vehicles * size)
            high = np.full((n_vehicles, size), -np.inf)
            low = np.full((n_vehicles, size), np.inf)
            for j in range(count):
                sample = run.sample()
                sums.add(j, sample["p"].ravel(), sample["v_tilde"].ravel(),
                         sample["a_cmd"].ravel())
                np.maximum(high, sample["p"], out=high)
                np.minimum(low, sample["p"], out=low)
                run.advance()
            summary = sums.summary()
            monitor.update(summary)
            status = monitor.status.reshape(n_vehicles, size)
            decided = (np.all(status != ss.RUNNING, axis=0)
                       | np.any(status == ss.DIVERGED, axis=0))
            if period == settings["max_periods"] - 1:
                monitor.give_up()
                status = monitor.status.reshape(n_vehicles, size)
                decided[:] = True
            if not decided.any():
                continue
            picked = np.flatnonzero(decided)
            index = rows[picked]
            shaped = {key: value.reshape(n_vehicles, size)[:, picked]
                      for key, value in summary.items()}
            response, thd = ss.response_from_sums(shaped, 1.0)
            out["harmonic"][:, index] = response
            out["accel_harmonic"][:, index] = shaped["a_harmonic"]
            out["p_mean"][:, index] = shaped["p_mean"]
            out["thd"][:, index] = thd
            out["status"][:, index] = status[:, picked]
            out["order"][:, index] = monitor.order.reshape(n_vehicles, size)[:, picked]
            out["peak"][:, index] = 0.5 * (high - low)[:, picked]
            out["periods"][:, index] = monitor.periods
            out["change"][:, index] = monitor.change.reshape(n_vehicles,
                                                             size)[:, picked]
            keep = ~decided
            rows = rows[keep]
            if rows.size == 0:
                break
            run.select(keep)
            monitor.select(np.tile(keep, n_vehicles))
    return out


def _steady_state_chunk(omega, amplitude, models, settings):
    """Top-level chunk function for `avsat.parallel.map_chunks`: per case a tuple."""
    with np.errstate(over="ignore", invalid="ignore"):   # diverging cases are flagged
        out = _steady_states(models, np.asarray(omega, dtype=float),
                             np.asarray(amplitude, dtype=float), settings)
    return [tuple(out[key][:, i] for key in _RESULT_KEYS) for i in range(len(omega))]


def simulated_profile(platoon, omega, leader, *, executor=None, chunk_size=None,
                      **options):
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
    steps_per_period : int, optional
        Least RK4 steps per period (default 256).
    max_step : float, optional
        Largest step [s] (default: 0.2 over the fastest linear pole of any
        vehicle).

    Returns
    -------
    PlatoonResponse
        ``method='simulation'``. Values are NaN where a vehicle did not reach
        a periodic steady state (``converged`` False; ``kind`` says what
        happened: 'subharmonic', 'not settled' or 'diverged'). Extra arrays
        (n_vehicles, n_omega): ``kind``, ``subharmonic_order``, ``thd``,
        ``dc_offset`` (mean of p [m]), ``peak_amplitude`` (half the
        peak-to-peak of p over the last period [m]), ``change``;
        ``periods`` (n_omega,): periods simulated.
    """
    from .platoon_response import PlatoonResponse

    unknown = set(options) - {"rtol", "max_periods", "max_order", "steps_per_period",
                              "max_step"}
    if unknown:
        raise TypeError(f"amplitude_profile(method='simulation') got unexpected "
                        f"keyword(s) {sorted(unknown)}")
    if np.any(leader <= 0):
        raise ValueError("amplitude must be > 0 [m] for method='simulation'")
    settings = _settings(platoon.models, **options)
    if executor is not None and chunk_size is None:
        # One chunk per worker: a batch costs about as much as its slowest
        # case (per-step overhead), so more chunks would repeat that cost.
        chunk_size = max(1, -(-omega.size // executor_workers(executor)))
    points = map_chunks(_steady_state_chunk, [omega, leader], executor=executor,
                        chunk_size=chunk_size, args=(platoon.models, settings))
    columns = {key: np.stack([point[i] for point in points], axis=1)
               for i, key in enumerate(_RESULT_KEYS)}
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


def simulate_platoon(platoon, omega, amplitude, timepts=None, *, periods=10,
                     steps_per_period=None, max_step=None):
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

    Returns
    -------
    control.TimeResponseData
        Outputs labelled as `Platoon.nonlinear_system` (``p[1]``, ``v[1]``,
        ``a_cmd[1]``, ``a[1]``, ``v_tilde[1]``, ``p[2]``, ...), inputs
        ``p_lead``, ``v_lead``, states ``vehicle{k}_v_tilde``, ``vehicle{k}_p``.

    Notes
    -----
    Between grid points the states are the cubic Hermite dense output of
    RK4, and the outputs are evaluated from them by the vehicles' own
    `CarFollowingModel.evaluate`, so saturated signals stay in their limits.

    Examples
    --------
    >>> from avsat import Platoon
    >>> from avsat.scenarios import default_model
    >>> platoon = Platoon([default_model(accel=True)] * 3)
    >>> resp = simulate_platoon(platoon, 1.0, 10.0, periods=2)
    >>> resp.outputs.shape
    (15, 257)
    >>> bool(np.max(np.abs(resp.outputs['a[3]'])) <= 5)
    True
    """
    w = float(omega)
    r = float(amplitude)
    if not (math.isfinite(w) and w > 0):
        raise ValueError(f"omega must be finite and > 0 [rad/s], got {omega!r}")
    if not (math.isfinite(r) and r >= 0):
        raise ValueError(f"amplitude must be finite and >= 0 [m], got {amplitude!r}")
    settings = _settings(platoon.models, steps_per_period=steps_per_period,
                         max_step=max_step)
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
    models = platoon.models
    count = int(platoon_steps_per_period(models, [w],
                                         minimum=settings["steps_per_period"],
                                         max_step=settings["max_step"])[0])
    run = PlatoonIntegrator(models, [w], [r], count)
    last = math.ceil(t[-1] / run.step[0]) + 1
    record = {key: np.empty((len(models), last + 1))
              for key in ("v_tilde", "p", "d_v_tilde", "d_p", "a_cmd")}
    for k in range(last + 1):
        sample = run.sample()
        for key, value in record.items():
            value[:, k] = sample[key][:, 0]
        if k < last:
            run.advance()
    position = t / run.step[0]
    base = np.clip(np.floor(position).astype(np.int64), 0, last - 1)
    theta = position - base
    v_now = hermite(theta, run.step[0], record["v_tilde"][:, base],
                    record["v_tilde"][:, base + 1], record["d_v_tilde"][:, base],
                    record["d_v_tilde"][:, base + 1])
    p_now = hermite(theta, run.step[0], record["p"][:, base], record["p"][:, base + 1],
                    record["d_p"][:, base], record["d_p"][:, base + 1])
    p_lead, v_lead = r * np.sin(w * t), r * w * np.cos(w * t)
    outputs = []
    ahead_p, ahead_v = p_lead, v_lead
    for k, model in enumerate(models):
        delayed = None
        if model.actuation_delay > 0:
            delayed = run.delayed_command(k, t[None, :], record["a_cmd"][k][None, :])[0]
        signals = _vehicle_signals(model, ahead_p, ahead_v, v_now[k], p_now[k],
                                  delayed)
        outputs += [signals[name] for name in model.outputs]
        ahead_p, ahead_v = signals["p"], signals["v"]
    states = np.stack([x for k in range(len(models)) for x in (v_now[k], p_now[k])])
    return ct.TimeResponseData(
        t, np.array(outputs), states, np.stack([p_lead, v_lead]), issiso=False,
        output_labels=platoon.output_labels,
        state_labels=[f"{name}_{state}" for name in platoon.vehicle_names
                      for state in ("v_tilde", "p")],
        input_labels=list(models[0].inputs), sysname=platoon.name,
        title=f"Sinusoidal-leader response of {platoon.name} (fast platoon backend)")
