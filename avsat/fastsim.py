"""Batched fixed-step integrator of the car-following loop under a sinusoidal leader.

This is the engine of ``simulate_sinusoid(..., backend='fast')`` and of the
simulated frequency response. It advances many cases (omega, R, initial state)
at once with the classical fourth-order Runge-Kutta method, and its right-hand
side is `CarFollowingModel.evaluate`: the block table that
`CarFollowingModel.nonlinear_system` is built from, with the same controller
function and the same `Saturation` objects. It holds no copy of the equations.

Time grid
    All cases of one `BatchIntegrator` take the same number ``N`` of steps per
    leader period, so case i steps with ``h_i = 2 pi / (omega_i N)`` and the
    leader's phase at step k, ``2 pi k / N``, is the same for every case. The
    leader's values at the Runge-Kutta stage times come from one table of
    ``sin(pi j / N)``, ``cos(pi j / N)`` that depends on N only. Every
    operation on a case is elementwise, so a case's trajectory is the same,
    bit for bit, whatever other cases share its batch.

Accuracy
    RK4 is fourth order where the vector field is smooth. The saturations make
    it only piecewise smooth (continuous, with kinks); a step across a kink
    commits an O(h^2) local error, so with a bounded number of switchings per
    period the periodic steady state is accurate to O(h^2) (measured, see
    ``benchmarks/README.md`` and the tests).

Actuation delay
    The exact delay is simulated with a history buffer of ``a_cmd`` on the
    time grid. The delayed command at a stage time is the cubic Lagrange
    interpolant of the four nearest grid values (fourth order where ``a_cmd``
    is smooth). This needs ``h <= delay / 5`` (so that no interpolation, the
    one-sided ones below included, reaches the step being taken), which
    `steps_per_period` enforces. ``a_cmd`` has kinks where the speed
    saturation switches, and at ``t = delay`` (where the jump below arrives);
    each such time is remembered, interpolation does not
    reach across it (a one-sided cubic instead), and the step in which it
    arrives on the acceleration path is split there. Before
    ``t = 0`` the command is the sinusoid ``Im(H exp(j omega t))`` of the
    history phasor H (0, i.e. rest, by default), evaluated exactly. The
    command generally jumps at ``t = 0`` (the leader's speed starts there),
    so no interpolation reaches across it: delayed times before 0 use the
    history, those in the first step after 0 the quadratic through grid
    points 0, 1, 2; and the step in which the jump arrives, ``t = delay``,
    is split there like a switching time.
"""

import functools
import math

import numpy as np

from .nonlinear import Saturation

__all__ = ["BatchIntegrator", "phase_table", "steps_per_period"]

#: Smallest number of steps per leader period (default of `steps_per_period`).
DEFAULT_STEPS_PER_PERIOD = 256
#: Default largest step, as a fraction of the fastest linear time constant.
DEFAULT_STEP_FRACTION = 0.2
#: Largest step over the actuation delay: no interpolation, one-sided ones at
#: kinks included, may reach ahead of the step being taken.
DELAY_STEPS = 5
#: Kinks of a_cmd remembered per case until their delayed copy has passed.
KINK_SLOTS = 12


def phase_table(n_steps):
    """``sin`` and ``cos`` of ``pi j / n_steps`` for ``j = 0 .. 2 n_steps - 1``.

    The leader's phase at half steps. Depends on `n_steps` only.
    """
    angle = np.pi * np.arange(2 * n_steps) / n_steps
    return np.sin(angle), np.cos(angle)


def default_max_step(model):
    """Default largest step [s]: 0.2 / (fastest pole of the linear loop).

    The linear loop ``s^2 - k3 s + k1`` (its fastest pole, magnitude
    ``lambda``) is the stiffest regime of the saturated loop, since a
    saturated block opens the loop. With ``h lambda <= 0.2`` the linear
    steady state is within 1.5e-7 of T(j omega) at 128 steps per period and
    within 3e-8 at 256 (measured, seed's default gains, 0.01-0.5 Hz).
    """
    poles = np.roots([1.0, -model.k3, model.k1])
    return DEFAULT_STEP_FRACTION / float(np.max(np.abs(poles)))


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

    ``N = max(minimum, T / max_step, DELAY_STEPS T / delay)`` (DELAY_STEPS =
    5) with
    ``T = 2 pi / omega``, rounded up onto a fixed ladder of values.

    Parameters
    ----------
    model : CarFollowingModel
    omega : array_like
        Leader frequencies [rad/s], > 0.
    minimum : int, optional
        Smallest number of steps per period; default 256.
    max_step : float, optional
        Largest step [s]; default `default_max_step` of the model.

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
    if model.actuation_delay > 0:
        need = np.maximum(need, np.ceil(DELAY_STEPS * period / model.actuation_delay))
    return _ladder(need)


def _lagrange_weights(theta):
    """Cubic Lagrange weights on nodes -1, 0, 1, 2 at ``theta`` in [0, 1)."""
    return np.stack([
        -theta * (theta - 1) * (theta - 2) / 6,
        (theta + 1) * (theta - 1) * (theta - 2) / 2,
        -(theta + 1) * theta * (theta - 2) / 2,
        (theta + 1) * theta * (theta - 1) / 6,
    ], axis=-1)


#: Monomial coefficients of the cubic through values at theta = 0, 1/3, 2/3, 1.
_CUBIC_FROM_THIRDS = np.linalg.inv(np.vander([0.0, 1 / 3, 2 / 3, 1.0], 4,
                                             increasing=True))
#: Crossings closer than this to a grid point (in steps) are not split off.
_MIN_PIECE = 1e-9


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


class BatchIntegrator:
    """RK4 on a batch of cases that share the number of steps per period.

    Each step is first taken whole. Where a saturation switches during the
    step (an input crosses a finite limit between the two grid points), that
    case's step is taken again in pieces split at the crossing times, which
    are located on the cubic through the switching signal at ``theta = 0,
    1/3, 2/3, 1`` (the inner values from the Hermite dense output). Each
    piece then has its kink at an end, so RK4 keeps its order; a switch
    missed entirely within one step (a graze) costs O(h^2) of its tiny
    excursion.

    Parameters
    ----------
    model : CarFollowingModel
    omega, amplitude : array_like
        Leader frequency [rad/s] and amplitude R [m] per case (1-D, same
        length).
    n_steps : int
        Steps per leader period, shared by the batch.
    v_tilde, p : array_like, optional
        Initial unsaturated speed [m/s] and position [m]; 0 by default.
    accel_history : array_like of complex, optional
        Phasor H of ``a_cmd(t) = Im(H exp(j omega t))`` [m/s^2] for ``t < 0``;
        used only with an actuation delay. 0 by default.

    Attributes
    ----------
    step_index : int
        Steps taken; case i is at time ``step_index * step[i]``.
    step : ndarray
        Step size per case [s].
    v_tilde, p : ndarray
        Current state.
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

    def __init__(self, model, omega, amplitude, n_steps, *, v_tilde=None, p=None,
                 accel_history=None):
        self.model = model
        self.omega = np.asarray(omega, dtype=float).ravel()
        self.amplitude = self._per_case(amplitude, 0.0)
        self._speed_amplitude = self.amplitude * self.omega
        self.n_steps = int(n_steps)
        self.step = 2 * np.pi / (self.omega * self.n_steps)
        self._sin, self._cos = phase_table(self.n_steps)
        self.v_tilde = self._per_case(v_tilde, 0.0)
        self.p = self._per_case(p, 0.0)
        self.step_index = 0
        self.splits = 0
        self._sample = None
        self._grid_leader = (None, None, None)
        self._sides = None
        self._switches = [
            (block.inputs[0], bound)
            for block in model.blocks if isinstance(block.function, Saturation)
            for bound in (block.function.lower, block.function.upper)
            if math.isfinite(bound)]
        # Switches of a saturation feeding the controller put kinks in a_cmd.
        producer = next(b for b in model.blocks if b.output == "a_cmd")
        feeds = {block.inputs[0] for block in model.blocks
                 if isinstance(block.function, Saturation)
                 and block.output in producer.inputs}
        self._kink_source = [name in feeds for name, _ in self._switches]
        self.delay = float(model.actuation_delay)
        if self.delay > 0:
            history = self._per_case(accel_history, 0.0, dtype=complex)
            self._init_delay(history)

    def _per_case(self, value, default, dtype=float):
        n = self.omega.size
        if value is None:
            return np.full(n, default, dtype=dtype)
        return np.broadcast_to(np.asarray(value, dtype=dtype), (n,)).copy()

    @property
    def size(self):
        """Number of cases."""
        return self.omega.size

    @property
    def time(self):
        """Current time of each case [s]."""
        return self.step_index * self.step

    # -- delay history -----------------------------------------------------
    def _init_delay(self, history):
        self._lag = self.delay / self.step
        if np.any(self._lag < DELAY_STEPS):
            raise ValueError(
                f"n_steps={self.n_steps} is too few for actuation_delay="
                f"{self.delay!r} s: the step must be <= delay / {DELAY_STEPS} "
                "(see steps_per_period)")
        # Node offsets (relative to the current step k) and weights of the
        # interpolation for the stages at k, k + 1/2 and k + 1.
        self._delay_base, self._delay_weights = [], []
        for stage in (0.0, 0.5, 1.0):
            shift = stage - self._lag
            base = np.floor(shift)
            self._delay_base.append(base.astype(np.int64))
            self._delay_weights.append(_lagrange_weights(shift - base))
        # The jump of a_cmd at t = 0 arrives at t = delay, inside this step.
        self._onset_step = np.floor(self._lag).astype(np.int64)
        self._onset_theta = self._lag - self._onset_step
        self._history = history
        # Positions (in steps) where a_cmd has a kink, and where its second
        # derivative jumps (a "bend"): a kink of a_cmd reaches a, hence v~'s
        # derivative, one delay later. The jump of a at t = delay is the first
        # kink.
        self._kinks = np.full((self.size, KINK_SLOTS), np.nan)
        self._bends = np.full((self.size, KINK_SLOTS), np.nan)
        self._kinks[:, 0] = self._lag
        self._bends[:, 0] = 2 * self._lag
        self._ring = int(np.max(np.ceil(self._lag))) + DELAY_STEPS + 1
        self._rows = np.arange(self.size)
        self._buffer = np.empty((self.size, self._ring))
        # The history before t = 0, at grid indices -ring+1 .. -1.
        for index in range(-self._ring + 1, 0):
            j = (2 * index) % (2 * self.n_steps)
            value = history.imag * self._cos[j] + history.real * self._sin[j]
            self._buffer[:, index % self._ring] = value

    def _interpolate_history(self, rows, base, weights):
        total = 0.0
        for node in range(4):
            column = (base + node - 1) % self._ring
            total = total + weights[..., node] * self._buffer[rows, column]
        return total

    def _near_start(self, rows, position, value):
        """Replace `value` where `position` (in steps) is below 1 (see the notes)."""
        if not np.any(position < 1):
            return value

        def fetch(node):
            return self._buffer[rows, node % self._ring]

        return _one_sided(position, value, self._history[rows], self.n_steps, fetch)

    def _one_sided_cubic(self, rows, position, reference, breaks):
        """The cubic on the `reference` side of the break nearest `position`.

        Returns ``(hit, value, origin)``: the rows whose usual stencil has a
        break strictly inside, the one-sided value there, and its first node.
        """
        base = np.floor(position)[:, None]
        inside = (breaks > base - 1) & (breaks < base + 2)
        hit = inside.any(axis=1)
        if not hit.any():
            return hit, None, None
        distance = np.where(inside, np.abs(breaks - position[:, None]), np.inf)
        nearest = breaks[np.arange(breaks.shape[0]), np.argmin(distance, axis=1)]
        nearest = np.where(hit, nearest, 0.0)
        origin = np.where(reference < nearest, np.floor(nearest) - 3, np.ceil(nearest))
        x = position - origin
        weights = (-(x - 1) * (x - 2) * (x - 3) / 6, x * (x - 2) * (x - 3) / 2,
                   -x * (x - 1) * (x - 3) / 2, x * (x - 1) * (x - 2) / 6)
        start = origin.astype(np.int64)
        value = 0.0
        for node, weight in enumerate(weights):
            value = value + weight * self._buffer[rows, (start + node) % self._ring]
        return hit, value, origin

    def _across_kinks(self, rows, position, reference, value):
        """Interpolate a_cmd without reaching across its kinks and bends.

        The side is that of `reference` (the middle of the piece being
        integrated, or the position itself). A kink always wins; a bend is
        avoided only where its one-sided stencil holds no kink (with a kink
        and a bend within three steps, that stencil is second order).
        """
        kinks = self._kinks[rows]
        hit, side, _ = self._one_sided_cubic(rows, position, reference, kinks)
        if hit.any():
            value = np.where(hit, side, value)
        bent, side, origin = self._one_sided_cubic(rows, position, reference,
                                                   self._bends[rows])
        if bent.any():
            clash = ((kinks > origin[:, None]) & (kinks < origin[:, None] + 3)).any(
                axis=1)
            value = np.where(bent & ~hit & ~clash, side, value)
        return value

    def _delayed_stage(self, stage, k):
        value = self._interpolate_history(
            self._rows, k + self._delay_base[stage], self._delay_weights[stage])
        position = k + stage / 2 - self._lag
        if self._live_kinks:
            value = self._across_kinks(self._rows, position, position, value)
        return self._near_start(self._rows, position, value)

    def _delayed_at(self, rows, k, theta, reference=None):
        position = (k + theta) - self._lag[rows]
        if reference is None:
            reference = position
        else:
            # A piece ending or starting at the delay onset sees only its own
            # side of the jump, whatever the rounding of its end points.
            position = np.where(reference < 0, np.minimum(position, -1e-300),
                                np.maximum(position, 0.0))
        base = np.floor(position)
        value = self._interpolate_history(rows, base.astype(np.int64),
                                          _lagrange_weights(position - base))
        if self._live_kinks:
            value = self._across_kinks(rows, position, reference, value)
        return self._near_start(rows, position, value)

    @property
    def _live_kinks(self):
        return self.delay > 0

    def _remember_kinks(self, rows, positions):
        """Store a kink of a_cmd (position in steps) and its bend a delay later."""
        for row, position in zip(rows, positions, strict=True):
            for slots, value in ((self._kinks[row], position),
                                 (self._bends[row], position + self._lag[row])):
                free = np.flatnonzero(np.isnan(slots))
                slots[free[0] if free.size else int(np.argmin(slots))] = value

    # -- right-hand side -----------------------------------------------------
    def _evaluate_grid(self, half_step, v_tilde, p, delayed):
        """model.evaluate for all cases at a half-step of the phase table."""
        # Two stages share each half step (the midpoint's two, and the end's
        # with the next sample), so the leader is computed once per half step.
        if self._grid_leader[0] != half_step:
            j = half_step % (2 * self.n_steps)
            self._grid_leader = (half_step, self.amplitude * self._sin[j],
                                 self._speed_amplitude * self._cos[j])
        _, p_lead, v_lead = self._grid_leader
        return self.model.evaluate(p_lead, v_lead, v_tilde, p, a_cmd_delayed=delayed)

    def _evaluate_rows(self, rows, k, theta, v_tilde, p, reference=None, leader=None):
        """model.evaluate for some cases at ``t = (k + theta) step``.

        `leader`, if given, is ``(amplitude[rows], (amplitude omega)[rows])``.
        """
        angle = (2 * np.pi / self.n_steps) * ((k % self.n_steps) + theta)
        delayed = (self._delayed_at(rows, k, theta, reference) if self.delay > 0
                   else None)
        if leader is None:
            leader = self._leader(rows)
        return self.model.evaluate(leader[0] * np.sin(angle), leader[1] * np.cos(angle),
                                   v_tilde, p, a_cmd_delayed=delayed)

    def _leader(self, rows):
        return self.amplitude[rows], self._speed_amplitude[rows]

    def sample(self):
        """Loop signals at the current grid point (the ``model.evaluate`` dict).

        The dict is also the first Runge-Kutta stage of the next step, so
        sampling costs nothing extra.
        """
        if self._sample is None:
            k = self.step_index
            delayed = self._delayed_stage(0, k) if self.delay > 0 else None
            self._sample = self._evaluate_grid(2 * k, self.v_tilde, self.p, delayed)
            if self.delay > 0:
                self._buffer[:, k % self._ring] = self._sample["a_cmd"]
        return self._sample

    def advance(self):
        """Take one step for every case, split at switching times where needed."""
        first = self.sample()
        k = self.step_index
        h = self.step
        mid_delay = end_delay = None
        if self.delay > 0:
            mid_delay, end_delay = self._delayed_stage(1, k), self._delayed_stage(2, k)
        v0, p0 = self.v_tilde, self.p
        self.v_tilde, self.p = rk4_step(
            first,
            lambda v, p: self._evaluate_grid(2 * k + 1, v, p, mid_delay),
            lambda v, p: self._evaluate_grid(2 * k + 2, v, p, end_delay),
            v0, p0, h)
        self.step_index = k + 1
        self._sample = None
        if self._switches or self.delay > 0:
            self._split_at_switches(k, first, v0, p0)

    # -- switching -------------------------------------------------------------
    def _split_at_switches(self, k, first, v0, p0):
        last = self.sample()
        # The sides of `first` were found as `last` of the step before.
        before = self._sides if self._sides is not None else self._switch_sides(first)
        self._sides = self._switch_sides(last)
        crossed = [b != a for b, a in zip(before, self._sides, strict=True)]
        hit = (functools.reduce(np.logical_or, crossed) if crossed
               else np.zeros(self.size, dtype=bool))
        arrivals = None
        if self.delay > 0:
            onset = ((self._onset_step == k) & (self._onset_theta > _MIN_PIECE)
                     & (self._onset_theta < 1 - _MIN_PIECE))
            hit = hit | onset
        if self._live_kinks:
            # Forget kinks whose delayed copy is past every stencil.
            horizon = (k - self._lag - DELAY_STEPS - 2)[:, None]
            self._kinks[self._kinks < horizon] = np.nan
            self._bends[self._bends < horizon] = np.nan
            arrivals = (np.concatenate([self._kinks, self._bends], axis=1)
                        + (self._lag - k)[:, None])
            arrivals = np.where((arrivals > _MIN_PIECE) & (arrivals < 1 - _MIN_PIECE),
                                arrivals, 1.0)
            hit = hit | (arrivals < 1).any(axis=1)
        # Most steps switch nothing: count_nonzero is the cheapest test.
        if not np.count_nonzero(hit):
            return
        rows = np.flatnonzero(hit)
        self.splits += rows.size
        h = self.step[rows]
        leader = self._leader(rows)
        extra = 0 if arrivals is None else 1 + arrivals.shape[1]
        cuts = np.ones((rows.size, len(self._switches) + extra))
        # One root solve for every (case, limit) pair that was crossed.
        pairs = [(column, np.flatnonzero(mask[rows]))
                 for column, mask in enumerate(crossed)]
        pairs = [(column, at) for column, at in pairs if at.size]
        if pairs:
            inner = self._inner_signals(rows, k, h, leader, first, last, v0, p0,
                                        {self._switches[column][0]
                                         for column, _ in pairs})
            values = np.concatenate([
                np.stack([first[name][rows[at]], inner[name][at],
                          inner[name][rows.size + at], last[name][rows[at]]],
                         axis=1) - bound
                for (name, bound), (column, at) in
                ((self._switches[column], (column, at)) for column, at in pairs)])
            theta = _cubic_root(values)
            usable = (theta > _MIN_PIECE) & (theta < 1 - _MIN_PIECE)
            start = 0
            for column, at in pairs:
                piece = slice(start, start + at.size)
                cuts[at, column] = np.where(usable[piece], theta[piece], 1.0)
                if self._live_kinks and self._kink_source[column]:
                    good = usable[piece]
                    self._remember_kinks(rows[at][good], k + theta[piece][good])
                start += at.size
        if self.delay > 0:
            column = len(self._switches)
            cuts[:, column] = np.where(onset[rows], self._onset_theta[rows], 1.0)
            cuts[:, column + 1:] = arrivals[rows]
        cuts = np.sort(cuts, axis=1)
        edge = np.ones((rows.size, 1))
        pieces = np.concatenate([0 * edge, cuts, edge], axis=1)
        # Pieces needed by the row with the most cuts (each row is sorted).
        used = np.count_nonzero(np.minimum.reduce(cuts, axis=0) < 1.0) + 1
        v, p = v0[rows], p0[rows]
        # The first piece starts at the grid point: its first stage is `first`
        # (of which RK4 reads the derivatives only).
        start = {key: first[key][rows] for key in ("d_v_tilde", "d_p")}
        for i in range(used):
            v, p = self._substep(rows, k, pieces[:, i], pieces[:, i + 1] - pieces[:, i],
                                 v, p, start, leader, h)
            start = None
        self.v_tilde[rows], self.p[rows] = v, p
        self._resample(rows, leader)
        self._sides = self._switch_sides(self._sample)

    def _inner_signals(self, rows, k, h, leader, first, last, v0, p0, names):
        """Signals at theta = 1/3 then 2/3 of step k, from the dense output.

        The states come from the Hermite interpolant; the other signals of
        `names` need one `model.evaluate` (for both thirds at once).
        """
        ends = [(v0[rows], last["v_tilde"][rows], first["d_v_tilde"][rows],
                 last["d_v_tilde"][rows]),
                (p0[rows], last["p"][rows], first["d_p"][rows], last["d_p"][rows])]
        v, p = (np.concatenate([hermite(1 / 3, h, *end), hermite(2 / 3, h, *end)])
                for end in ends)
        if names <= {"v_tilde", "p"}:
            return {"v_tilde": v, "p": p}
        return self._evaluate_rows(np.concatenate([rows, rows]), k,
                                   np.repeat([1 / 3, 2 / 3], rows.size), v, p,
                                   leader=[np.concatenate([x, x]) for x in leader])

    def _switch_sides(self, sample):
        """Per (signal, limit) of `_switches`: where the signal is above it."""
        return [sample[name] > bound for name, bound in self._switches]

    def _substep(self, rows, k, start, length, v, p, s1, leader, h):
        """RK4 over ``[start, start + length]`` steps of step k, for some cases.

        `s1`, if not None, is the first stage (the signals at `start`);
        `leader` is `_leader` of the rows and `h` their step.
        """
        mid = start + 0.5 * length
        side = (k + mid) - self._lag[rows] if self.delay > 0 else None
        if s1 is None:
            s1 = self._evaluate_rows(rows, k, start, v, p, side, leader)
        return rk4_step(
            s1,
            lambda vm, pm: self._evaluate_rows(rows, k, mid, vm, pm, side, leader),
            lambda ve, pe: self._evaluate_rows(rows, k, start + length, ve, pe, side,
                                               leader),
            v, p, length * h)

    def _resample(self, rows, leader):
        """Recompute the grid sample of some cases after their step was redone."""
        k = self.step_index
        delayed = None
        if self.delay > 0:
            delayed = self._interpolate_history(
                rows, k + self._delay_base[0][rows], self._delay_weights[0][rows])
            position = k - self._lag[rows]
            if self._live_kinks:
                delayed = self._across_kinks(rows, position, position, delayed)
            delayed = self._near_start(rows, position, delayed)
        j = (2 * k) % (2 * self.n_steps)
        fresh = self.model.evaluate(leader[0] * self._sin[j], leader[1] * self._cos[j],
                                    self.v_tilde[rows], self.p[rows],
                                    a_cmd_delayed=delayed)
        # In place: this sample was made in this step and nobody holds it
        # yet, and where two of its signals are one array (an integrator
        # derivative and its source, a state) the values written are equal.
        for key, value in fresh.items():
            self._sample[key][rows] = value
        if self.delay > 0:
            self._buffer[rows, k % self._ring] = fresh["a_cmd"]

    def select(self, keep):
        """Drop every case not in `keep` (an index array or boolean mask)."""
        keep = np.arange(self.size)[keep]
        self.omega, self.amplitude = self.omega[keep], self.amplitude[keep]
        self._speed_amplitude = self._speed_amplitude[keep]
        self._grid_leader = (None, None, None)
        self._sides = None
        self.step = self.step[keep]
        self.v_tilde, self.p = self.v_tilde[keep], self.p[keep]
        if self._sample is not None:
            self._sample = {key: value[keep] for key, value in self._sample.items()}
        if self.delay > 0:
            self._lag = self._lag[keep]
            self._onset_step = self._onset_step[keep]
            self._onset_theta = self._onset_theta[keep]
            self._history = self._history[keep]
            self._kinks, self._bends = self._kinks[keep], self._bends[keep]
            self._delay_base = [base[keep] for base in self._delay_base]
            self._delay_weights = [w[keep] for w in self._delay_weights]
            self._buffer = self._buffer[keep]
            self._rows = np.arange(keep.size)

    def delayed_command(self, times, a_cmd_grid):
        """``a_cmd(t - delay)`` interpolated as the integrator does (for output).

        Parameters
        ----------
        times : ndarray, shape (n, m)
            Output times per case [s].
        a_cmd_grid : ndarray, shape (n, K + 1)
            ``a_cmd`` at grid points 0..K.
        """
        position = (times - self.delay) / self.step[:, None]
        base = np.floor(position)
        weights = _lagrange_weights(position - base)
        base = base.astype(np.int64)
        last = a_cmd_grid.shape[1] - 1
        rows = np.arange(self.size)[:, None]

        def fetch(node):
            return a_cmd_grid[rows, np.clip(node, 0, last)]

        total = 0.0
        for node in range(4):
            total = total + weights[..., node] * fetch(base + node - 1)
        return _one_sided(position, total, self._history[:, None], self.n_steps,
                          fetch)


def _one_sided(position, value, history, n_steps, fetch):
    """Delayed command near the jump at t = 0 (position in steps from t = 0).

    Before 0: the history sinusoid, exactly. In [0, 1): the quadratic
    through grid points 0, 1, 2 (`fetch(index)` returns their values).
    Elsewhere: `value` unchanged.
    """
    angle = (2 * np.pi / n_steps) * np.minimum(position, 0.0)
    before = history.imag * np.cos(angle) + history.real * np.sin(angle)
    x = np.clip(position, 0.0, 1.0)
    zero = np.zeros(np.shape(position), dtype=np.int64)
    first = (fetch(zero) * (x - 1) * (x - 2) / 2 - fetch(zero + 1) * x * (x - 2)
             + fetch(zero + 2) * x * (x - 1) / 2)
    return np.where(position < 0, before, np.where(position < 1, first, value))


def rk4_step(first, middle, end, v_tilde, p, h):
    """One classical Runge-Kutta step of the loop state ``(v_tilde, p)``.

    The one RK4 of the fast backends (`BatchIntegrator` and
    `avsat.platoon_sim.PlatoonIntegrator`, on grid steps and on the pieces of
    a split step), so both take the same arithmetic, in the same order.

    Parameters
    ----------
    first : mapping
        The loop signals at the start of the step (``'d_v_tilde'``,
        ``'d_p'``), e.g. the integrator's current sample.
    middle, end : callable
        ``f(v_tilde, p)``: the signals at the middle and at the end of the
        step for the given state (the leader, and any delay, evaluated there).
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

