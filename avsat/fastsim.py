"""Batched fixed-step integrator of any saturated loop under a sinusoidal leader.

This is the engine of ``simulate_sinusoid(..., backend='fast')`` and of the
simulated frequency response. It advances many cases (omega, R, initial
state) at once with the classical fourth-order Runge-Kutta method on the
loop's compiled view (`avsat.SaturatedLoop.view`): the states ``x`` (n,
batch), and at every stage the saturation inputs in evaluation order, the
saturation outputs, the delay inputs and ``x'``, from the view's own
matrices and `Saturation` objects (`avsat.loopplan.LoopPlan`). It holds no
copy of the equations.

Time grid
    All cases of one `BatchIntegrator` take the same number ``N`` of steps per
    leader period, so case i steps with ``h_i = 2 pi / (omega_i N)`` and the
    leader's phase at step k, ``2 pi k / N``, is the same for every case. The
    leader's values at the Runge-Kutta stage times (``p_lead = R sin``,
    ``v_lead = R omega cos``, ``a_lead = -R omega^2 sin``) come from one
    table of ``sin(pi j / N)``, ``cos(pi j / N)`` that depends on N only.
    Every operation on a case is elementwise, so a case's trajectory is the
    same, bit for bit, whatever other cases share its batch.

Accuracy
    RK4 is fourth order where the vector field is smooth. The saturations make
    it only piecewise smooth (continuous, with kinks); a step across a kink
    commits an O(h^2) local error, so each step in which a saturation input
    crosses a finite limit is taken again in pieces split at the crossing
    (`BatchIntegrator`). With a bounded number of switchings per period the
    periodic steady state is then accurate to O(h^4) but for grazes
    (measured, see ``benchmarks/README.md`` and the tests).

Exact delays
    Each positive delay of the loop is a `avsat.delayline.DelayLine`: the
    history of its input on the time grid, interpolated at the stage times,
    with its own lag, its own history phasor before ``t = 0``, and the kinks
    and bends of its input remembered so that no interpolation reaches
    across one. Where they come from, in a loop with any number of delays:

    * a saturation switch puts a kink into every delay input that depends
      on the saturation's output statically (`LoopPlan.relative_degree` 0);
    * the jump of each delay input at ``t = 0`` (the leader starts there)
      arrives at its output one delay later; from there it reaches each delay
      input through the loop's dynamics as a kink (degree 1) or a bend
      (degree 2);
    * a kink arriving at a delay output reaches each delay input as a bend
      (degree 1);
    * in a chain of delays (a delay input that depends on another delay's
      output statically, degree 0, e.g. a sensor delay, a static controller
      and an actuation delay) a jump, kink or bend arriving at the earlier
      delay's output enters the later delay's input as it is, and travels
      on (`_arrive`); the start-up jump thus becomes jumps of the later
      inputs at sums of the lags (`avsat.delayline.across_jumps`). A cycle
      of such paths is a neutral loop, refused by the view.

    No evaluation order among the delay lines is needed: each output is read
    from its input's history at least `DELAY_STEPS` steps back, so a later
    delay's input at a grid point is the earlier delay's output there, read
    from that history. The step in which a jump, a kink or a bend arrives at
    a delay output is split there, like a switching time, when that output
    moves the states (`LoopPlan.moves_states`; not the first delay of a
    chain, whose events reach the states only through the later delay).

    A switch that reaches a delay input through one integration (a bend,
    degree 1) is tracked only with ``switch_bends=True``: the seed's fast
    backend did not track it (its acceleration switches), so the default
    keeps the seed's results; the untracked bend costs an O(h^3) local error
    at its arrival (measured on the seed's loop with a 0.3 s delay, see the
    tests; in a chain it is interpolated once per delay line).

Compiled steps
    Where numba is installed, a loop without delays takes its steps in the
    kernel of `avsat.compiled` (`BatchIntegrator` ``compiled``): the same
    operations, case by case, for one step (`BatchIntegrator.advance`), a
    period whose samples are summed (`BatchIntegrator.advance_summed`) or a
    recorded stretch (`BatchIntegrator.recorded`).

Step size
    `steps_per_period`: ``N = max(256, T / max_step, 5 T / d_min)`` rounded
    up onto a fixed ladder, with the default ``max_step`` from the fastest
    eigenvalue of the loop's modes (`default_max_step`).
"""

import itertools
import math

import numpy as np

from . import compiled as compiled_step
from .delayline import (
    DELAY_STEPS,
    KINK_SLOTS,
    MIN_PIECE,
    DelayLine,
)
from .loopplan import UNTRACKED, LoopPlan, Stage, plan_for

__all__ = ["BatchIntegrator", "default_max_step", "hermite", "phase_table",
           "rk4_states", "steps_per_period", "takes_compiled_step"]

#: Smallest number of steps per leader period (default of `steps_per_period`).
DEFAULT_STEPS_PER_PERIOD = 256
#: Default largest step, as a fraction of the fastest linear time constant.
DEFAULT_STEP_FRACTION = 0.2
#: Orders of the events of a delay input: a jump, a kink (of its first
#: derivative), a bend (of its second); higher orders are not tracked.
JUMP, KINK, BEND = 0, 1, 2
_KINDS = {KINK: "kink", BEND: "bend"}

__all__ += ["DELAY_STEPS", "KINK_SLOTS"]


def phase_table(n_steps):
    """Sines and cosines of pi j / n_steps, for j from 0 to 2 n_steps - 1.

    The leader's phase at half steps. Depends on `n_steps` only.
    """
    angle = np.pi * np.arange(2 * n_steps) / n_steps
    return np.sin(angle), np.cos(angle)


def _fastest_rate(view):
    """Largest eigenvalue magnitude over the modes of the loop [1/s].

    Every mode (each bounded saturation linear or at either limit) is an
    affine flow of the view (`LoopView.mode_system`, delays as identities).
    The linear mode alone is not enough: with an actuator lag, a saturated
    command opens the loop and leaves the lag's own pole, which may be the
    faster one. Kept with the view's plan.
    """
    plan = plan_for(view)
    rate = plan.fastest_rate
    if rate is None:
        rate = 0.0
        for mode in itertools.product((0, -1, 1), repeat=view.m):
            A = view.mode_system(mode)["A"]
            if A.size:
                rate = max(rate, float(np.max(np.abs(np.linalg.eigvals(A)))))
        plan.fastest_rate = rate
    return rate


def default_max_step(model):
    """Default largest step [s]: 0.2 / (fastest eigenvalue of the loop's modes).

    The fastest eigenvalue magnitude ``lambda`` over the affine modes of the
    loop (`_fastest_rate`; for the seed's loop that of the linear loop,
    ``s^2 - k3 s + k1``, since a saturated block opens the seed's loop).
    With ``h lambda <= 0.2`` the linear steady state is within 1.5e-7 of
    T(j omega) at 128 steps per period and within 3e-8 at 256 (measured,
    seed's default gains, 0.01-0.5 Hz). A loop without dynamics that are
    not integrations (all eigenvalues 0) gets no bound (inf).

    Examples
    --------
    >>> from avsat import CarFollowingModel
    >>> round(default_max_step(CarFollowingModel(1, 2, 1)), 6)
    0.076393
    """
    rate = _fastest_rate(model.view)
    return DEFAULT_STEP_FRACTION / rate if rate > 0 else math.inf


def _ladder(count):
    """Round step counts up to ~2^(1/4) spaced values (multiples of 8).

    Fewer distinct step counts means fewer batches; the rounding depends on
    the count only, never on the other cases.
    """
    count = np.maximum(np.asarray(count, dtype=float), 8.0)
    level = np.ceil(4 * np.log2(count / 8) - 1e-9) / 4
    return (8 * np.ceil(2.0**level - 1e-9)).astype(np.int64)


def steps_per_period(model, omega, *, minimum=None, max_step=None):
    """Steps per leader period for each frequency, as used by the fast backend.

    ``N = max(minimum, T / max_step, DELAY_STEPS T / d_min)`` (DELAY_STEPS =
    5, ``d_min`` the shortest positive delay of the loop) with
    ``T = 2 pi / omega``, rounded up onto a fixed ladder of values.

    Parameters
    ----------
    model : SaturatedLoop
        Any loop (a `CarFollowingModel` included).
    omega : array_like
        Leader frequencies [rad/s], > 0.
    minimum : int, optional
        Smallest number of steps per period; default 256.
    max_step : float, optional
        Largest step [s]; default `default_max_step` of the loop.

    Returns
    -------
    ndarray of int64
        With the shape of `omega`.

    Examples
    --------
    >>> from avsat.scenarios import default_model
    >>> steps_per_period(default_model(), [0.1, 1.0, 3.0]).tolist()
    [864, 256, 256]
    """
    omega = np.asarray(omega, dtype=float)
    minimum = DEFAULT_STEPS_PER_PERIOD if minimum is None else int(minimum)
    max_step = default_max_step(model) if max_step is None else float(max_step)
    period = 2 * np.pi / omega
    need = np.maximum(minimum, np.ceil(period / max_step - 1e-9))
    delays = model.view.delays
    if delays.size:
        need = np.maximum(need, np.ceil(DELAY_STEPS * period / float(delays.min())))
    return _ladder(need)


#: Monomial coefficients of the cubic through values at theta = 0, 1/3, 2/3, 1.
_CUBIC_FROM_THIRDS = np.linalg.inv(np.vander([0.0, 1 / 3, 2 / 3, 1.0], 4,
                                             increasing=True))


def _cubic_root(values):
    """Root in [0, 1] of the cubic through ``values`` at theta = 0, 1/3, 2/3, 1.

    ``values[:, 0]`` and ``values[:, 3]`` have opposite signs. Newton's
    method from the secant estimate, kept inside the bracket.
    """
    y0, y3 = values[:, 0], values[:, 3]
    # Each coefficient sums its four products left to right.
    products = values[:, None, :] * _CUBIC_FROM_THIRDS
    coef = (((products[..., 0] + products[..., 1]) + products[..., 2])
            + products[..., 3]).T
    theta = y0 / (y0 - y3)
    twice = 2 * coef[2]
    # One errstate for the loop, and minimum/maximum rather than np.clip:
    # this runs on one or two cases at a time, where call overhead dominates.
    with np.errstate(divide="ignore", invalid="ignore"):
        for _ in range(4):
            poly = coef[0] + theta * (coef[1] + theta * (coef[2] + theta * coef[3]))
            slope = coef[1] + theta * (twice + theta * 3 * coef[3])
            candidate = theta - poly / slope
            theta = np.where(np.isfinite(candidate),
                             np.minimum(np.maximum(candidate, 0.0), 1.0), theta)
    return theta


def _per_case(value, size, default, dtype=float, rows=None):
    """`value` broadcast to ``(rows, size)`` (or ``(size,)``), as a new array."""
    shape = (size,) if rows is None else (rows, size)
    if value is None:
        return np.full(shape, default, dtype=dtype)
    value = np.asarray(value, dtype=dtype)
    if rows is not None and value.ndim == 1 and value.shape[0] == rows:
        value = value[:, None]
    return np.broadcast_to(value, shape).copy()


class BatchIntegrator:
    """RK4 on a batch of cases that share the number of steps per period.

    Each step is first taken whole. Where a saturation switches during the
    step (its input crosses a finite limit between the two grid points), that
    case's step is taken again in pieces split at the crossing times, which
    are located on the cubic through the saturation input at ``theta = 0,
    1/3, 2/3, 1`` (the inner values from the Hermite dense output: directly
    where the input is a state, else through one evaluation of the loop).
    Each piece then has its kink at an end, so RK4 keeps its order; a switch
    missed entirely within one step (a graze) costs O(h^2) of its tiny
    excursion. Steps in which a delayed jump, kink or bend arrives are split
    there as well (see the module notes).

    Parameters
    ----------
    model : SaturatedLoop
        Any loop (a `CarFollowingModel` included), read through `model.view`.
    omega, amplitude : array_like
        Leader frequency [rad/s] and amplitude R [m] per case (1-D, same
        length).
    n_steps : int
        Steps per leader period, shared by the batch.
    initial_state : array_like, optional
        States at t = 0, in the order of ``model.view.state_labels``: shape
        (n_states,) for all cases or (n_states, n_cases); 0 by default.
    delay_history : array_like of complex, optional
        Per delay line (``model.view.delay_names``), the phasor H of its
        input ``r(t) = Im(H exp(j omega t))`` for ``t < 0``: shape (q,) or
        (q, n_cases); 0 (rest) by default.
    v_tilde, p : array_like, optional
        The seed's states by name (states of those labels), instead of
        `initial_state`.
    accel_history : array_like of complex, optional
        The seed's name for `delay_history` of a loop with one delay
        (ignored without a delay).
    switch_bends : bool, optional
        Track the bends that a saturation switch puts into a delay input
        through one integration (see the module notes); False by default.
    compiled : bool, optional
        Take each step with the compiled kernel of `avsat.compiled` (the same
        arithmetic case by case, equal to the numpy step to rounding). By
        default it is used where numba is installed, the loop has no delay
        and its kernel compiles in seconds (`avsat.compiled.worth_compiling`),
        unless ``AVSAT_COMPILED=0`` is set; True asks for it (an error where
        it cannot run), False keeps the numpy step.

    Attributes
    ----------
    step_index : int
        Steps taken; case i is at time ``step_index * step[i]``.
    step : ndarray
        Step size per case [s].
    x : ndarray, shape (n_states, n_cases)
        Current state; ``v_tilde``, ``p`` (and any other state label) as
        attributes for the seed's loop.
    lines : list of DelayLine
        One per positive delay.
    splits : int
        Number of case-steps that were split at a switching time.

    Examples
    --------
    One period of the unsaturated loop from rest:

    >>> from avsat.scenarios import default_model
    >>> run = BatchIntegrator(default_model(), [1.0], [2.0], 64)
    >>> for _ in range(64):
    ...     run.advance()
    >>> run.time.round(6).tolist()
    [6.283185]
    """

    def __init__(self, model, omega, amplitude, n_steps, *, initial_state=None,
                 delay_history=None, v_tilde=None, p=None, accel_history=None,
                 switch_bends=False, compiled=None):
        self.model = model
        view = self.view = model.view
        self.plan = _right_hand_side(model)
        self.omega = np.asarray(omega, dtype=float).ravel()
        size = self.omega.size
        self.amplitude = _per_case(amplitude, size, 0.0)
        self._speed_amplitude = self.amplitude * self.omega
        self._accel_amplitude = -(self._speed_amplitude * self.omega)
        self.n_steps = int(n_steps)
        self.step = 2 * np.pi / (self.omega * self.n_steps)
        self._sin, self._cos = phase_table(self.n_steps)
        self.x = self._initial_state(initial_state, v_tilde, p)
        self.step_index = 0
        self.splits = 0
        self._sample = None
        self._grid_leader = (None, None)
        self._sides = None
        self._uses_accel = self.plan.uses_leader[2]
        self._switches = [(i, bound) for i, sat in enumerate(view.saturation_objects)
                          for bound in (sat.lower, sat.upper) if math.isfinite(bound)]
        self._switch_inputs = np.array([i for i, _ in self._switches], dtype=np.int64)
        self._switch_bounds = np.array([bound for _, bound in self._switches])[:, None]
        if accel_history is not None:
            if delay_history is not None:
                raise ValueError("give delay_history or accel_history, not both")
            if view.q > 1:
                raise ValueError(f"accel_history is for a loop with one delay; this "
                                 f"one has {view.q} (use delay_history)")
            # Without a delay there is no history to set (as for the seed).
            delay_history = np.asarray(accel_history, dtype=complex)[None, ...][:view.q]
        history = _per_case(delay_history, size, 0.0, complex, rows=view.q)
        self.lines = [DelayLine(seconds, self.step, self.n_steps, history[j],
                                (self._sin, self._cos), name)
                      for j, (seconds, name) in enumerate(zip(
                          view.delays, view.delay_names, strict=True))]
        self._events(bool(switch_bends))
        self._kernel = self._chosen_kernel(compiled)

    def _chosen_kernel(self, compiled):
        """The compiled step and its arguments, or None for the numpy step."""
        if takes_compiled_step(self.model, compiled):
            self._kernels = {}
            return self._compiled_kernel(())
        return None

    def _compiled_kernel(self, watched):
        """The kernel (and its arguments) that sums the signals `watched`."""
        found = self._kernels.get(watched)
        if found is None:
            found = self._kernels[watched] = (
                compiled_step.step_kernel(self.plan, watched),
                compiled_step.kernel_arguments(self.plan, watched))
        return found

    def _initial_state(self, initial_state, v_tilde, p):
        view, size = self.view, self.omega.size
        if initial_state is not None:
            if v_tilde is not None or p is not None:
                raise ValueError("give initial_state or v_tilde and p, not both")
            state = np.asarray(initial_state, dtype=float)
            if state.ndim == 0 or state.shape[0] != view.n_states:
                raise ValueError(f"initial_state must have {view.n_states} rows "
                                 f"{view.state_labels}")
            return _per_case(state, size, 0.0, rows=view.n_states)
        x = np.zeros((view.n_states, size))
        for label, value in (("v_tilde", v_tilde), ("p", p)):
            if value is not None:
                if label not in view.state_labels:
                    raise ValueError(f"the loop has no state {label!r}")
                x[view.state_labels.index(label)] = _per_case(value, size, 0.0)
        return x

    def _events(self, switch_bends):
        """Which events put jumps, kinks and bends into which delay inputs."""
        plan, q = self.plan, len(self.lines)
        # Per switch (its saturation), the delay inputs it kinks (and bends).
        self._switch_kinks, self._switch_bends = [], []
        for i, _ in self._switches:
            degrees = [plan.relative_degree(("u", i), j) for j in range(q)]
            self._switch_kinks.append([j for j in range(q) if degrees[j] == 0])
            self._switch_bends.append([j for j in range(q) if degrees[j] == 1]
                                      if switch_bends else [])
        # Per delay output j, the delay inputs it reaches and how smoothly.
        self._reaches = [[(i, plan.relative_degree(("e", j), i)) for i in range(q)
                          if plan.relative_degree(("e", j), i) < UNTRACKED]
                         for j in range(q)]
        # Only the steps in which an event arrives at a delay output that
        # moves the states need splitting (not at the first delay of a chain).
        self._splits_lines = [plan.moves_states(("e", j)) for j in range(q)]
        # The jump of each delay input at t = 0, one delay later at its output.
        for j, line in enumerate(self.lines):
            self._arrive(j, JUMP, None, line.lag)

    def _arrive(self, j, order, rows, positions):
        """An event of delay input j (`order`: JUMP, KINK, BEND) reaches its output.

        At `positions` (steps; per case of `rows`, every case for None) it
        enters each delay input that the output reaches, smoothed by the
        relative degree of the path. No order falls on the way and a chain
        has no cycle, so this ends.
        """
        for i, degree in self._reaches[j]:
            if order + degree <= BEND:
                self._put(i, order + degree, rows, positions)

    def _put(self, i, order, rows, positions):
        """Delay input i has an event of `order` at `positions`: remember, pass on."""
        line = self.lines[i]
        if order == JUMP:          # from the start-up jump only: every case
            line.add_jumps(positions)
        elif rows is None:
            line.remember_all(_KINDS[order], positions)
        else:
            line.remember(_KINDS[order], rows, positions)
        lag = line.lag if rows is None else line.lag[rows]
        self._arrive(i, order, rows, positions + lag)

    @property
    def size(self):
        """Number of cases."""
        return self.omega.size

    @property
    def time(self):
        """Current time of each case [s]."""
        return self.step_index * self.step

    @property
    def delay(self):
        """The shortest delay [s] (0 without delay)."""
        return float(self.view.delays.min()) if self.lines else 0.0

    def __getattr__(self, name):
        # The states by label (the seed's run.v_tilde, run.p).
        view = self.__dict__.get("view")
        if view is not None and name in view.state_labels:
            return self.x[view.state_labels.index(name)]
        raise AttributeError(name)

    # -- right-hand side -----------------------------------------------------
    def _grid_values(self, half_step):
        """The leader for all cases at a half-step of the phase table."""
        # Two stages share each half step (the midpoint's two, and the end's
        # with the next sample), so the leader is computed once per half step.
        if self._grid_leader[0] != half_step:
            j = half_step % (2 * self.n_steps)
            sin = self._sin[j]
            self._grid_leader = (half_step, (
                self.amplitude * sin, self._speed_amplitude * self._cos[j],
                self._accel_amplitude * sin if self._uses_accel else None))
        return self._grid_leader[1]

    def _evaluate_grid(self, half_step, x, delayed):
        """The loop's signals for all cases at a half-step of the phase table."""
        return self.plan.evaluate(x, self._grid_values(half_step), delayed)

    def _derivative_grid(self, half_step, x, delayed):
        """`_evaluate_grid`'s ``dx`` alone."""
        return self.plan.derivative(x, self._grid_values(half_step), delayed)

    def _rows_leader(self, k, theta, leader):
        angle = (2 * np.pi / self.n_steps) * ((k % self.n_steps) + theta)
        sin = np.sin(angle)
        return (leader[0] * sin, leader[1] * np.cos(angle),
                leader[2] * sin if self._uses_accel else None)

    def _derivative_rows(self, rows, k, theta, x, references, leader):
        """`_evaluate_rows`'s ``dx`` alone."""
        delayed = [line.at(rows, k, theta, reference)
                   for line, reference in zip(self.lines, references, strict=True)]
        return self.plan.derivative(x, self._rows_leader(k, theta, leader), delayed)

    def _evaluate_rows(self, rows, k, theta, x, references=None, leader=None):
        """The loop's signals for some cases at ``t = (k + theta) step``.

        `leader`, if given, is `_leader` of the rows; `references`, per delay
        line, the side of its kinks (see `DelayLine.at`).
        """
        if references is None:
            references = [None] * len(self.lines)
        delayed = [line.at(rows, k, theta, reference)
                   for line, reference in zip(self.lines, references, strict=True)]
        if leader is None:
            leader = self._leader(rows)
        return self.plan.evaluate(x, self._rows_leader(k, theta, leader), delayed)

    def _leader(self, rows):
        return (self.amplitude[rows], self._speed_amplitude[rows],
                self._accel_amplitude[rows])

    def sample(self):
        """The loop's signals at the current grid point (a `Stage`).

        ``sample()[name]`` is any signal of the loop (``'p'``, ``'a_cmd'``,
        ``'d_v_tilde'``, ...). The stage is also the first Runge-Kutta stage
        of the next step, so sampling costs nothing extra.
        """
        if self._sample is None:
            k = self.step_index
            delayed = [line.stage(0, k) for line in self.lines]
            self._sample = self._evaluate_grid(2 * k, self.x, delayed)
            if self.lines:
                for line, value in zip(self.lines, self._sample.r, strict=True):
                    line.write(k, value)
        return self._sample

    def advance(self):
        """Take one step for every case, split at switching times where needed."""
        if self._kernel is not None:
            self._advance_compiled(1)
            return
        first = self.sample()
        k = self.step_index
        h = self.step
        mid_delay = [line.stage(1, k) for line in self.lines]
        end_delay = [line.stage(2, k) for line in self.lines]
        x0 = self.x
        self.x = rk4_states(
            first.dx,
            lambda x: self._derivative_grid(2 * k + 1, x, mid_delay),
            lambda x: self._derivative_grid(2 * k + 2, x, end_delay),
            x0, h)
        self.step_index = k + 1
        self._sample = None
        if self._switches or self.lines:
            self._split_at_switches(k, first, x0)

    def _advance_compiled(self, count, watched=(), sums=None, record=False):
        """`count` compiled steps; returns the recorded states and derivatives."""
        first = self.sample()
        k = self.step_index
        n, size = self.x.shape
        kernel, arguments = self._compiled_kernel(tuple(watched))
        m = len(first.y)
        x1, dx1 = np.empty((n, size)), np.empty((n, size))
        y1, u1 = np.empty((m, size)), np.empty((m, size))
        y0 = np.array(first.y, dtype=float).reshape(m, size)
        u0 = np.array(first.u, dtype=float).reshape(m, size)
        if sums is not None:
            weights, weighted, square = sums.running_sums()
        else:
            weights, weighted, square = (np.empty((0, 3)), np.empty((0, 3, 0)),
                                         np.empty(0))
        shape = (n, size, count + 1) if record else (n, 0, 0)
        record_x, record_dx = np.empty(shape), np.empty(shape)
        self.splits += kernel(
            np.ascontiguousarray(self.x), np.ascontiguousarray(first.dx), y0, u0,
            self.amplitude, self._speed_amplitude, self._accel_amplitude, self.step,
            k, count, self.n_steps, self._sin, self._cos, _CUBIC_FROM_THIRDS,
            *arguments, weights, weighted, square, bool(record), record_x,
            record_dx, x1, dx1, y1, u1)
        if sums is not None:
            sums.added(count)
        self.x = x1
        self.step_index = k + count
        leader = self._grid_values(2 * self.step_index)
        u = list(u1)
        self._sample = Stage(self.plan, x1, dx1, list(y1), u, leader, [],
                             self.plan.values(x1, leader, u, []))
        return record_x, record_dx

    def advance_summed(self, sums, names):
        """A period of steps, each grid sample's signals `names` added to `sums`.

        ``sums.n_samples`` steps from the current grid point; sample j of the
        period (j = 0 at the start) goes to ``sums.add(j, ...)``, one value
        per name of `names` (`Stage` names, in ``sums.signals`` order). The
        compiled step adds them up inside its loop; the numpy step samples
        and steps in turn. The sums are the same either way.

        Examples
        --------
        >>> from avsat.scenarios import default_model
        >>> from avsat.steady_state import PeriodSums
        >>> run = BatchIntegrator(default_model(), [1.0], [2.0], 64)
        >>> sums = PeriodSums(1, 64, ("p",))
        >>> run.advance_summed(sums, ("p",))
        >>> run.step_index, sums.count
        (64, 64)
        """
        if self._kernel is not None:
            self._advance_compiled(sums.n_samples, tuple(names), sums)
            return
        for j in range(sums.n_samples):
            stage = self.sample()
            sums.add(j, *(stage[name] for name in names))
            self.advance()

    def recorded(self, steps):
        """`steps` steps; the states, derivatives and delay inputs on the way.

        Returns ``(x, dx, r)``, shaped (n_states, n_cases, steps + 1) and
        (q, n_cases, steps + 1): their values at every grid point from the
        current one to the last.
        """
        size, q = self.size, len(self.lines)
        if self._kernel is not None:
            x, dx = self._advance_compiled(int(steps), record=True)
            return x, dx, np.empty((0, size, steps + 1))
        n = self.x.shape[0]
        x, dx = np.empty((n, size, steps + 1)), np.empty((n, size, steps + 1))
        r = np.empty((q, size, steps + 1))
        for k in range(steps + 1):
            stage = self.sample()
            x[:, :, k], dx[:, :, k] = stage.x, stage.dx
            for j, value in enumerate(stage.r):
                r[j, :, k] = value
            if k < steps:
                self.advance()
        return x, dx, r

    # -- switching -------------------------------------------------------------
    def _split_at_switches(self, k, first, x0):
        last = self.sample()
        # The sides of `first` were found as `last` of the step before.
        if self._switches:
            before = (self._sides if self._sides is not None
                      else self._switch_sides(first))
            self._sides = self._switch_sides(last)
            crossed = before != self._sides
            hit = crossed.any(axis=0)
        else:
            crossed, hit = (), np.zeros(self.size, dtype=bool)
        onsets, arrivals = [], []
        for line, splits in zip(self.lines, self._splits_lines, strict=True):
            line.forget(k)
            if splits:
                onset = line.onset(k)
                arrival = line.arrivals(k)
                hit = hit | onset | (arrival < 1).any(axis=1)
            else:
                onset = np.zeros(self.size, dtype=bool)
                arrival = np.ones((self.size, 0))
            onsets.append(onset)
            arrivals.append(arrival)
        # Most steps switch nothing: count_nonzero is the cheapest test.
        if not np.count_nonzero(hit):
            return
        rows = np.flatnonzero(hit)
        self.splits += rows.size
        h = self.step[rows]
        leader = self._leader(rows)
        extra = sum(1 + arrival.shape[1] for arrival in arrivals)
        cuts = np.ones((rows.size, len(self._switches) + extra))
        # One root solve for every (case, limit) pair that was crossed.
        pairs = [(column, np.flatnonzero(mask[rows]))
                 for column, mask in enumerate(crossed)]
        pairs = [(column, at) for column, at in pairs if at.size]
        if pairs:
            inner = self._inner_inputs(rows, k, h, leader, first, last, x0,
                                       {self._switches[column][0]
                                        for column, _ in pairs})
            values = np.concatenate([
                np.stack([first.y[i][rows[at]], inner[i][at],
                          inner[i][rows.size + at], last.y[i][rows[at]]],
                         axis=1) - bound
                for (i, bound), at in
                ((self._switches[column], at) for column, at in pairs)])
            theta = _cubic_root(values)
            usable = (theta > MIN_PIECE) & (theta < 1 - MIN_PIECE)
            start = 0
            for column, at in pairs:
                piece = slice(start, start + at.size)
                cuts[at, column] = np.where(usable[piece], theta[piece], 1.0)
                good = usable[piece]
                self._remember_switch(column, rows[at][good], k + theta[piece][good])
                start += at.size
        column = len(self._switches)
        for line, onset, arrival in zip(self.lines, onsets, arrivals, strict=True):
            cuts[:, column] = np.where(onset[rows], line.onset_theta[rows], 1.0)
            cuts[:, column + 1:column + 1 + arrival.shape[1]] = arrival[rows]
            column += 1 + arrival.shape[1]
        cuts = np.sort(cuts, axis=1)
        edge = np.ones((rows.size, 1))
        pieces = np.concatenate([0 * edge, cuts, edge], axis=1)
        # Pieces needed by the row with the most cuts (each row is sorted).
        used = np.count_nonzero(np.minimum.reduce(cuts, axis=0) < 1.0) + 1
        x = x0[:, rows]
        # The first piece starts at the grid point: its first stage is `first`
        # (of which RK4 reads the derivatives only).
        start = first.dx[:, rows]
        for i in range(used):
            x = self._substep(rows, k, pieces[:, i], pieces[:, i + 1] - pieces[:, i],
                              x, start, leader, h)
            start = None
        self.x[:, rows] = x
        self._resample(rows, leader)
        if self._switches:
            self._sides = self._switch_sides(self._sample)

    def _remember_switch(self, column, rows, positions):
        """Kinks (and bends) that a switch at `positions` puts into delay inputs."""
        if not rows.size:
            return
        for j in self._switch_kinks[column]:
            self._put(j, KINK, rows, positions)
        for j in self._switch_bends[column]:
            self._put(j, BEND, rows, positions)

    def _inner_inputs(self, rows, k, h, leader, first, last, x0, needed):
        """Saturation inputs at theta = 1/3 then 2/3 of step k, from the dense output.

        The states come from the Hermite interpolant; a saturation input that
        is not a state needs one evaluation of the loop (both thirds at once).
        Returns ``{saturation index: values}``, values shaped (2 rows.size,).
        """
        ends = (x0[:, rows], last.x[:, rows], first.dx[:, rows], last.dx[:, rows])
        x = np.concatenate([hermite(1 / 3, h, *ends), hermite(2 / 3, h, *ends)],
                           axis=1)
        states = self.plan.input_state
        if all(states[i] is not None for i in needed):
            return {i: x[states[i]] for i in needed}
        both = np.concatenate([rows, rows])
        stage = self._evaluate_rows(both, k, np.repeat([1 / 3, 2 / 3], rows.size), x,
                                    leader=[np.concatenate([v, v]) for v in leader])
        return {i: stage.y[i] for i in needed}

    def _switch_sides(self, sample):
        """Per (saturation, limit) of `_switches` (rows): its input above the limit."""
        return np.stack(sample.y)[self._switch_inputs] > self._switch_bounds

    def _substep(self, rows, k, start, length, x, dx1, leader, h):
        """RK4 over ``[start, start + length]`` steps of step k, for some cases.

        `dx1`, if not None, is the derivative at `start`; `leader` is
        `_leader` of the rows and `h` their step.
        """
        mid = start + 0.5 * length
        sides = [(k + mid) - line.lag[rows] for line in self.lines]
        if dx1 is None:
            dx1 = self._derivative_rows(rows, k, start, x, sides, leader)
        return rk4_states(
            dx1,
            lambda xm: self._derivative_rows(rows, k, mid, xm, sides, leader),
            lambda xe: self._derivative_rows(rows, k, start + length, xe, sides,
                                             leader),
            x, length * h)

    def _resample(self, rows, leader):
        """Recompute the grid sample of some cases after their step was redone."""
        k = self.step_index
        delayed = [line.at_grid(rows, k) for line in self.lines]
        j = (2 * k) % (2 * self.n_steps)
        sin = self._sin[j]
        fresh = self.plan.evaluate(
            self.x[:, rows],
            (leader[0] * sin, leader[1] * self._cos[j],
             leader[2] * sin if self._uses_accel else None), delayed)
        self._sample.update_rows(rows, fresh)
        for line, value in zip(self.lines, fresh.r, strict=True):
            line.write(k, value, rows)

    def select(self, keep):
        """Drop every case not in `keep` (an index array or boolean mask)."""
        keep = np.arange(self.size)[keep]
        self.omega, self.amplitude = self.omega[keep], self.amplitude[keep]
        self._speed_amplitude = self._speed_amplitude[keep]
        self._accel_amplitude = self._accel_amplitude[keep]
        self._grid_leader = (None, None)
        self._sides = None
        self.step = self.step[keep]
        self.x = self.x[:, keep]
        if self._sample is not None:
            self._sample = self._sample.select(keep)
        for line in self.lines:
            line.select(keep)

    def admit(self, other):
        """Append the cases of `other`, a new integrator of the same loop.

        Both must sit at the start of a leader period (`other` at t = 0):
        the leader's phase is then the same, so `other`'s cases go on as if
        they ran alone (case by case, the same arithmetic). A loop with
        delays cannot admit, since its delay lines keep absolute times.
        """
        if self.lines or other.lines:
            raise ValueError("a loop with delays cannot admit cases")
        if (other.model is not self.model or other.n_steps != self.n_steps
                or self.step_index % self.n_steps or other.step_index):
            raise ValueError("admit() needs an integrator of the same loop and "
                             "steps, both at the start of a period")
        first, second = self.sample(), other.sample()
        for name in ("omega", "amplitude", "_speed_amplitude", "_accel_amplitude",
                     "step"):
            setattr(self, name, np.concatenate([getattr(self, name),
                                                getattr(other, name)]))
        self.x = np.concatenate([self.x, other.x], axis=1)
        self._sample = first.joined(second)
        self._grid_leader = (None, None)
        self._sides = None
        self.splits += other.splits

    def delayed_outputs(self, times, inputs_grid):
        """Each delay's output at output times, interpolated as the integrator does.

        Parameters
        ----------
        times : ndarray, shape (n_cases, n_t)
            Output times per case [s].
        inputs_grid : sequence of ndarray, shape (n_cases, K + 1)
            Per delay line, its input at grid points 0..K.

        Returns
        -------
        list of ndarray, shape (n_cases, n_t)
        """
        return [line.output(times, grid)
                for line, grid in zip(self.lines, inputs_grid, strict=True)]

    def delayed_command(self, times, a_cmd_grid):
        """The seed's name: `delayed_outputs` of a loop with one delay."""
        (value,) = self.delayed_outputs(times, [a_cmd_grid])
        return value


def takes_compiled_step(model, compiled=None):
    """Whether a `BatchIntegrator` of `model` takes the compiled step.

    `compiled` as for `BatchIntegrator` (checked here: an error where True
    cannot be honoured).
    """
    plan = _right_hand_side(model)
    reason = (None if isinstance(plan, LoopPlan) and not model.view.q
              else "a loop with a delay, or a redefined evaluate, takes the "
                   "numpy step")
    choice = compiled_step.checked_choice(compiled, refused=reason)
    return bool(choice or (choice is None and reason is None
                           and compiled_step.by_default()
                           and compiled_step.worth_compiling(plan)))


def _right_hand_side(model):
    """The compiled plan of the loop's view, or the model's own `evaluate`.

    A `CarFollowingModel` subclass that redefines `evaluate` (the extension
    point of the seed's fast backend, which called it at every stage) is
    integrated through its method, so the redefinition takes effect.
    """
    from .model import CarFollowingModel

    if (isinstance(model, CarFollowingModel)
            and type(model).evaluate is not CarFollowingModel.evaluate):
        return _EvaluatePlan(model)
    return plan_for(model.view)


class _EvaluatePlan:
    """A `LoopPlan` look-alike that calls ``model.evaluate`` (see above)."""

    def __init__(self, model):
        self.model = model
        self.general = plan_for(model.view)
        self.uses_leader = self.general.uses_leader
        self.input_state = self.general.input_state
        self.relative_degree = self.general.relative_degree
        self.moves_states = self.general.moves_states

    def evaluate(self, x, leader, delayed):
        view = self.model.view
        states = dict(zip(view.state_labels, x, strict=True))
        signals = self.model.evaluate(
            leader[0], leader[1], states["v_tilde"], states["p"],
            a_cmd_delayed=delayed[0] if delayed else None, a=states.get("a"),
            a_lead=leader[2])
        dx = np.empty(x.shape)
        for a, label in enumerate(view.state_labels):
            dx[a] = signals["d_" + label]
        u = [signals[name] for name in view.saturation_outputs]
        stage = Stage(self.general, x, dx,
                      [signals[name] for name in view.saturation_inputs], u, leader,
                      list(delayed), self.general.values(x, leader, u, delayed))
        stage._cache.update(signals)
        return stage

    def derivative(self, x, leader, delayed):
        return self.evaluate(x, leader, delayed).dx


def rk4_states(dx1, middle, end, x, h):
    """One classical Runge-Kutta step of the states ``x`` (n_states, batch).

    Parameters
    ----------
    dx1 : ndarray
        Derivative at the start of the step.
    middle, end : callable
        ``f(x) -> dx``: the derivative at the middle and at the end of the
        step for the given state (the leader, and any delay, evaluated there).
    x : ndarray
        State at the start of the step.
    h : float or ndarray
        Step length [s] per case.
    """
    half = 0.5 * h
    dx2 = middle(x + half * dx1)
    dx3 = middle(x + half * dx2)
    dx4 = end(x + h * dx3)
    sixth = h / 6
    return x + sixth * (dx1 + 2 * dx2 + 2 * dx3 + dx4)


def rk4_step(first, middle, end, v_tilde, p, h):
    """One classical Runge-Kutta step of the seed's state ``(v_tilde, p)``.

    The arithmetic of `rk4_states` on two named states, kept for callers of
    the seed's two-state API (`CarFollowingModel.evaluate` dicts); avsat's
    own integrators, the platoon's included, use `rk4_states`.

    Parameters
    ----------
    first : mapping
        The loop signals at the start of the step (``'d_v_tilde'``,
        ``'d_p'``).
    middle, end : callable
        ``f(v_tilde, p)``: the signals at the middle and at the end of the
        step for the given state.
    v_tilde, p : ndarray
        State at the start of the step.
    h : float or ndarray
        Step length [s] per case.

    Returns
    -------
    tuple of ndarray
        ``(v_tilde, p)`` at the end of the step.
    """
    half = 0.5 * h
    dv1, dp1 = first["d_v_tilde"], first["d_p"]
    s2 = middle(v_tilde + half * dv1, p + half * dp1)
    dv2, dp2 = s2["d_v_tilde"], s2["d_p"]
    s3 = middle(v_tilde + half * dv2, p + half * dp2)
    dv3, dp3 = s3["d_v_tilde"], s3["d_p"]
    s4 = end(v_tilde + h * dv3, p + h * dp3)
    sixth = h / 6
    return (v_tilde + sixth * (dv1 + 2 * dv2 + 2 * dv3 + s4["d_v_tilde"]),
            p + sixth * (dp1 + 2 * dp2 + 2 * dp3 + s4["d_p"]))


def hermite(theta, step, x0, x1, f0, f1):
    """Cubic Hermite interpolant between two grid points (the RK4 dense output).

    ``theta`` in [0, 1] is the position within the step of length `step`.
    """
    t2 = theta * theta
    t3 = t2 * theta
    return ((2 * t3 - 3 * t2 + 1) * x0 + (t3 - 2 * t2 + theta) * step * f0
            + (-2 * t3 + 3 * t2) * x1 + (t3 - t2) * step * f1)
