"""Nonlinear time-domain simulation of any saturated loop under a sinusoidal leader.

The leader is ``p_lead = R sin(omega t)``, ``v_lead = R omega cos(omega t)``,
``a_lead = -R omega^2 sin(omega t)`` from ``t = 0`` (each loop reads the ones
it uses, `SaturatedLoop.exogenous_inputs`). Two backends run the same loop
definition (`avsat.simulate_runs`):

``'fast'``
    `avsat.fastsim.BatchIntegrator`: a batched RK4 in numpy on the loop's
    compiled view (`SaturatedLoop.view`, the matrices and `Saturation`
    objects behind `SaturatedLoop.nonlinear_system`), with steps split at
    the saturations' switching times and every delay exact on a history
    buffer. Each case takes a fixed number N of steps per period of its own
    leader, ``N = max(steps_per_period, T / max_step, 5 T / delay)`` rounded
    up onto a fixed ladder, so a case's result never depends on the other
    cases of its batch. Where numba is installed, a loop without delays
    takes its steps in the compiled kernel of `avsat.compiled` (the same
    operations, a whole period per call; ``AVSAT_COMPILED=0`` keeps numpy).
``'control'``
    `control.input_output_response` on `SaturatedLoop.nonlinear_system`
    (each delay as its Padé block of order `pade_order`), one case at a time.
    The solver settings are `CONTROL_SOLVER` unless `solver_options` says
    otherwise: ``method='LSODA'``, ``rtol=1e-10``, ``atol=1e-10`` (error
    control rejects the steps that straddle a saturation switch, which is
    what resolves it) and ``max_step = T / 64``. LSODA was the fastest of
    RK45, DOP853, Radau and LSODA at these tolerances without delay and
    agrees with DOP853 at ``rtol = 1e-12`` to 1e-9; on the Padé loop of a
    delayed model RK45 was about 5 times faster (pass
    ``solver_options={'method': 'RK45'}``). python-control interpolates
    the input linearly between time points, so the leader is given on
    ``input_points_per_period = 8192`` points per period (interpolation error
    ``(2 pi / 8192)^2 / 8 = 7e-8`` of R).

States are in the loop's order, ``loop.view.state_labels`` (the seed's
``(v_tilde, p)``, and ``a`` with an actuator lag); a delay's history before
``t = 0`` is the phasor H of its input, ``r(t) = Im(H exp(j omega t))``
(``accel_history`` is the seed's name for the one delay of its loop).

`simulated_frequency_response` runs each case to its periodic steady state
and reports ``F = p / p_lead`` from the first harmonic of p over one period;
`avsat.steady_state` says how a steady state is recognised, and how
subharmonic, unsettled and diverging responses are told apart, and
`avsat.simulate_runs` which signals are watched (p and every state). The
fast backend runs the cases that share a step count in batches of at most
`avsat.simulate_runs.BATCH_ROWS` rows, which take waiting cases into the
rows their decided cases free (continuous batching; one batch per step
count for a loop with delays): every array is the same bit for bit, and the
working memory is that of one batch, not of the grid.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import control as ct
import numpy as np

from . import compiled as compiled_step
from . import simulate_runs as runs
from . import steady_state as ss
from .budget import check_steps, resolve_budget, simulation_work
from .early_stop import checked_flag
from .parallel import BATCHES_PER_WORKER, map_columns
from .progress import CountingExecutor, ProgressBar
from .response import NonlinearFrequencyResponse
from .simulate_runs import (
    CONTROL_MAX_STEP_PER_PERIOD,
    CONTROL_SOLVER,
    CONTROL_WINDOW_PERIODS,
)
from .simulate_states import (
    SAME_STEADY_STATE,
    SimulatedSteadyState,
    _candidate_starts,
    _distinct_states,
    _same,  # noqa: F401  (the merging rule, for the tests)
)

if TYPE_CHECKING:
    from concurrent.futures import Executor

    import numpy.typing as npt

    from .loop import SaturatedLoop

__all__ = [
    "BACKENDS",
    "CONTROL_MAX_STEP_PER_PERIOD",
    "CONTROL_SOLVER",
    "CONTROL_WINDOW_PERIODS",
    "SAME_STEADY_STATE",
    "SimulatedSteadyState",
    "frequency_sweep",
    "simulate_sinusoid",
    "simulated_frequency_response",
]

BACKENDS = ("fast", "control")

#: Default Padé order of the delay in the control backend.
DEFAULT_PADE_ORDER = 6
#: Default period budget of `simulated_frequency_response`.
DEFAULT_MAX_PERIODS = 400
#: Default output samples per period of the fastest leader (simulate_sinusoid).
DEFAULT_OUTPUT_POINTS = 128


# --------------------------------------------------------------------------
# validation


def _frequencies(omega, name="omega"):
    try:
        w = np.asarray(omega, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be real numbers [rad/s]") from None
    if w.size == 0:
        raise ValueError(f"{name} must not be empty")
    if not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ValueError(f"{name} must be finite and > 0 [rad/s]")
    return w


def _amplitudes(amplitude, *, strict):
    try:
        r = np.asarray(amplitude, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("amplitude must be real numbers [m]") from None
    if r.size == 0:
        raise ValueError("amplitude must not be empty")
    bad = (r <= 0) if strict else (r < 0)
    if not np.all(np.isfinite(r)) or np.any(bad):
        raise ValueError(f"amplitude must be finite and {'> 0' if strict else '>= 0'}"
                         " [m]")
    return r


def _backend(backend):
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    return backend


def _options(model, backend, *, steps_per_period_, max_step, solver_options,
             pade_order, compiled=None):
    """Validated integration options as a plain (picklable) dict."""
    if compiled is not None and backend != "fast":
        raise ValueError("compiled applies to backend='fast' only")
    compiled = compiled_step.checked_choice(
        compiled, refused=compiled_step.DELAYED if model.view.q else None)
    if steps_per_period_ is not None:
        if (not isinstance(steps_per_period_, (int, np.integer))
                or isinstance(steps_per_period_, bool) or steps_per_period_ < 8):
            raise ValueError(
                f"steps_per_period must be an integer >= 8, got {steps_per_period_!r}")
        steps_per_period_ = int(steps_per_period_)
    if max_step is not None:
        max_step = float(max_step)
        if not (math.isfinite(max_step) and max_step > 0):
            raise ValueError(f"max_step must be finite and > 0 [s], got {max_step!r}")
    solver = dict(CONTROL_SOLVER)
    if solver_options is not None:
        if backend != "control":
            raise ValueError("solver_options applies to backend='control' only")
        unknown = set(solver_options) - set(CONTROL_SOLVER)
        if unknown:
            raise TypeError(f"solver_options: unexpected key(s) {sorted(unknown)}; "
                            f"known: {sorted(CONTROL_SOLVER)}")
        solver.update(solver_options)
        if int(solver["input_points_per_period"]) < 16:
            raise ValueError("solver_options['input_points_per_period'] must be >= 16")
    if not (isinstance(pade_order, (int, np.integer)) and pade_order >= 1):
        raise ValueError(f"pade_order must be an integer >= 1, got {pade_order!r}")
    return {"backend": backend, "steps_per_period": steps_per_period_,
            "max_step": max_step, "solver": solver, "pade_order": int(pade_order),
            "compiled": compiled}


def _initial_arrays(loop, initial_state, accel_history, shape, delay_history=None):
    """The initial states (n_cases, n_states) and delay histories (n_cases, q).

    `initial_state` has the states of ``loop.view.state_labels`` along its
    last axis, `delay_history` the phasors of the q delay inputs along its
    last axis; `accel_history` (the seed's name) is that of a loop's one
    delay, and is ignored by a loop without delay (as it always was).
    """
    view = loop.view
    n, q = view.n_states, view.q
    labels = ", ".join(view.state_labels)
    if initial_state is None or (isinstance(initial_state, str)
                                 and initial_state == "rest"):
        state = np.zeros((*shape, n))
    elif isinstance(initial_state, str):
        raise ValueError(f"initial_state must be None, 'rest' or an array of states "
                         f"({labels}) along the last axis, got {initial_state!r}")
    else:
        state = np.asarray(initial_state, dtype=float)
        if state.ndim == 0 or state.shape[-1] != n:
            raise ValueError(f"initial_state must have a last axis of length {n}: "
                             f"({labels})")
        if not np.all(np.isfinite(state)):
            raise ValueError("initial_state must be finite")
        try:
            state = np.broadcast_to(state, (*shape, n))
        except ValueError:
            raise ValueError(f"initial_state of shape {state.shape} does not "
                             f"broadcast to the batch shape {shape}") from None
    name = "accel_history"
    if accel_history is not None and delay_history is not None:
        raise ValueError("give delay_history or accel_history, not both")
    if accel_history is not None:
        if q > 1:
            raise ValueError(f"accel_history is for a loop with one delay; this one "
                             f"has {q} (use delay_history)")
        history = np.asarray(accel_history, dtype=complex)
        if q and not np.all(np.isfinite(history)):
            raise ValueError("accel_history must be finite")
        history = history[..., None][..., :q]
    elif delay_history is not None:
        name = "delay_history"
        history = np.asarray(delay_history, dtype=complex)
        if history.ndim == 0 or history.shape[-1] != q:
            raise ValueError(f"delay_history must have a last axis of length {q}: "
                             f"the delays {view.delay_names}")
        if not np.all(np.isfinite(history)):
            raise ValueError("delay_history must be finite")
    else:
        history = np.zeros((q,), dtype=complex)
    try:
        history = np.broadcast_to(history, (*shape, q))
    except ValueError:
        raise ValueError(f"{name} of shape {history.shape[:-1]} does not "
                         f"broadcast to the batch shape {shape}") from None
    cases = math.prod(shape)
    return state.reshape(cases, n).copy(), history.reshape(cases, q).copy()


# --------------------------------------------------------------------------
# simulate_sinusoid


def _default_timepts(omega, periods):
    if not (isinstance(periods, (int, float, np.integer, np.floating))
            and math.isfinite(periods) and periods > 0):
        raise ValueError(f"periods must be finite and > 0, got {periods!r}")
    longest, shortest = 2 * np.pi / np.min(omega), 2 * np.pi / np.max(omega)
    duration = periods * longest
    count = math.ceil(duration / shortest * DEFAULT_OUTPUT_POINTS) + 1
    count = min(100_001, count)
    return np.linspace(0.0, duration, count)


def _timepts(timepts):
    t = np.asarray(timepts, dtype=float)
    if t.ndim != 1 or t.size < 1:
        raise ValueError("timepts must be a non-empty 1-D array [s]")
    if not np.all(np.isfinite(t)) or t[0] < 0:
        raise ValueError("timepts must be finite and >= 0 [s] (the leader starts at 0)")
    if np.any(np.diff(t) <= 0):
        raise ValueError("timepts must be strictly increasing")
    return t


def simulate_sinusoid(
    model: SaturatedLoop,
    omega: npt.ArrayLike,
    amplitude: npt.ArrayLike,
    timepts: npt.ArrayLike | None = None,
    *,
    backend: str = "fast",
    initial_state: npt.ArrayLike | str | None = None,
    accel_history: npt.ArrayLike | None = None,
    delay_history: npt.ArrayLike | None = None,
    periods: float = 10,
    steps_per_period: int | None = None,
    max_step: float | None = None,
    solver_options: dict[str, Any] | None = None,
    pade_order: int = DEFAULT_PADE_ORDER,
    compiled: bool | None = None,
    max_steps: float | None = None,
) -> ct.TimeResponseData:
    """Time response of the loop to the leader ``p_lead = R sin(omega t)``.

    Parameters
    ----------
    model : SaturatedLoop
        Any loop (a `CarFollowingModel` included).
    omega : float or array_like
        Leader frequency [rad/s], > 0.
    amplitude : float or array_like
        Leader amplitude R [m], >= 0.
    timepts : array_like, optional
        Output times [s], strictly increasing, >= 0 (the run starts at 0
        whatever the first output time). Default: `periods` periods of the
        lowest frequency, 128 points per period of the highest (at most
        100001 points).
    backend : {'fast', 'control'}
        See the module notes.
    initial_state : array_like, optional
        The states at t = 0 in the order of ``model.view.state_labels``
        along the last axis (the seed's ``(v_tilde(0) [m/s], p(0) [m])``);
        broadcasts with `omega` and `amplitude`. Default (None or
        ``'rest'``): zeros.
    accel_history : complex or array_like, optional
        The seed's name for the history of a loop's one delay: ``a_cmd(t) =
        Im(H exp(j omega t))`` [m/s^2] for ``t < 0`` (``H = B_a exp(j
        phi_a)`` puts the history on a sinusoidal orbit). Ignored without a
        delay.
    delay_history : array_like of complex, optional
        Per delay (``model.view.delay_names``, along the last axis), the
        phasor H of its input ``r(t) = Im(H exp(j omega t))`` for t < 0.
        Default 0 (rest). The control backend starts each Padé block on the
        periodic response to its sinusoid.
    periods : float, optional
        Length of the default `timepts`, in periods of the lowest frequency.
    steps_per_period : int, optional
        Fast backend: least RK4 steps per period (default 256).
    max_step : float, optional
        Largest step [s]. Fast: default ``0.2 / |fastest eigenvalue|`` over
        the loop's modes (`avsat.fastsim.default_max_step`);
        control: default ``T / 64`` (passed to `scipy.integrate.solve_ivp`).
    solver_options : dict, optional
        Control backend: keys of `CONTROL_SOLVER` (``method``, ``rtol``,
        ``atol``, ``input_points_per_period``).
    pade_order : int, optional
        Control backend with delay: order of the Padé approximant (default 6).
    compiled : None, True or False, optional
        Fast backend: take the steps in the compiled kernel of
        `avsat.compiled` (same results; see `avsat.compiled.checked_choice`).
        None (the default) does where numba is installed, the loop has no
        delay and its kernel compiles in seconds
        (`avsat.compiled.worth_compiling`), unless ``AVSAT_COMPILED=0``;
        True always (an error where it cannot); False never.
    max_steps : float, optional
        Budget of integration steps (default `avsat.budget.MAX_STEPS`, 1e10;
        ``math.inf`` for none). The work is estimated before the run
        (`avsat.budget.simulation_work`: steps per period times periods,
        each batch counting at least 256 cases) and refused past it.

    Returns
    -------
    control.TimeResponseData
        Outputs: the loop's signals, ``model.system_outputs`` (for a
        `CarFollowingModel` its ``outputs``: ``p`` [m], ``v`` [m/s]
        (saturated oscillatory speed), ``a_cmd``, ``a`` [m/s^2] (commanded
        and saturated acceleration), ``v_tilde`` [m/s], and the lag's
        signals); inputs ``model.exogenous_inputs`` (``p_lead`` [m],
        ``v_lead`` [m/s], ``a_lead`` [m/s^2] where used); states
        ``model.view.state_labels`` (the control backend adds its Padé
        states). For a
        single case the arrays are ``(n_signals, n_t)``. For a batch the
        cases broadcast to ``batch_shape`` and are the traces, in C order:
        ``(n_signals, n_traces, n_t)``. Extra attributes: ``batch_shape``,
        ``omega`` and ``amplitude`` (per trace), ``backend``.

    Raises
    ------
    ValueError
        For invalid input, naming the parameter; for a run past the budget
        of `max_steps` (the message names what drives it and gives the
        estimate, e.g. ``omega=1e-06 rad/s`` with 10 periods).

    Notes
    -----
    Between its grid points the fast backend interpolates the state with the
    cubic Hermite dense output of RK4 (fourth order, second order inside a
    step that contains a switch) and evaluates the signals from it on the
    loop's view, so the saturated outputs never leave their limits.

    Examples
    --------
    >>> import numpy as np
    >>> from avsat.scenarios import default_model
    >>> model = default_model(accel=True)
    >>> resp = simulate_sinusoid(model, 2 * np.pi * 0.2, 20.0, periods=3)
    >>> resp.output_labels
    ['p', 'v', 'a_cmd', 'a', 'v_tilde']
    >>> bool(np.max(np.abs(resp.outputs['a'])) <= 5.0)
    True

    A batch over frequencies and amplitudes broadcasts:

    >>> resp = simulate_sinusoid(model, [[0.5], [1.0]], [5.0, 10.0, 20.0],
    ...                          np.linspace(0, 20, 201))
    >>> resp.batch_shape, resp.outputs.shape
    ((2, 3), (5, 6, 201))
    """
    _backend(backend)
    w = _frequencies(omega)
    r = _amplitudes(amplitude, strict=False)
    state = None if initial_state is None or isinstance(initial_state, str) else (
        np.asarray(initial_state, dtype=float))
    try:
        shape = np.broadcast_shapes(w.shape, r.shape,
                                    () if state is None or state.ndim == 0
                                    else state.shape[:-1])
    except ValueError:
        raise ValueError(f"omega {w.shape}, amplitude {r.shape} and initial_state "
                         "do not broadcast together") from None
    options = _options(model, backend, steps_per_period_=steps_per_period,
                       max_step=max_step, solver_options=solver_options,
                       pade_order=pade_order, compiled=compiled)
    state0, history = _initial_arrays(model, initial_state, accel_history, shape,
                                      delay_history)
    w_all = np.broadcast_to(w, shape).ravel()
    r_all = np.broadcast_to(r, shape).ravel()
    t = _default_timepts(w_all, periods) if timepts is None else _timepts(timepts)
    check_steps(simulation_work(model, w_all, t[-1] * w_all / (2 * np.pi),
                                backend=backend, options=options,
                                periods_name="periods" if timepts is None
                                else "timepts"),
                max_steps, what="simulate_sinusoid")
    names = list(model.system_outputs)
    if backend == "fast":
        out, states = runs.fast_trajectories(model, w_all, r_all, state0, history, t,
                                             options, names)
        state_labels = list(model.view.state_labels)
    else:
        out, states, state_labels = runs.control_trajectories(
            model, w_all, r_all, state0, history, t, options, names)
    inputs = np.stack(runs.leader_signals(model.exogenous_inputs, w_all[:, None],
                                          r_all[:, None], t))
    outputs = np.stack([out[name] for name in names])
    if shape == ():
        outputs, inputs, states = outputs[:, 0], inputs[:, 0], states[:, 0]
        trace_labels = None
    else:
        trace_labels = [f"omega={wi:.6g} rad/s, R={ri:.6g} m"
                        for wi, ri in zip(w_all, r_all, strict=True)]
    resp = ct.TimeResponseData(
        t, outputs, states, inputs, issiso=False,
        output_labels=names, state_labels=state_labels,
        input_labels=list(model.exogenous_inputs), multi_trace=shape != (),
        trace_labels=trace_labels, sysname=model.name,
        title=f"Sinusoidal-leader response of {model.name} ({backend} backend)")
    resp.batch_shape = shape
    resp.omega, resp.amplitude, resp.backend = w_all, r_all, backend
    return resp


# --------------------------------------------------------------------------
# steady states


def _steady_state_chunk(omega, amplitude, state, history, model, settings,
                        progress=None):
    """Top-level chunk function for `avsat.parallel.map_columns`."""
    engine = (runs.fast_steady_states if settings["backend"] == "fast"
              else runs.control_steady_states)
    return engine(model, np.asarray(omega, dtype=float),
                  np.asarray(amplitude, dtype=float), np.asarray(state, dtype=float),
                  np.asarray(history, dtype=complex), settings, progress)


def _run_cases(model, omega, amplitude, state, history, settings, *, executor,
               chunk_size, progress):
    """Steady states of flat arrays of cases (fanned out when asked)."""
    n = omega.size
    arrays = [omega, amplitude, state, history]
    with ProgressBar(n, "avsat: simulated", enabled=progress) as bar:
        if executor is None:
            columns = map_columns(_steady_state_chunk, arrays, chunk_size=chunk_size,
                                  args=(model, settings, bar if progress else None),
                                  interleave=True)
        else:
            # Few batches for the fast backend (`BATCHES_PER_WORKER`); dealt
            # out in turn, they cost about the same.
            per_worker = BATCHES_PER_WORKER if settings["backend"] == "fast" else 4
            pool = CountingExecutor(executor, bar) if progress else executor
            columns = map_columns(_steady_state_chunk, arrays, executor=pool,
                                  chunk_size=chunk_size, args=(model, settings),
                                  interleave=True, per_worker=per_worker)
    return columns or runs.empty_results(0, model.view.n_states, model.view.q)


def _settings(model, backend, *, rtol, max_periods, max_order, steps_per_period_,
              max_step, solver_options, pade_order, early_stop=False, compiled=None):
    settings = _options(model, backend, steps_per_period_=steps_per_period_,
                        max_step=max_step, solver_options=solver_options,
                        pade_order=pade_order, compiled=compiled)
    rtol = float(rtol)
    if not (0 < rtol < 1):
        raise ValueError(f"rtol must be in (0, 1), got {rtol!r}")
    if not (isinstance(max_periods, (int, np.integer)) and max_periods >= 8):
        raise ValueError(f"max_periods must be an integer >= 8, got {max_periods!r}")
    if not (isinstance(max_order, (int, np.integer)) and max_order >= 1):
        raise ValueError(f"max_order must be an integer >= 1, got {max_order!r}")
    settings.update(rtol=rtol, max_periods=int(max_periods), max_order=int(max_order),
                    early_stop=checked_flag(early_stop))
    return settings


# --------------------------------------------------------------------------
# simulated_frequency_response


def _grid(omega, amplitude):
    w = _frequencies(omega)
    if w.ndim != 1:
        w = np.atleast_1d(w)
        if w.ndim != 1:
            raise ValueError("omega must be a scalar or 1-D [rad/s]")
    r = _amplitudes(amplitude, strict=True)
    if r.ndim > 1:
        raise ValueError("amplitude must be a scalar or 1-D [m]")
    shape = (w.size,) if r.ndim == 0 else (r.size, w.size)
    return w, r, shape


def simulated_frequency_response(
    model: SaturatedLoop,
    omega: npt.ArrayLike,
    amplitude: npt.ArrayLike,
    *,
    backend: str = "fast",
    initial_state: npt.ArrayLike | str | None = None,
    accel_history: npt.ArrayLike | None = None,
    delay_history: npt.ArrayLike | None = None,
    rtol: float = 1e-5,
    max_periods: int = DEFAULT_MAX_PERIODS,
    max_order: int = 4,
    early_stop: bool = True,
    steps_per_period: int | None = None,
    max_step: float | None = None,
    solver_options: dict[str, Any] | None = None,
    pade_order: int = DEFAULT_PADE_ORDER,
    compiled: bool | None = None,
    executor: Executor | None = None,
    chunk_size: int | None = None,
    progress: bool = False,
    max_steps: float | None = None,
) -> NonlinearFrequencyResponse:
    """Frequency response ``F = p / p_lead`` from simulation to steady state.

    Each grid point is simulated, period by period, until its steady state is
    recognised (`avsat.steady_state`); F is the first harmonic of p over the
    last period relative to ``p_lead = R sin(wt)``. A point that is not
    periodic within `max_periods` is NaN with ``converged = False``, and its
    `kind` says why.

    Parameters
    ----------
    model : SaturatedLoop
        Any loop (a `CarFollowingModel` included).
    omega : float or array_like
        Frequencies [rad/s], > 0, scalar or 1-D.
    amplitude : float or array_like
        Leader amplitudes R [m], > 0, scalar or 1-D.
    backend : {'fast', 'control'}
        See the module notes of `avsat.simulate`.
    initial_state : None, 'rest', 'candidates' or array_like
        Start from rest (default), from states broadcast to the grid (the
        loop's ``view.state_labels`` along the last axis; the seed's
        ``(v_tilde, p)`` pairs), or ``'candidates'``: from rest and from the
        orbit predicted by every candidate of `avsat.oscillation_candidates`
        (its `initial_state` and, with delays, its `delay_phasors` as the
        histories). Every distinct steady state reached is then listed in
        `candidates`; F, `converged` and the other arrays are those of the
        run from rest.
    accel_history, delay_history : array_like of complex, optional
        History phasors of the delay inputs before ``t = 0`` (see
        `simulate_sinusoid`), broadcast to the grid; not with 'candidates'.
    rtol : float, optional
        Relative tolerance on the settled first harmonic (default 1e-5). It
        must exceed about 1000 times the integrator's noise per period
        (fast backend ~1e-14; control backend its solver ``rtol``, 1e-10 by
        default), or the point will not be recognised as settled.
    max_periods : int, optional
        Period budget per point (default 400).
    max_order : int, optional
        Largest subharmonic order recognised (default 4).
    early_stop : bool, optional
        Stop a run early where the exact orbit that holds it shows that it
        cannot settle in the budget (default True): it ends within 100
        periods, instead of running its whole budget, with kind
        ``'neutral'`` (the orbit's largest Floquet multiplier within 1e-3
        of modulus 1: windup, or turning about it), ``'quasi-periodic'``
        (turning about an unstable orbit) or ``'slow'`` (contracting onto
        an attracting orbit too slowly to settle in the budget). Every run
        that settles gives the same result either way; see
        `avsat.early_stop` (a loop with delays is never stopped early).
        False runs every unsettled point to `max_periods`.
    steps_per_period, max_step, solver_options, pade_order, compiled
        Integration settings; see `simulate_sinusoid`. For the control
        backend `steps_per_period` is the number of output samples per period
        (default 256).
    executor : concurrent.futures.Executor, optional
        Fan the grid out in chunks (`avsat.parallel.map_columns`); the result
        equals the serial one bit for bit.
    chunk_size : int, optional
        Points per chunk. Default with an executor: two chunks per worker
        for the fast backend (`avsat.parallel.BATCHES_PER_WORKER`: a batch
        costs less per case the larger it is, and the executor hands the
        chunks out as its workers come free), about four per worker for the
        control backend. The points are dealt out to the chunks in turn
        (``interleave=True`` of `map_columns`), so each chunk samples the
        whole grid and they cost about the same.
    progress : bool, optional
        A tqdm bar of the cases done, on stderr (`avsat.progress`); off by
        default.
    max_steps : float, optional
        Budget of integration steps (default `avsat.budget.MAX_STEPS`,
        1e10; ``math.inf`` for none), against the worst case: every case
        runs all `max_periods` (`avsat.budget.simulation_work`). A grid past
        it is refused with a `ValueError` that names what drives the work
        (a delay, a fast mode of the loop, a low frequency, the size of the
        grid) before anything runs.

    Returns
    -------
    NonlinearFrequencyResponse
        ``method='simulation'``, shaped ``(n_amplitude, n_omega)`` (squeezed
        for a scalar amplitude), with ``converged`` and the extra arrays
        ``kind`` (str: 'periodic', 'subharmonic', 'not settled', 'diverged',
        or an early verdict: 'neutral', 'quasi-periodic', 'slow'),
        ``verdict_multiplier`` (complex; for an early verdict, the Floquet
        multiplier of largest modulus of the exact orbit behind it; NaN
        otherwise),
        ``subharmonic_order`` (1 periodic, m for m-periodic, 0 otherwise),
        ``thd`` (total harmonic distortion of p), ``periods`` (periods
        simulated), ``dc_offset`` (mean of p [m]), ``change`` (last
        extrapolated relative change of the harmonics), ``final_state``
        (the states at the end of the last period, leader phase 0, shaped
        ``(..., n_states)``; a valid `initial_state` to continue from),
        ``final_delay_history`` (first harmonic of each delay input over the
        last period, shaped ``(..., q)``, a valid `delay_history`) and
        ``final_accel_history`` (first harmonic of the acceleration command,
        the input of the ``'accel'`` saturation before any delay: the seed's
        ``a_cmd``, a valid `accel_history`; NaN for a loop without that
        role). With
        ``initial_state='candidates'``: ``candidates`` (per point a list of
        `SimulatedSteadyState`) and ``multivalued`` (more than one).

    Examples
    --------
    >>> import numpy as np
    >>> from avsat.scenarios import default_model
    >>> model = default_model(accel=True, velocity=True)
    >>> w = 2 * np.pi * np.array([0.2, 0.3])
    >>> resp = simulated_frequency_response(model, w, 20.0)
    >>> resp.converged.tolist(), resp.kind.tolist()
    ([True, True], ['periodic', 'periodic'])
    >>> np.round(resp.magnitude, 4)
    array([0.2013, 0.0895])

    Both settled within a small part of the 400-period budget (a few tens of
    periods each; the count depends on how fast the transient decays):

    >>> bool(np.all((resp.periods >= 8) & (resp.periods <= 100)))
    True

    At 0.1 Hz the same leader gives no periodic steady state, and no number:
    the exact orbit that holds the run is neutral (see `avsat.orbits`), which
    stops it early (`avsat.early_stop`); without that it runs its budget:

    >>> resp = simulated_frequency_response(model, 2 * np.pi * 0.1, 20.0)
    >>> resp.kind.tolist(), resp.complex.tolist(), resp.periods.tolist()
    (['neutral'], [(nan+0j)], [75])
    >>> resp = simulated_frequency_response(model, 2 * np.pi * 0.1, 20.0,
    ...                                     max_periods=40, early_stop=False)
    >>> resp.kind.tolist(), resp.periods.tolist()
    (['not settled'], [40])
    """
    w, r, shape = _grid(omega, amplitude)
    settings = _settings(model, _backend(backend), rtol=rtol, max_periods=max_periods,
                         max_order=max_order, steps_per_period_=steps_per_period,
                         max_step=max_step, solver_options=solver_options,
                         pade_order=pade_order, early_stop=early_stop,
                         compiled=compiled)
    grid_w = np.broadcast_to(w, shape).ravel()
    grid_r = np.broadcast_to(r[..., None] if r.ndim else r, shape).ravel()
    resolve_budget(max_steps, 0, "max_steps")

    def check(omegas):
        check_steps(simulation_work(model, omegas, settings["max_periods"],
                                    backend=settings["backend"], options=settings),
                    max_steps, what="simulated_frequency_response")

    check(grid_w)
    want_candidates = isinstance(initial_state, str) and initial_state == "candidates"
    if want_candidates and (accel_history is not None or delay_history is not None):
        raise ValueError("accel_history cannot be combined with "
                         "initial_state='candidates' (the candidates set it)")
    state0, history = _initial_arrays(model, None if want_candidates else initial_state,
                                      accel_history, shape, delay_history)
    start = np.full(grid_w.size, -1)
    point = np.arange(grid_w.size)
    if want_candidates:
        starts = _candidate_starts(model, grid_w, grid_r)
        extra = [(i, k, s) for i, found in enumerate(starts)
                 for k, s in enumerate(found)]
        if extra:
            point = np.concatenate([point, [i for i, _, _ in extra]])
            start = np.concatenate([start, [k for _, k, _ in extra]])
            state0 = np.concatenate([state0, [s[0] for _, _, s in extra]])
            history = np.concatenate([history, [s[1] for _, _, s in extra]])
            check(grid_w[point])
    results = _run_cases(model, grid_w[point], grid_r[point], state0, history,
                         settings, executor=executor, chunk_size=chunk_size,
                         progress=progress)
    rest = slice(0, grid_w.size)
    status = results["status"][rest]
    converged = status == ss.PERIODIC
    extra_arrays = {
        "kind": np.asarray(ss.KINDS, dtype=object)[status].astype(str).reshape(shape),
        "subharmonic_order": results["order"][rest].reshape(shape),
        "thd": results["thd"][rest].reshape(shape),
        "periods": results["periods"][rest].reshape(shape),
        "dc_offset": results["dc_offset"][rest].reshape(shape),
        "change": results["change"][rest].reshape(shape),
        "final_state": results["state_end"][rest].reshape(
            (*shape, model.view.n_states)),
        "final_delay_history": results["delay_history"][rest].reshape(
            (*shape, model.view.q)),
        "final_accel_history": results["accel_history"][rest].reshape(shape),
        "verdict_multiplier": results["multiplier"][rest].reshape(shape),
    }
    candidates = multivalued = None
    if want_candidates:
        per_point = [[] for _ in range(grid_w.size)]
        for index in range(point.size):
            record = {key: value[index] for key, value in results.items()}
            record.update(start=int(start[index]), amplitude=grid_r[point[index]])
            per_point[point[index]].append(record)
        found = [_distinct_states(records, settings["rtol"]) for records in per_point]
        multivalued = np.array([len(f) > 1 for f in found]).reshape(shape)
        candidates = np.empty(grid_w.size, dtype=object)
        candidates[:] = found
        candidates = candidates.reshape(shape)
    return NonlinearFrequencyResponse(
        w, r, results["response"][rest].reshape(shape), method="simulation",
        converged=converged.reshape(shape), candidates=candidates,
        multivalued=multivalued, model=model,
        label=f"simulation ({settings['backend']})", **extra_arrays)


# --------------------------------------------------------------------------
# frequency_sweep


def _sweep_chunk(amplitude, state, history, model, omega, direction, settings,
                 progress=None):
    """Top-level chunk function of `frequency_sweep`: sweeps of a few amplitudes.

    Returns a dict of (amplitudes, omega) arrays, omega increasing.
    """
    engine = (runs.fast_steady_states if settings["backend"] == "fast"
              else runs.control_steady_states)
    amplitude = np.asarray(amplitude, dtype=float)
    state = np.asarray(state, dtype=float)
    history = np.asarray(history, dtype=complex)
    order = range(omega.size) if direction == "up" else range(omega.size - 1, -1, -1)
    columns = {}
    for index in order:
        frequency = np.full(amplitude.size, omega[index])
        res = engine(model, frequency, amplitude, state, history, settings, progress)
        columns[index] = res
        state, history = res["state_end"], np.nan_to_num(res["delay_history"])
    keys = [key for key in columns[0] if key != "cycle"]
    return {key: np.stack([columns[i][key] for i in range(omega.size)], axis=1)
            for key in keys}


def frequency_sweep(
    model: SaturatedLoop,
    omega: npt.ArrayLike,
    amplitude: npt.ArrayLike,
    direction: str = "up",
    *,
    backend: str = "fast",
    initial_state: npt.ArrayLike | str | None = None,
    rtol: float = 1e-5,
    max_periods: int = DEFAULT_MAX_PERIODS,
    max_order: int = 4,
    early_stop: bool = True,
    steps_per_period: int | None = None,
    max_step: float | None = None,
    solver_options: dict[str, Any] | None = None,
    pade_order: int = DEFAULT_PADE_ORDER,
    compiled: bool | None = None,
    executor: Executor | None = None,
    chunk_size: int | None = None,
    progress: bool = False,
    max_steps: float | None = None,
) -> NonlinearFrequencyResponse:
    """Frequency response by a sweep that carries the state between frequencies.

    The frequencies are visited in increasing (``direction='up'``) or
    decreasing (``'down'``) order. Each starts from the state that the
    previous one ended in: the loop's states at the end of its last period
    (leader phase 0, so ``p_lead`` is continuous) and, per delay, the first
    harmonic of its input as the history. This is how a slow physical
    sweep behaves, so where two stable steady states coexist the sweep stays
    on its branch until the branch ends: the two directions differ there
    (hysteresis, the jump resonance).

    Parameters
    ----------
    model : SaturatedLoop
        Any loop (a `CarFollowingModel` included).
    omega : array_like
        Frequencies [rad/s], > 0, 1-D, strictly increasing.
    amplitude : float or array_like
        Leader amplitudes R [m] (> 0, scalar or 1-D); each is its own sweep,
        stepped together.
    direction : {'up', 'down'}
    initial_state : None, 'rest' or array_like
        States at the first frequency visited (``model.view.state_labels``
        along the last axis; default rest).
    rtol, max_periods, max_order, early_stop, backend, steps_per_period, \
max_step, solver_options, pade_order, compiled, progress
        As for `simulated_frequency_response`. A sweep hands each
        frequency's final state on to the next, so with `early_stop` a
        point stopped early (an early verdict) hands on its state at the stop:
        the frequencies after it start elsewhere than with
        ``early_stop=False`` (the drifting state after 400 periods is no
        more a steady state than the one after 25), and reach the same
        steady state only where theirs is unique, to `rtol`.
    executor : concurrent.futures.Executor, optional
        Fan the amplitudes out in chunks (`avsat.parallel.map_columns`), each
        chunk its own set of sweeps; the result equals the serial one bit for
        bit (a case never depends on the other cases of its batch).
    chunk_size : int, optional
        Amplitudes per chunk. Default with an executor: two chunks per
        worker (`avsat.parallel.BATCHES_PER_WORKER`), where there are that
        many amplitudes.
    max_steps : float, optional
        Budget of integration steps, as for `simulated_frequency_response`;
        a sweep steps its frequencies one after another, each a batch of the
        amplitudes.

    Returns
    -------
    NonlinearFrequencyResponse
        As `simulated_frequency_response`, in increasing omega whatever the
        direction, with ``direction`` as an attribute and the label
        ``'sweep up'`` or ``'sweep down'``.

    Examples
    --------
    >>> import numpy as np
    >>> from avsat.scenarios import default_model
    >>> w = 2 * np.pi * np.array([0.1, 0.2])
    >>> up = frequency_sweep(default_model(), w, 1.0)
    >>> np.allclose(up.complex, default_model().linear_frequency_response(w),
    ...             rtol=1e-6, atol=0)
    True
    """
    if direction not in ("up", "down"):
        raise ValueError(f"direction must be 'up' or 'down', got {direction!r}")
    w, r, shape = _grid(omega, amplitude)
    if w.size > 1 and np.any(np.diff(w) <= 0):
        raise ValueError("omega must be strictly increasing (direction sets the order)")
    settings = _settings(model, _backend(backend), rtol=rtol, max_periods=max_periods,
                         max_order=max_order, steps_per_period_=steps_per_period,
                         max_step=max_step, solver_options=solver_options,
                         pade_order=pade_order, early_stop=early_stop,
                         compiled=compiled)
    amplitudes = np.atleast_1d(r)
    check_steps(simulation_work(model, np.repeat(w, amplitudes.size),
                                settings["max_periods"], backend=settings["backend"],
                                options=settings,
                                groups=np.repeat(np.arange(w.size), amplitudes.size)),
                max_steps, what="frequency_sweep")
    state0, history = _initial_arrays(model, initial_state, None, (amplitudes.size,))
    arrays = [amplitudes, state0, history]
    with ProgressBar(w.size * amplitudes.size, "avsat: swept",
                     enabled=progress) as bar:
        if executor is None:
            stack = map_columns(_sweep_chunk, arrays, chunk_size=chunk_size,
                                args=(model, w, direction, settings,
                                      bar if progress else None))
        else:
            pool = (CountingExecutor(executor, bar, cases_per_point=w.size)
                    if progress else executor)
            stack = map_columns(_sweep_chunk, arrays, executor=pool,
                                chunk_size=chunk_size,
                                args=(model, w, direction, settings), interleave=True,
                                per_worker=BATCHES_PER_WORKER)
    status = stack["status"]
    converged = status == ss.PERIODIC

    def shaped(value):
        return value.reshape(shape)

    resp = NonlinearFrequencyResponse(
        w, r, shaped(stack["response"]), method="simulation",
        converged=shaped(converged), model=model, label=f"sweep {direction}",
        kind=shaped(np.asarray(ss.KINDS, dtype=object)[status].astype(str)),
        subharmonic_order=shaped(stack["order"]), thd=shaped(stack["thd"]),
        periods=shaped(stack["periods"]), dc_offset=shaped(stack["dc_offset"]),
        change=shaped(stack["change"]),
        verdict_multiplier=shaped(stack["multiplier"]))
    resp.direction = direction
    return resp
