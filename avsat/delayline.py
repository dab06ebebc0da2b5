"""One exact delay of the fast simulator: a history on the time grid, interpolated.

A `DelayLine` keeps the delay input ``r`` of every case at the grid points
of the last few delays (a ring buffer) and returns the delay output
``e(t) = r(t - d)`` at the Runge-Kutta stage times:

* the cubic Lagrange interpolant of the four nearest grid values (fourth
  order where r is smooth). This needs ``h <= d / 5`` (`DELAY_STEPS`), so
  that no stencil, the one-sided ones below included, reaches the step being
  taken; `avsat.fastsim.steps_per_period` enforces it;
* before ``t = 0`` the history sinusoid ``Im(H exp(j omega t))`` of the
  history phasor H (0, rest, by default), exactly; r generally jumps at
  ``t = 0`` (the leader starts there), so in the first step after 0 the
  quadratic through grid points 0, 1, 2 replaces the cubic;
* r has *kinks* (a jump of its derivative) and *bends* (of its second
  derivative) at known times: where a saturation switches, and where an
  earlier kink or the jump at 0 arrives at a delay output and passes through
  the loop (`avsat.loopplan.LoopPlan.relative_degree`). The line remembers
  them (`KINK_SLOTS` of each per case), and no stencil reaches across one:
  a one-sided cubic is used instead, on the side of a reference point (the
  middle of the piece being integrated). A kink always wins; a bend is
  avoided only where its one-sided stencil holds no kink;
* in a chain of delays (a delay input that depends on another delay's
  output without dynamics) r also *jumps* where the jump at ``t = 0`` of
  an earlier delay's input arrives at its output. These jumps are known
  from the start (sums of the lags along the chain); no stencil reaches
  across one either (`across_jumps`: the rule at ``t = 0`` on the far side,
  a one-sided cubic before it).

The integrator splits the step in which a kink, a bend or a jump arrives
at the delay output there (`arrivals`, `onset`), so RK4 keeps its order.
"""

import numpy as np

__all__ = ["DELAY_STEPS", "KINK_SLOTS", "DelayLine", "across_jumps", "lagrange_weights",
           "one_sided"]

#: Largest step over the delay: no interpolation, one-sided ones at kinks
#: included, may reach ahead of the step being taken.
DELAY_STEPS = 5
#: Kinks (and bends) of r remembered per case until their delayed copy has passed.
KINK_SLOTS = 12
#: Crossings closer than this to a grid point (in steps) are not split off.
MIN_PIECE = 1e-9


def lagrange_weights(theta):
    """Cubic Lagrange weights on nodes -1, 0, 1, 2 at ``theta`` in [0, 1)."""
    return np.stack([
        -theta * (theta - 1) * (theta - 2) / 6,
        (theta + 1) * (theta - 1) * (theta - 2) / 2,
        -(theta + 1) * theta * (theta - 2) / 2,
        (theta + 1) * theta * (theta - 1) / 6,
    ], axis=-1)


def one_sided(position, value, history, n_steps, fetch):
    """Delay output near the jump at t = 0 (position in steps from t = 0).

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


def across_jumps(position, reference, value, jumps, fetch):
    """Delay output near jumps of r at known positions (in steps), one side each.

    A jump of r at P (its grid values from P on are after it) is treated as
    the jump at t = 0 (`one_sided`) on its far side: in ``[P, ceil(P) + 1)``
    the quadratic through grid points ``ceil(P)`` to ``ceil(P) + 2``, which
    for an integer P is the rule at 0. Before P, where the cubic stencil
    holds a point at or after P, the cubic through the four grid points
    before P, ``ceil(P) - 4`` to ``ceil(P) - 1``. `reference` picks the side;
    elsewhere `value` is unchanged.

    Parameters
    ----------
    position, reference, value : ndarray
        Position and side of each read [steps], its usual interpolant; the
        cases along the first axis.
    jumps : ndarray, shape (n_cases, n_jumps)
        Jump positions of r [steps]; NaN for none.
    fetch : callable
        ``fetch(index)``: r at grid points `index` (shaped like `position`).
    """
    shape = (jumps.shape[0],) + (1,) * (np.ndim(position) - 1)
    base = np.floor(position)
    for column in range(jumps.shape[1]):
        jump = jumps[:, column].reshape(shape)
        after = reference >= jump
        pre = ~after & (base + 2 >= jump)
        post = after & (base - 1 < jump)
        if not (pre.any() or post.any()):
            continue
        jump = np.where(np.isnan(jump), 0.0, jump)
        first = np.ceil(jump).astype(np.int64)
        x = np.minimum(position, jump) - (first - 4)
        before = (-(x - 1) * (x - 2) * (x - 3) / 6 * fetch(first - 4)
                  + x * (x - 2) * (x - 3) / 2 * fetch(first - 3)
                  - x * (x - 1) * (x - 3) / 2 * fetch(first - 2)
                  + x * (x - 1) * (x - 2) / 6 * fetch(first - 1))
        x = np.maximum(position, jump) - first
        later = (fetch(first) * (x - 1) * (x - 2) / 2 - fetch(first + 1) * x * (x - 2)
                 + fetch(first + 2) * x * (x - 1) / 2)
        value = np.where(pre, before, np.where(post, later, value))
    return value


class DelayLine:
    """The history of one delay input for a batch of cases, and its interpolation.

    Parameters
    ----------
    seconds : float
        The delay d [s], > 0.
    step : ndarray
        Step of each case [s].
    n_steps : int
        Steps per leader period (shared by the batch).
    history : ndarray of complex
        Per case, the phasor H of ``r(t) = Im(H exp(j omega t))`` for t < 0.
    phase_table : (ndarray, ndarray)
        ``sin``, ``cos`` of the leader's phase at half steps
        (`avsat.fastsim.phase_table`).
    name : str
        Name of the delay block (for messages).

    Attributes
    ----------
    lag : ndarray
        The delay in steps, per case (>= `DELAY_STEPS`).
    kinks, bends : ndarray, shape (n_cases, KINK_SLOTS)
        Positions (in steps from t = 0) of the remembered kinks and bends of
        r; NaN for a free slot.
    jumps : ndarray, shape (n_cases, n_jumps)
        Positions of the jumps of r after t = 0 (a chain of delays,
        `add_jumps`); none by default, NaN once passed.
    """

    def __init__(self, seconds, step, n_steps, history, phase_table, name):
        self.seconds = float(seconds)
        self.name = name
        self.n_steps = int(n_steps)
        self.step = step
        self.lag = self.seconds / step
        if np.any(self.lag < DELAY_STEPS):
            raise ValueError(
                f"n_steps={self.n_steps} is too few for actuation_delay="
                f"{self.seconds!r} s (delay block {name!r}): the step must be "
                f"<= delay / {DELAY_STEPS} (see steps_per_period)")
        # Node offsets (relative to the current step k) and weights of the
        # interpolation for the stages at k, k + 1/2 and k + 1.
        self.base, self.weights = [], []
        for stage in (0.0, 0.5, 1.0):
            shift = stage - self.lag
            base = np.floor(shift)
            self.base.append(base.astype(np.int64))
            self.weights.append(lagrange_weights(shift - base))
        # The jump of r at t = 0 arrives at the output at t = d, inside this step.
        self.onset_step = np.floor(self.lag).astype(np.int64)
        self.onset_theta = self.lag - self.onset_step
        self.history = history
        size = self.lag.size
        self.kinks = np.full((size, KINK_SLOTS), np.nan)
        self.bends = np.full((size, KINK_SLOTS), np.nan)
        self.jumps = np.empty((size, 0))
        self.ring = int(np.max(np.ceil(self.lag))) + DELAY_STEPS + 1
        self.rows = np.arange(size)
        self.buffer = np.empty((size, self.ring))
        sin, cos = phase_table
        # The history before t = 0, at grid indices -ring+1 .. -1 (in one
        # go: a long delay on short steps has millions of them)
        index = np.arange(-self.ring + 1, 0)
        j = (2 * index) % (2 * self.n_steps)
        self.buffer[:, index % self.ring] = (history.imag[:, None] * cos[j]
                                             + history.real[:, None] * sin[j])
        self._stage_tables()
        self._stale_gap()

    def _stage_tables(self):
        """Per-stage tables that `stage` reads every step (they depend on the lag)."""
        # `stage` runs at every Runge-Kutta stage on small arrays, where the
        # per-call overhead of numpy dominates: its four stencil nodes are
        # gathered in one `take` from the flat buffer (row offsets added
        # here once), and `_near_start` is skipped by comparing the stage
        # time with the longest lag alone.
        self._stencils = [base[:, None] + np.arange(-1, 3) for base in self.base]
        self._row_offsets = (np.arange(self.lag.size) * self.ring)[:, None]
        self._longest_lag = float(self.lag.max()) if self.lag.size else 0.0
        self._ones = None

    def _stale_gap(self):
        """Mark the event-free stretch (`_quiet`) stale: a table gained an entry."""
        self._gap = (np.inf, -np.inf)

    def _quiet(self, time, margin):
        """No kink, bend or jump of any case arrives within `margin` steps of `time`.

        `time` is in steps from t = 0 at the delay output; an event at
        position P of r arrives there at ``P + lag``. The gap between the
        arrivals on either side of `time` is cached: entries are only added
        by `remember`, `remember_all` and `add_jumps` (which make it stale),
        and `forget` and `select` only remove some, which keeps it valid.
        """
        low, high = self._gap
        if not low <= time < high:
            arrivals = np.concatenate([self.kinks, self.bends, self.jumps], axis=1)
            arrivals = arrivals + self.lag[:, None]
            before = arrivals[arrivals <= time]
            after = arrivals[arrivals > time]
            low = float(before.max()) if before.size else -np.inf
            high = float(after.min()) if after.size else np.inf
            self._gap = (low, high)
        return low + margin <= time <= high - margin

    # -- writing ------------------------------------------------------------------
    def write(self, k, values, rows=None):
        """Store r at grid point k (for all cases, or for `rows`)."""
        if rows is None:
            self.buffer[:, k % self.ring] = values
        else:
            self.buffer[rows, k % self.ring] = values

    def remember(self, kind, rows, positions):
        """Store kinks or bends (``kind``) of r at `positions` [steps] of `rows`.

        A full table drops its oldest entry.
        """
        table = self.kinks if kind == "kink" else self.bends
        self._stale_gap()
        for row, position in zip(rows, positions, strict=True):
            slots = table[row]
            free = np.flatnonzero(np.isnan(slots))
            slots[free[0] if free.size else int(np.argmin(slots))] = position

    def remember_all(self, kind, positions):
        """Store one kink or bend per case (`positions`) in its first free slot."""
        table = self.kinks if kind == "kink" else self.bends
        self._stale_gap()
        free = np.isnan(table)
        if not free.any(axis=1).all():
            self.remember(kind, self.rows, positions)
            return
        table[self.rows, np.argmax(free, axis=1)] = positions

    def add_jumps(self, positions):
        """Store a jump of r at `positions` [steps], one per case."""
        self.jumps = np.concatenate([self.jumps, np.asarray(positions)[:, None]],
                                    axis=1)
        self._stale_gap()
        self._ones = None

    def forget(self, k):
        """Drop kinks, bends and jumps whose delayed copy is past every stencil."""
        horizon = (k - self.lag - DELAY_STEPS - 2)[:, None]
        self.kinks[self.kinks < horizon] = np.nan
        self.bends[self.bends < horizon] = np.nan
        if self.jumps.shape[1]:
            self.jumps[self.jumps < horizon] = np.nan

    # -- arrivals in step k --------------------------------------------------------
    def onset(self, k):
        """Cases whose jump at t = 0 arrives strictly inside step k."""
        return ((self.onset_step == k) & (self.onset_theta > MIN_PIECE)
                & (self.onset_theta < 1 - MIN_PIECE))

    def arrivals(self, k):
        """Where in step k (fraction) each kink, bend and jump arrives; 1 for none.

        The result is read-only.
        """
        # Most steps have no arrival: then the answer is the same ones.
        if self._quiet(k + 0.5, 1.5):
            if self._ones is None:
                width = self.kinks.shape[1] + self.bends.shape[1] + self.jumps.shape[1]
                self._ones = np.ones((self.lag.size, width))
                self._ones.flags.writeable = False
            return self._ones
        tables = [self.kinks, self.bends]
        if self.jumps.shape[1]:
            tables.append(self.jumps)
        arrivals = np.concatenate(tables, axis=1) + (self.lag - k)[:, None]
        return np.where((arrivals > MIN_PIECE) & (arrivals < 1 - MIN_PIECE),
                        arrivals, 1.0)

    # -- reading ----------------------------------------------------------------------
    def _interpolate(self, rows, base, weights):
        total = 0.0
        for node in range(4):
            column = (base + node - 1) % self.ring
            total = total + weights[..., node] * self.buffer[rows, column]
        return total

    def _near_start(self, rows, position, value):
        """Replace `value` where `position` (in steps) is below 1 (see the notes)."""
        if not np.any(position < 1):
            return value

        def fetch(node):
            return self.buffer[rows, node % self.ring]

        return one_sided(position, value, self.history[rows], self.n_steps, fetch)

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
            value = value + weight * self.buffer[rows, (start + node) % self.ring]
        return hit, value, origin

    def _across_jumps(self, rows, position, reference, value):
        """`across_jumps` on this line's buffer (unchanged without jumps)."""
        if not self.jumps.shape[1]:
            return value

        def fetch(node):
            return self.buffer[rows, node % self.ring]

        return across_jumps(position, reference, value, self.jumps[rows], fetch)

    def _across_kinks(self, rows, position, reference, value):
        """Interpolate r without reaching across its kinks and bends."""
        kinks = self.kinks[rows]
        hit, side, _ = self._one_sided_cubic(rows, position, reference, kinks)
        if hit.any():
            value = np.where(hit, side, value)
        bent, side, origin = self._one_sided_cubic(rows, position, reference,
                                                   self.bends[rows])
        if bent.any():
            clash = ((kinks > origin[:, None]) & (kinks < origin[:, None] + 3)).any(
                axis=1)
            value = np.where(bent & ~hit & ~clash, side, value)
        return value

    def stage(self, index, k):
        """The delay output of every case at stage `index` (0, 1/2, 1) of step k."""
        nodes = self.buffer.reshape(-1).take(
            self._row_offsets + (k + self._stencils[index]) % self.ring)
        terms = self.weights[index] * nodes
        # The sum in `_interpolate`'s order, so that the value is the same.
        value = 0.0 + terms[:, 0] + terms[:, 1] + terms[:, 2] + terms[:, 3]
        time = k + index / 2
        # A kink, bend or jump changes the value only within 2 steps of the
        # position (`_one_sided_cubic`, `across_jumps`); 3 leaves room for
        # the rounding of ``P + lag``.
        if not self._quiet(time, 3.0):
            position = time - self.lag
            value = self._across_kinks(self.rows, position, position, value)
            value = self._across_jumps(self.rows, position, position, value)
        # The smallest position is that of the longest lag (rounding is monotone).
        if time - self._longest_lag < 1:
            value = self._near_start(self.rows, time - self.lag, value)
        return value

    def at_grid(self, rows, k):
        """The delay output of some cases at grid point k."""
        value = self._interpolate(rows, k + self.base[0][rows], self.weights[0][rows])
        position = k - self.lag[rows]
        value = self._across_kinks(rows, position, position, value)
        value = self._across_jumps(rows, position, position, value)
        return self._near_start(rows, position, value)

    def at(self, rows, k, theta, reference=None):
        """The delay output of some cases at ``t = (k + theta) step``.

        `reference` (in steps from t = 0, delayed) picks the side of a kink,
        a bend and of the jump at 0: a piece ending or starting at one sees
        only its own side, whatever the rounding of its end points.
        """
        position = (k + theta) - self.lag[rows]
        if reference is None:
            reference = position
        else:
            position = np.where(reference < 0, np.minimum(position, -1e-300),
                                np.maximum(position, 0.0))
        base = np.floor(position)
        value = self._interpolate(rows, base.astype(np.int64),
                                  lagrange_weights(position - base))
        value = self._across_kinks(rows, position, reference, value)
        value = self._across_jumps(rows, position, reference, value)
        return self._near_start(rows, position, value)

    def output(self, times, grid):
        """``r(t - d)`` at output times, interpolated from r on the grid.

        Parameters
        ----------
        times : ndarray, shape (n_cases, n_t)
            Output times per case [s].
        grid : ndarray, shape (n_cases, K + 1)
            r at grid points 0..K.
        """
        position = (times - self.seconds) / self.step[:, None]
        base = np.floor(position)
        weights = lagrange_weights(position - base)
        base = base.astype(np.int64)
        last = grid.shape[1] - 1
        rows = np.arange(grid.shape[0])[:, None]

        def fetch(node):
            return grid[rows, np.clip(node, 0, last)]

        total = 0.0
        for node in range(4):
            total = total + weights[..., node] * fetch(base + node - 1)
        if self.jumps.shape[1]:
            total = across_jumps(position, position, total, self.jumps, fetch)
        return one_sided(position, total, self.history[:, None], self.n_steps, fetch)

    def select(self, keep):
        """Keep only the cases in `keep` (index array)."""
        self.lag, self.step = self.lag[keep], self.step[keep]
        self.onset_step = self.onset_step[keep]
        self.onset_theta = self.onset_theta[keep]
        self.history = self.history[keep]
        self.kinks, self.bends = self.kinks[keep], self.bends[keep]
        self.jumps = self.jumps[keep]
        self.base = [base[keep] for base in self.base]
        self.weights = [w[keep] for w in self.weights]
        self.buffer = self.buffer[keep]
        self.rows = np.arange(keep.size)
        self._stage_tables()
