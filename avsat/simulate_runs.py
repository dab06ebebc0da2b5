"""The two simulation backends of `avsat.simulate`, on any saturated loop.

Each backend gives trajectories at output times and runs to a steady state
(period by period, `avsat.steady_state`):

* ``'fast'``: `avsat.fastsim.BatchIntegrator`, batched over the cases that
  share a step count, at most `BATCH_ROWS` at a time: a steady-state batch
  drops its decided cases at the end of each period and, once 1 /
  `REFILL_PARTS` of its rows is free, takes the next waiting cases in
  (`refill`). They start at leader phase 0 as every run does, and a case's
  arithmetic never involves another case, so each result is bit for bit
  that of the case run alone. The cases come in as a block of neighbouring
  grid points rather than a few at a time: runs of one age side by side
  take the compiled step's branches alike (in random order the seed's map
  costs the kernel 15 % more, and refilling every period 25-30 %);
* ``'control'``: `control.input_output_response` on the loop's
  `nonlinear_system` (its delays as Padé blocks), one case at a time.

What is watched in a steady-state run (`Watch`): p (its first harmonic is
F, its mean the DC offset), every other state of the loop (harmonic and mean
must settle too: a steady state is one whose whole state repeats), the delay
inputs (their first harmonics are the delay histories with which a run is
continued), and the acceleration command (the input of the saturation of
role ``'accel'``, before any delay, or the signal ``a_cmd``: the seed's
command, reported as ``final_accel_history``).
"""

import math

import control as ct
import numpy as np

from . import steady_state as ss
from .early_stop import EarlyVerdicts
from .fastsim import BatchIntegrator, hermite, steps_per_period, takes_compiled_step

__all__ = ["BATCH_ROWS", "NUMPY_BATCH_ROWS", "REFILL_PARTS", "Watch", "batch_width",
           "control_steady_states", "control_trajectories", "empty_results",
           "fast_steady_states", "fast_trajectories", "refill"]

#: Default settings of the control backend (see `avsat.simulate`).
CONTROL_SOLVER = {"method": "LSODA", "rtol": 1e-10, "atol": 1e-10,
                  "input_points_per_period": 8192}
#: Default ``max_step`` of the control backend, as a fraction of the period.
CONTROL_MAX_STEP_PER_PERIOD = 1 / 64
#: Periods per call of `control.input_output_response` in a steady-state run.
CONTROL_WINDOW_PERIODS = 4
#: Rows of a fast steady-state batch that takes the compiled step, refilled
#: from the waiting cases as its cases are decided: the working memory of a
#: sweep is that of this many cases, however large its grid. On the seed's
#: maps the compiled step ran as fast in batches of 4096 rows (refilled in
#: blocks) as in one batch of the grid.
BATCH_ROWS = 16384
#: The same for the numpy step, whose every operation has its overhead: it
#: took 1.26 times as long in 4096 rows (seed, 100 x 100 map) and about as
#: long in 16384 (200 x 200: 83.7 s against 87.2 s in one batch), but 117 s
#: against 77 s on the lagged loop's map (not side by side); at 65536 every
#: map up to 256 x 256 runs in one batch.
NUMPY_BATCH_ROWS = 65536
#: A batch takes waiting cases in once 1 / REFILL_PARTS of its rows is free
#: (see the module).
REFILL_PARTS = 4


def leader_signals(names, omega, amplitude, t):
    """The leader: ``R sin(w t)``, ``R w cos(w t)``, ``-R w^2 sin(w t)`` by name."""
    values = {"p_lead": lambda: amplitude * np.sin(omega * t),
              "v_lead": lambda: amplitude * omega * np.cos(omega * t),
              "a_lead": lambda: -(amplitude * omega * omega) * np.sin(omega * t)}
    return [values[name]() for name in names]


class Watch:
    """The signals of a loop that a steady-state run sums, per period.

    Attributes
    ----------
    states : list of int
        The states monitored besides p (every state that is not p itself).
    names : tuple of str
        `avsat.steady_state.PeriodSums` signal names: ``'p'``, ``'x<i>'``
        per monitored state, ``'r<k>'`` per delay input, and ``'cmd'`` for
        the acceleration command when it is not a delay input.
    stage_names : tuple of str
        The same signals by `avsat.loopplan.Stage` name: ``'p'``, the state
        labels, the delay inputs, the acceleration command.
    accel_key : str or None
        Summary key of the acceleration command's first harmonic.
    """

    def __init__(self, loop):
        view = self.view = loop.view
        c, d = view.signal_rows["p"]
        p_state = None
        if not np.any(d) and np.count_nonzero(c) == 1 and c[np.flatnonzero(c)[0]] == 1:
            p_state = int(np.flatnonzero(c)[0])
        self.states = [i for i in range(view.n_states) if i != p_state]
        self.command = _accel_command(loop)
        names = ["p", *(f"x{i}" for i in self.states),
                 *(f"r{k}" for k in range(view.q))]
        self.accel_key = None
        if self.command in view.delay_inputs:
            self.accel_key = f"r{view.delay_inputs.index(self.command)}_harmonic"
        elif self.command is not None:
            names.append("cmd")
            self.accel_key = "cmd_harmonic"
        self.names = tuple(names)
        #: The same signals by `avsat.loopplan.Stage` name, in `names` order
        #: (what `BatchIntegrator.advance_summed` samples).
        self.stage_names = ("p", *(view.state_labels[i] for i in self.states),
                            *view.delay_inputs,
                            *((self.command,) if "cmd" in self.names else ()))

    def monitored(self, omega):
        """``(name, ratio)`` of each monitored state for `SteadyStateMonitor`.

        The ratio is the state's linear response per unit of p at omega,
        ``|X(j omega)| / |T(j omega)|`` (omega for the seed's ``v_tilde``);
        1 where that is not a positive finite number.
        """
        if not self.states:
            return []
        view = self.view
        G = view.frequency_matrices(omega, outputs=("p",))
        w = view.leader_vector(G.s)[:, :, None]
        if view.m:
            through = np.linalg.solve(np.eye(view.m) - G.yu, G.yw @ w)
            X = (G.xw @ w + G.xu @ through)[:, :, 0]
            T = (G.zw @ w + G.zu @ through)[:, 0, 0]
        else:
            X, T = (G.xw @ w)[:, :, 0], (G.zw @ w)[:, 0, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.abs(X) / np.abs(T)[:, None]
        ratio = np.where(np.isfinite(ratio) & (ratio > 0), ratio, 1.0)
        return [(f"x{i}", ratio[:, i]) for i in self.states]


def _accel_command(loop):
    """The acceleration command: the accel saturation's input, before any delay.

    Without a bounded acceleration limit (no ``'accel'`` role), the signal
    named ``a_cmd`` if the loop has one (the seed's command), else None.
    """
    view = loop.view
    role = view.roles.get("accel")
    if role is None:
        return "a_cmd" if "a_cmd" in view.signal_rows else None
    delayed = {block.output: block.input for block in loop.delay_blocks}
    signal = view.saturation_inputs[role]
    while signal in delayed:
        signal = delayed[signal]
    return signal if signal in view.signal_rows else None


def empty_results(n, n_states=0, n_delays=0, max_order=1):
    """Result arrays of n steady-state runs (NaN until stored)."""
    return {"response": np.full(n, np.nan, dtype=complex),
            "cycle": np.full((n, max_order), np.nan, dtype=complex),
            "status": np.zeros(n, dtype=np.int8),
            "order": np.zeros(n, dtype=np.int64),
            "thd": np.full(n, np.nan), "periods": np.zeros(n, dtype=np.int64),
            "dc_offset": np.full(n, np.nan), "change": np.full(n, np.inf),
            "state_end": np.full((n, n_states), np.nan),
            "delay_history": np.full((n, n_delays), np.nan, dtype=complex),
            "accel_history": np.full(n, np.nan, dtype=complex),
            "multiplier": np.full(n, np.nan, dtype=complex)}


def _store(results, rows, monitor, summary, amplitude, state, picked, watch,
           verdicts):
    """Write the decided cases `picked` (indices into the batch) at `rows`.

    `state` is the batch's state at the end of the last period, (n_states,
    n_batch); `verdicts` the batch's `EarlyVerdicts` or None.
    """
    index = rows[picked]
    response, thd = ss.response_from_sums(
        {key: value[picked] for key, value in summary.items()}, amplitude[picked])
    status = monitor.status[picked]
    periodic = status == ss.PERIODIC
    results["response"][index] = np.where(periodic, response, np.nan)
    results["thd"][index] = np.where(periodic, thd, np.nan)
    results["dc_offset"][index] = np.where(periodic, summary["p_mean"][picked], np.nan)
    results["status"][index] = status
    results["order"][index] = monitor.order[picked]
    results["periods"][index] = monitor.age[picked]
    results["change"][index] = monitor.change[picked]
    results["state_end"][index] = state[:, picked].T
    if verdicts is not None:
        results["multiplier"][index] = verdicts.multiplier[picked]
    q = results["delay_history"].shape[1]
    if q:
        results["delay_history"][index] = np.stack(
            [summary[f"r{k}_harmonic"][picked] for k in range(q)], axis=1)
    if watch.accel_key is not None:
        results["accel_history"][index] = summary[watch.accel_key][picked]
    # F of each period of a subharmonic cycle, oldest first, NaN-padded to
    # max_order: what tells two subharmonic steady states apart.
    width = results["cycle"].shape[1]
    recent = monitor.recent("p_harmonic", width)[picked] / amplitude[picked, None]
    subharmonic = status == ss.SUBHARMONIC
    orders = monitor.order[picked]
    cycle = np.full((picked.size, width), np.nan, dtype=complex)
    for row in np.flatnonzero(subharmonic):
        cycle[row, :orders[row]] = recent[row, width - orders[row]:]
    results["cycle"][index] = cycle


# --------------------------------------------------------------------------
# fast backend


def _batches(loop, omega, options):
    """``(step count, rows)`` of the cases that share a step count."""
    counts = steps_per_period(loop, omega, minimum=options["steps_per_period"],
                              max_step=options["max_step"])
    for count in np.unique(counts):
        yield int(count), np.flatnonzero(counts == count)


def fast_trajectories(loop, omega, amplitude, state, history, timepts, options,
                      outputs):
    """Signals and states of every case at `timepts`.

    `state` (n_cases, n_states) and `history` (n_cases, q) start the runs.
    Returns ``(signals, states)``: a dict of (n_cases, n_t) arrays for the
    names in `outputs`, and the states (n_states, n_cases, n_t).
    """
    view = loop.view
    n = view.n_states
    out = {name: np.empty((omega.size, timepts.size)) for name in outputs}
    states = np.empty((n, omega.size, timepts.size))
    for count, rows in _batches(loop, omega, options):
        run = BatchIntegrator(loop, omega[rows], amplitude[rows], count,
                              initial_state=state[rows].T,
                              delay_history=history[rows].T,
                              compiled=options.get("compiled"))
        last = math.ceil(float(np.max(timepts[-1] / run.step))) + 1
        record_x, record_dx, record_r = run.recorded(last)
        position = timepts[None, :] / run.step[:, None]
        base = np.clip(np.floor(position).astype(np.int64), 0, last - 1)
        theta = position - base
        at = np.arange(rows.size)[:, None]
        x_now = hermite(theta, run.step[:, None], record_x[:, at, base],
                        record_x[:, at, base + 1], record_dx[:, at, base],
                        record_dx[:, at, base + 1])
        times = np.broadcast_to(timepts, (rows.size, timepts.size))
        delayed = run.delayed_outputs(times, list(record_r))
        w, r = omega[rows, None], amplitude[rows, None]
        leader = leader_signals(("p_lead", "v_lead", "a_lead"), w, r, timepts)
        stage = run.plan.evaluate(x_now, tuple(leader), delayed)
        for name in outputs:
            out[name][rows] = stage[name]
        states[:, rows] = x_now
    return out, states


def _open_batch(loop, omega, amplitude, state, history, count, settings, watch):
    """A batch of cases from their initial states: (integrator, [monitor],
    early verdicts or None)."""
    run = BatchIntegrator(loop, omega, amplitude, count, initial_state=state.T,
                          delay_history=history.T, compiled=settings.get("compiled"))
    monitor = ss.SteadyStateMonitor(omega, amplitude, rtol=settings["rtol"],
                                    max_order=settings["max_order"],
                                    monitored=watch.monitored(omega))
    return run, [monitor], _verdicts(loop, omega.size, settings)


def fast_steady_states(loop, omega, amplitude, state, history, settings, progress):
    """Run each case to its steady state with the fast backend (see the module).

    The cases that share a step count run as one batch of at most
    `BATCH_ROWS` rows (the whole group for a loop with delays, whose delay
    lines keep absolute times). At the end of a period a batch drops its
    decided cases and takes the next waiting ones into the freed rows; they
    start at leader phase 0 like every run, so each case's trajectory and
    verdict are those of a run on its own, whatever batch it shares.
    """
    view = loop.view
    watch = Watch(loop)
    results = empty_results(omega.size, view.n_states, view.q, settings["max_order"])
    for count, group in _batches(loop, omega, settings):
        width = batch_width(loop, group.size, settings.get("compiled"))
        rows, waiting = group[:width], group[width:]

        def open_rows(taken, count=count):
            return _open_batch(loop, omega[taken], amplitude[taken], state[taken],
                               history[taken], count, settings, watch)

        run, monitors, verdicts = open_rows(rows)
        (monitor,) = monitors
        sums = ss.PeriodSums(rows.size, count, watch.names)
        while rows.size:
            sums.reset(rows.size)
            run.advance_summed(sums, watch.stage_names)
            summary = sums.summary()
            decided = monitor.update(summary)
            if verdicts is not None:
                decided |= verdicts.mark(monitor, run.omega, run.amplitude, run.x)
            spent = monitor.age >= settings["max_periods"]
            if spent.any():
                monitor.give_up(spent)
                decided |= spent
            if decided.any():
                picked = np.flatnonzero(decided)
                _store(results, rows, monitor, summary, run.amplitude, run.x, picked,
                       watch, verdicts)
                if progress is not None:
                    progress(picked.size)
                keep = ~decided
                rows = rows[keep]
                run.select(keep)
                monitor.select(keep)
                if verdicts is not None:
                    verdicts.select(keep)
                rows, waiting = refill(rows, waiting, width, (run, monitors, verdicts),
                                       open_rows)
    return results


def batch_width(loop, cases, compiled=None):
    """Rows of a batch for `cases` cases of a loop: at most `BATCH_ROWS`
    (`NUMPY_BATCH_ROWS` for the numpy step; `compiled` as for
    `BatchIntegrator`), all of them for a loop with delays (its delay lines
    cannot admit)."""
    if loop.view.q:
        return cases
    rows = BATCH_ROWS if takes_compiled_step(loop, compiled) else NUMPY_BATCH_ROWS
    return min(rows, cases)


def refill(rows, waiting, width, batch, open_rows):
    """Take waiting cases into a batch's free rows: the new (rows, waiting).

    `batch` is ``(integrator, monitors, early verdicts or None)``, and
    ``open_rows(taken)`` the same for the cases `taken`, which each part of
    the batch admits. Nothing is taken until 1 / `REFILL_PARTS` of the
    `width` rows is free, or every waiting case fits.
    """
    free = width - rows.size
    if not waiting.size or free < min(max(1, width // REFILL_PARTS), waiting.size):
        return rows, waiting
    taken, waiting = waiting[:free], waiting[free:]
    (run, monitors, verdicts), (new_run, new_monitors, new_verdicts) = (
        batch, open_rows(taken))
    run.admit(new_run)
    for monitor, new in zip(monitors, new_monitors, strict=True):
        monitor.admit(new)
    if verdicts is not None:
        verdicts.admit(new_verdicts)
    return np.concatenate([rows, taken]), waiting


def _verdicts(loop, size, settings):
    """The batch's `EarlyVerdicts` with ``early_stop``, else None."""
    if not settings.get("early_stop", False):
        return None
    return EarlyVerdicts(loop, size, rtol=settings["rtol"],
                         max_periods=settings["max_periods"],
                         max_order=settings["max_order"])


# --------------------------------------------------------------------------
# control backend


class _ControlLoop:
    """The python-control system of a loop and where its signals are."""

    def __init__(self, loop, pade_order):
        self.loop = loop
        view = loop.view
        self.system = loop.nonlinear_system(pade_order=pade_order)
        labels = list(self.system.state_labels)
        self.state_rows = [labels.index(label) for label in view.state_labels]
        self.pade = []
        for name in view.delay_names:
            block = next(s for s in self.system.syslist if s.name == name)
            self.pade.append((block, [labels.index(label)
                                      for label in block.state_labels]))
        self.outputs = list(self.system.output_labels)

    def output_row(self, name):
        if name not in self.outputs:
            raise ValueError(f"the control backend needs the signal {name!r} among "
                             f"the system's outputs {self.outputs}")
        return self.outputs.index(name)

    def initial(self, omega, state, history):
        """The full initial state: the loop's states, the Padé states on the history.

        Each Padé block starts on its periodic response to its input
        ``Im(H exp(j omega t))`` (H the delay's history phasor), at t = 0.
        """
        x = np.zeros(self.system.nstates)
        x[self.state_rows] = state
        for (block, rows), phasor in zip(self.pade, history, strict=True):
            n = block.nstates
            response = np.linalg.solve(1j * omega * np.eye(n) - block.A,
                                       block.B[:, 0] * phasor)
            x[rows] = response.imag
        return x

    def run(self, omega, amplitude, state, history, t_eval, options, full_state=None):
        """One `control.input_output_response` call from ``t_eval[0]``."""
        solver = options["solver"]
        period = 2 * np.pi / omega
        start, stop = float(t_eval[0]), float(t_eval[-1])
        points = int(solver["input_points_per_period"])
        count = max(2, math.ceil((stop - start) / period * points) + 1)
        times = np.linspace(start, stop, count)
        inputs = leader_signals(self.loop.exogenous_inputs, omega, amplitude, times)
        if full_state is None:
            full_state = self.initial(omega, state, history)
        max_step = options["max_step"] or CONTROL_MAX_STEP_PER_PERIOD * period
        return ct.input_output_response(
            self.system, times, inputs, full_state, t_eval=t_eval,
            solve_ivp_method=solver["method"],
            solve_ivp_kwargs={"rtol": solver["rtol"], "atol": solver["atol"],
                              "max_step": max_step})


def control_trajectories(loop, omega, amplitude, state, history, timepts, options,
                         outputs):
    """As `fast_trajectories`, with `control.input_output_response`.

    Returns ``(signals, states, state_labels)``; the states include the
    Padé blocks'.
    """
    control = _ControlLoop(loop, options["pade_order"])
    system = control.system
    out = {name: np.empty((omega.size, timepts.size)) for name in outputs}
    states = np.empty((system.nstates, omega.size, timepts.size))
    t_eval = timepts if timepts[0] == 0 else np.concatenate([[0.0], timepts])
    skip = t_eval.size - timepts.size
    rows = [control.output_row(name) for name in outputs]
    for i in range(omega.size):
        resp = control.run(omega[i], amplitude[i], state[i], history[i], t_eval,
                           options)
        if not resp.success:
            raise RuntimeError(f"control backend failed at omega={omega[i]!r}, "
                               f"R={amplitude[i]!r}: {resp.message}")
        for name, row in zip(outputs, rows, strict=True):
            out[name][i] = resp.outputs[row][skip:]
        states[:, i] = resp.states[:, skip:]
    return out, states, list(system.state_labels)


def control_steady_states(loop, omega, amplitude, state, history, settings, progress):
    """Run each case to its steady state with the control backend."""
    view = loop.view
    watch = Watch(loop)
    control = _ControlLoop(loop, settings["pade_order"])
    p_row = control.output_row("p")
    delay_rows = [control.output_row(name) for name in view.delay_inputs]
    command_row = control.output_row(watch.command) if "cmd" in watch.names else None
    watched_states = [control.state_rows[i] for i in watch.states]
    results = empty_results(omega.size, view.n_states, view.q, settings["max_order"])
    samples = settings["steps_per_period"] or 256
    for i in range(omega.size):
        w, r = omega[i], amplitude[i]
        period = 2 * np.pi / w
        monitor = ss.SteadyStateMonitor(omega[i:i + 1], amplitude[i:i + 1],
                                        rtol=settings["rtol"],
                                        max_order=settings["max_order"],
                                        monitored=watch.monitored(omega[i:i + 1]))
        sums = ss.PeriodSums(1, samples, watch.names)
        verdicts = _verdicts(loop, 1, settings)
        full_state, done = None, 0
        while True:
            window = min(CONTROL_WINDOW_PERIODS, settings["max_periods"] - done)
            t_eval = period * (done + np.arange(window * samples + 1) / samples)
            resp = control.run(w, r, state[i], history[i], t_eval, settings,
                               full_state=full_state)
            if not resp.success:
                raise RuntimeError(f"control backend failed at omega={w!r}, "
                                   f"R={r!r}: {resp.message}")
            y, x = resp.outputs, resp.states
            for k in range(window):
                sums.reset(1)
                for j in range(samples):
                    at = slice(k * samples + j, k * samples + j + 1)
                    values = [y[p_row, at], *(x[row, at] for row in watched_states),
                              *(y[row, at] for row in delay_rows)]
                    if command_row is not None:
                        values.append(y[command_row, at])
                    sums.add(j, *values)
                summary = sums.summary()
                decided = monitor.update(summary)
                done += 1
                end = x[control.state_rows, (k + 1) * samples]
                if verdicts is not None:
                    decided |= verdicts.mark(monitor, omega[i:i + 1],
                                               amplitude[i:i + 1], end[:, None])
                if done == settings["max_periods"] and not decided[0]:
                    monitor.give_up()
                    decided[0] = True
                if decided[0]:
                    _store(results, np.array([i]), monitor, summary, np.array([r]),
                           end[:, None], np.array([0]), watch, verdicts)
                    break
            if decided[0]:
                break
            full_state = x[:, -1]
        if progress is not None:
            progress(1)
    return results
