"""Exact propagation of the saturated loop, one linear mode at a time.

Each saturation is in one of three modes, ``'lower'``, ``'linear'`` or
``'upper'``, so the loop has nine modes. In every mode the dynamics of
``(v_tilde, p)`` are linear with sinusoidal forcing. Augmenting the state with
the harmonic oscillator that generates the leader, ``s = R sin(wt)``,
``c = R cos(wt)``, and with a constant state ``L`` that carries the limits, each
mode becomes autonomous and homogeneous, ``y' = M y``, whose flow is
``expm(M t)``. Six more states ride along without feeding back: the running
integrals ``int e^{jwt} p dt``, ``int e^{jwt} v_tilde dt`` (first harmonics,
as ``xi' = -jw xi + p``, which is exact over whole periods) and ``int p dt``,
``int v_tilde dt`` (means). The augmented state has 11 entries, see the
``STATE_*`` indices.

Propagation is exact up to rounding: on a uniform grid of step ``h`` the
state is ``E^k y0`` with ``E = expm(M h)``, precomputed per mode (powers
stacked, so a whole segment costs one matrix product); between grid points
``expm(M tau)`` is a degree-20 Taylor polynomial, whose truncation error is
below ``(1/2)^21 / 21! ~ 1e-25`` because ``h`` is chosen with
``||M h||_inf <= 1/2``. The same polynomials give the switching functions
between grid points, so switch instants are located by safeguarded Newton
iterations on a polynomial, to rounding.

A switching function is ``a_cmd - a_max``, ``a_min - a_cmd``, ``v_tilde - v_max``
or ``v_min - v_tilde``, oriented so that it is negative inside the current
mode. A crossing is detected on the grid when the function becomes positive,
and also when it has a local maximum inside a grid interval that the tangent
lines at both ends allow to be positive (a grazing-type excursion that starts
and ends inside one interval); that case is confirmed on the polynomial. A
function touching zero tangentially is therefore either a switch of
vanishing length or none; both give the same state, because the vector field
is continuous across every switching surface (only its Jacobian jumps).
Hence the saltation matrices are the identity and the monodromy matrix is
the product of the mode-wise state-transition matrices.
"""

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MODE_NAMES", "PiecewiseLinearLoop", "Propagation"]

#: Names of the three modes of one saturation, by index.
MODE_NAMES = ("lower", "linear", "upper")
LOWER, LINEAR, UPPER = 0, 1, 2

# Augmented state layout.
STATE_V, STATE_P, STATE_S, STATE_C, STATE_L = 0, 1, 2, 3, 4
STATE_XP_RE, STATE_XP_IM, STATE_XV_RE, STATE_XV_IM = 5, 6, 7, 8
STATE_IP, STATE_IV = 9, 10
N_STATES = 11

TAYLOR_DEGREE = 20
#: Bound on ||M h||_inf that sets the grid step.
STEP_NORM = 0.5
#: Above this many segments in one propagation, something is chattering.
MAX_SEGMENTS = 2000


def _controller_gains(model):
    """Gains of the controller block on (p_lead, v_lead, p, v), from the table."""
    blocks = {block.name: block for block in model.blocks}
    try:
        controller = blocks["controller"]
        accel_sat = blocks["accel_saturation"].function
        velocity_sat = blocks["velocity_saturation"].function
    except KeyError as err:
        raise ValueError(f"model has no block {err} in its block table") from None
    gains = dict(zip(controller.inputs, controller.linear_gain, strict=True))
    expected = {"p_lead", "v_lead", "p", "v"}
    if set(gains) != expected:
        raise ValueError(f"controller inputs must be {sorted(expected)}, "
                         f"got {list(controller.inputs)}")
    return gains, accel_sat, velocity_sat


@dataclass(frozen=True)
class _Exit:
    """One switching function of a mode: row on y, and where it leads."""

    row: np.ndarray         # h(y) = row @ y, negative inside the mode
    saturation: int         # 0 accel, 1 velocity
    target: int             # mode index of that saturation after the crossing


class _Mode:
    """Precomputed flow data of one mode ``(accel_mode, velocity_mode)``."""

    def __init__(self, loop, accel_mode, velocity_mode):
        self.accel_mode, self.velocity_mode = accel_mode, velocity_mode
        self.matrix = loop.mode_matrix(accel_mode, velocity_mode)
        self.taylor = _taylor_terms(self.matrix)             # (K+1, n, n)
        step = _taylor_eval(self.taylor, loop.step)
        powers = np.empty((loop.n_steps + 1, N_STATES, N_STATES))
        powers[0] = np.eye(N_STATES)
        for k in range(loop.n_steps):
            powers[k + 1] = step @ powers[k]
        self.powers = powers                                  # E^k
        self.exits = loop.exits(accel_mode, velocity_mode)
        if self.exits:
            rows = np.array([e.row for e in self.exits])      # (m, n)
            # Values and slopes of the exit functions, stacked: (2m, n).
            self.exit_rows = np.concatenate([rows, rows @ self.matrix])
            self.exit_grid = np.einsum("mi,kij->kmj", self.exit_rows, powers)
            # Flat rows: one matrix-vector product per segment (gemv).
            self.exit_grid_rows = self.exit_grid.reshape(-1, N_STATES)
            self.exit_taylor = np.einsum("mi,kij->kmj", rows, self.taylor)

    def transition(self, tau, step, n_steps):
        """expm(M tau) for 0 <= tau <= n_steps * step (+ one step)."""
        k = min(int(tau // step), n_steps)
        return _taylor_eval(self.taylor, tau - k * step) @ self.powers[k]


def _taylor_terms(matrix):
    terms = np.empty((TAYLOR_DEGREE + 1, *matrix.shape))
    terms[0] = np.eye(matrix.shape[0])
    for n in range(1, TAYLOR_DEGREE + 1):
        terms[n] = terms[n - 1] @ matrix / n
    return terms


_EXPONENTS = np.arange(TAYLOR_DEGREE + 1)


def _taylor_eval(terms, tau):
    """sum_n tau^n terms[n] for a scalar tau (terms flattened or not)."""
    flat = terms.reshape(TAYLOR_DEGREE + 1, -1)
    return (float(tau) ** _EXPONENTS @ flat).reshape(terms.shape[1:])


def _poly(coefs, tau):
    """Value and derivative of sum_n coefs[n] tau^n (Horner; coefs a list)."""
    value, slope = 0.0, 0.0
    for c in reversed(coefs):
        slope = slope * tau + value
        value = value * tau + c
    return value, slope


_ROOT_EPS = 4 * float(np.finfo(float).eps)


def _poly_root(coefs, lo, hi, f_lo, f_hi):
    """Root in [lo, hi] of a polynomial with f(lo) <= 0 < f(hi) (either order).

    Newton steps from the secant point, kept inside the shrinking bracket,
    bisection otherwise; converged when the Newton step falls below rounding.
    """
    sign = 1.0 if f_lo <= 0 else -1.0
    eps = _ROOT_EPS
    span = f_hi - f_lo
    tau = lo - f_lo * (hi - lo) / span if span != 0 else 0.5 * (lo + hi)
    if not lo < tau < hi:
        tau = 0.5 * (lo + hi)
    for _ in range(200):
        value, slope = _poly(coefs, tau)
        value, slope = sign * value, sign * slope
        if value == 0.0:
            return tau
        if value < 0:
            lo = tau
        else:
            hi = tau
        newton = tau - value / slope if slope > 0 else math.nan
        if abs(newton - tau) <= eps * max(abs(tau), hi - lo, 1e-300):
            return min(max(newton, lo), hi)
        if hi - lo <= eps * max(abs(hi), 1e-300):
            return 0.5 * (lo + hi)
        tau = newton if lo < newton < hi else 0.5 * (lo + hi)
    return tau


def _derivative(coefs):
    return [n * c for n, c in enumerate(coefs) if n]


def _trim(coefs, width):
    """Drop trailing Taylor terms below rounding over [0, width]."""
    terms = np.abs(coefs) * width ** _EXPONENTS
    largest = terms.max()
    keep = (terms > 1e-18 * largest).nonzero()[0] if largest > 0 else [0]
    return coefs[:keep[-1] + 1].tolist()


@dataclass(frozen=True)
class Propagation:
    """Result of `PiecewiseLinearLoop.propagate` over the whole horizon.

    Attributes
    ----------
    final_state : ndarray, shape (11,)
        Augmented state at the end of the horizon.
    transition : ndarray, shape (11, 11)
        State-transition matrix of the augmented state over the horizon (the
        product of the mode-wise ``expm(M_i tau_i)``; saltation is the
        identity). Its leading 2x2 block is d(v_tilde, p)(T) / d(v_tilde, p)(0).
    segment_starts : ndarray
        Start time [s] of each segment; the first is 0.
    segment_modes : tuple of (int, int)
        ``(accel_mode, velocity_mode)`` of each segment, indices into
        `MODE_NAMES`.
    segment_states : ndarray, shape (n_segments, 11)
        Augmented state at the start of each segment.
    """

    final_state: np.ndarray
    transition: np.ndarray
    segment_starts: np.ndarray
    segment_modes: tuple
    segment_states: np.ndarray


class PiecewiseLinearLoop:
    """The saturated loop of a `CarFollowingModel` under ``p_lead = R sin(wt)``.

    Parameters
    ----------
    model : CarFollowingModel
        Without actuation delay. Gains and limits are read from its block
        table.
    omega : float
        Leader frequency [rad/s], > 0.
    periods : int, optional
        Horizon of `propagate` in forcing periods ``2 pi / omega``.

    Examples
    --------
    >>> from avsat.scenarios import default_model
    >>> loop = PiecewiseLinearLoop(default_model(), 1.0)
    >>> run = loop.propagate([0.0, 0.0], 1.0)
    >>> run.segment_modes
    ((1, 1),)
    """

    def __init__(self, model, omega, *, periods=1):
        if model.actuation_delay > 0:
            raise NotImplementedError(
                "exact piecewise-linear propagation needs actuation_delay == 0 "
                f"(got actuation_delay={model.actuation_delay!r} s): a delay makes "
                "the loop a delay-differential equation; use a simulation instead")
        omega = float(omega)
        if not (math.isfinite(omega) and omega > 0):
            raise ValueError(f"omega must be finite and > 0 [rad/s], got {omega!r}")
        self.omega = omega
        self.periods = int(periods)
        self.horizon = self.periods * 2 * math.pi / omega
        gains, self.accel_saturation, self.velocity_saturation = \
            _controller_gains(model)
        self.gains = gains
        finite = [abs(x) for sat in (self.accel_saturation, self.velocity_saturation)
                  for x in (sat.lower, sat.upper) if math.isfinite(x)]
        # The constant state carries the limits; scaling it to their size
        # keeps ||M|| (hence the number of grid steps) independent of them.
        self.scale = max(finite, default=1.0)
        norm = max(np.abs(self.mode_matrix(a, v)).sum(axis=1).max()
                   for a, v in self.reachable_modes())
        self.n_steps = max(16, math.ceil(self.horizon * norm / STEP_NORM))
        self.step = self.horizon / self.n_steps
        self._modes = {}
        self._command_rows = {}

    # -- mode construction ---------------------------------------------------
    def reachable_modes(self):
        """The modes ``(accel_mode, velocity_mode)`` allowed by finite limits."""
        def allowed(sat):
            return [mode for mode, limit in ((LOWER, sat.lower), (LINEAR, 0.0),
                                             (UPPER, sat.upper))
                    if math.isfinite(limit)]
        return [(a, v) for a in allowed(self.accel_saturation)
                for v in allowed(self.velocity_saturation)]

    def _limit(self, saturation, mode):
        sat = (self.accel_saturation, self.velocity_saturation)[saturation]
        return sat.lower if mode == LOWER else sat.upper

    def speed_row(self, velocity_mode):
        """Row on y giving the saturated speed v in a velocity mode."""
        row = np.zeros(N_STATES)
        if velocity_mode == LINEAR:
            row[STATE_V] = 1.0
        else:
            row[STATE_L] = self._limit(1, velocity_mode) / self.scale
        return row

    def accel_command_row(self, velocity_mode):
        """Row on y giving a_cmd in a velocity mode (the controller block)."""
        g = self.gains
        row = g["v"] * self.speed_row(velocity_mode)
        row[STATE_S] += g["p_lead"]
        row[STATE_C] += g["v_lead"] * self.omega
        row[STATE_P] += g["p"]
        return row

    def _command_row(self, velocity_mode):
        """`accel_command_row`, cached (`select_mode` runs per propagation)."""
        row = self._command_rows.get(velocity_mode)
        if row is None:
            row = self._command_rows[velocity_mode] = \
                self.accel_command_row(velocity_mode)
        return row

    def accel_row(self, accel_mode, velocity_mode):
        """Row on y giving the saturated acceleration a."""
        if accel_mode == LINEAR:
            return self.accel_command_row(velocity_mode)
        row = np.zeros(N_STATES)
        row[STATE_L] = self._limit(0, accel_mode) / self.scale
        return row

    def mode_matrix(self, accel_mode, velocity_mode):
        """The 11x11 matrix M of ``y' = M y`` in one mode."""
        w = self.omega
        m = np.zeros((N_STATES, N_STATES))
        m[STATE_V] = self.accel_row(accel_mode, velocity_mode)
        m[STATE_P] = self.speed_row(velocity_mode)
        m[STATE_S, STATE_C], m[STATE_C, STATE_S] = w, -w
        for re, im, source in ((STATE_XP_RE, STATE_XP_IM, STATE_P),
                               (STATE_XV_RE, STATE_XV_IM, STATE_V)):
            m[re, im], m[im, re], m[re, source] = w, -w, 1.0
        m[STATE_IP, STATE_P] = 1.0
        m[STATE_IV, STATE_V] = 1.0
        return m

    def exits(self, accel_mode, velocity_mode):
        """Switching functions of a mode (finite limits only)."""
        out = []
        signal_rows = (self.accel_command_row(velocity_mode),
                       np.eye(N_STATES)[STATE_V])
        for saturation, mode in ((0, accel_mode), (1, velocity_mode)):
            signal = signal_rows[saturation]
            for limit_mode, sign in ((UPPER, 1.0), (LOWER, -1.0)):
                limit = self._limit(saturation, limit_mode)
                if not math.isfinite(limit):
                    continue
                row = signal.copy()
                row[STATE_L] -= limit / self.scale
                if mode == LINEAR:       # leave through the limit
                    out.append(_Exit(sign * row, saturation, limit_mode))
                elif mode == limit_mode:  # come back inside
                    out.append(_Exit(-sign * row, saturation, LINEAR))
        return tuple(out)

    def mode(self, accel_mode, velocity_mode):
        """Precomputed flow data of a mode (built on first use)."""
        key = (accel_mode, velocity_mode)
        if key not in self._modes:
            self._modes[key] = _Mode(self, accel_mode, velocity_mode)
        return self._modes[key]

    # -- states ----------------------------------------------------------------
    def augment(self, x0, amplitude):
        """Augmented state at t = 0 for loop state ``x0 = (v_tilde, p)``."""
        y = np.zeros(N_STATES)
        y[STATE_V], y[STATE_P] = x0
        y[STATE_C] = amplitude
        y[STATE_L] = self.scale
        return y

    def select_mode(self, y):
        """Modes at state y; ties at a limit are broken by the signal's slope."""
        v_sat = self.velocity_saturation
        v_tilde = y[STATE_V]
        tol = 1e-12 * (1.0 + abs(v_tilde))
        a_guess = self.accel_saturation(float(self._command_row(LINEAR) @ y))
        if v_tilde > v_sat.upper + tol or (
                abs(v_tilde - v_sat.upper) <= tol and a_guess > 0):
            velocity_mode = UPPER
        elif v_tilde < v_sat.lower - tol or (
                abs(v_tilde - v_sat.lower) <= tol and a_guess < 0):
            velocity_mode = LOWER
        else:
            velocity_mode = LINEAR
        a_sat = self.accel_saturation
        command = self._command_row(velocity_mode)
        a_cmd = float(command @ y)
        tol = 1e-12 * (1.0 + abs(a_cmd))
        slope = float(command @ self.mode(LINEAR, velocity_mode).matrix @ y)
        if a_cmd > a_sat.upper + tol or (abs(a_cmd - a_sat.upper) <= tol and slope > 0):
            accel_mode = UPPER
        elif a_cmd < a_sat.lower - tol or (
                abs(a_cmd - a_sat.lower) <= tol and slope < 0):
            accel_mode = LOWER
        else:
            accel_mode = LINEAR
        return accel_mode, velocity_mode

    # -- propagation -------------------------------------------------------------
    def _first_switch(self, mode, y0, y_end, n_full, rest):
        """First exit (interval index, tau, exit, y_k) of a segment, or None."""
        if not mode.exits:
            return None
        m = len(mode.exits)
        grid = np.empty((n_full + 2, 2 * m))
        grid[:-1] = (mode.exit_grid_rows[:(n_full + 1) * 2 * m] @ y0).reshape(
            n_full + 1, 2 * m)
        grid[-1] = mode.exit_rows @ y_end
        values, slopes = grid[:, :m], grid[:, m:]
        values[0] = np.minimum(values[0], 0.0)
        rise = values[1:] > 0
        # Slope turning from + to - inside an interval: a possible peak,
        # tested below only in the few intervals where it happens.
        turn = (slopes[:-1] > 0) & (slopes[1:] < 0)
        for k in (rise | turn).any(axis=1).nonzero()[0]:
            width = self.step if k < n_full else rest
            if width <= 0:
                continue
            peak = turn[k] & (np.minimum(values[k] + slopes[k] * width,
                                         values[k + 1] - slopes[k + 1] * width) > 0)
            flagged = (rise[k] | peak).nonzero()[0]
            if not flagged.size:
                continue
            y_k = mode.powers[k] @ y0
            coefs = mode.exit_taylor @ y_k                     # (K+1, m)
            best = None
            for j in flagged:
                tau = self._exit_time(_trim(coefs[:, j], width), width, k == 0)
                if tau is not None and (best is None or tau < best[0]):
                    best = (tau, j)
            if best is not None:
                return k, best[0], mode.exits[best[1]], y_k
        return None

    @staticmethod
    def _exit_time(coefs, width, at_start):
        """First tau in [0, width] where the exit polynomial becomes > 0."""
        start, slope0 = _poly(coefs, 0.0)
        end, slope1 = _poly(coefs, width)
        if at_start:
            start = min(start, 0.0)
        if end > 0:
            lo, f_lo = 0.0, start
            if slope0 < 0 and slope1 > 0:
                # Dips inward first (just entered through this surface).
                lo = _poly_root(_derivative(coefs), 0.0, width, slope0, slope1)
                f_lo = _poly(coefs, lo)[0]
                if f_lo > 0:
                    lo, f_lo = 0.0, start
            if f_lo > 0:
                return lo
            return _poly_root(coefs, lo, width, f_lo, end)
        if slope0 > 0 > slope1:
            peak = _poly_root(_derivative(coefs), 0.0, width, slope0, slope1)
            f_peak = _poly(coefs, peak)[0]
            if f_peak > 0:
                if start > 0:
                    return 0.0
                return _poly_root(coefs, 0.0, peak, start, f_peak)
        return None

    def propagate(self, x0, amplitude, *, modes=None):
        """Exact flow over the horizon from ``x0 = (v_tilde, p)`` at t = 0.

        Parameters
        ----------
        x0 : array_like, shape (2,)
            ``(v_tilde [m/s], p [m])`` at t = 0.
        amplitude : float
            Leader amplitude R [m].
        modes : (int, int), optional
            Initial modes; by default `select_mode`.

        Returns
        -------
        Propagation
        """
        y = self.augment(x0, amplitude)
        current = self.select_mode(y) if modes is None else tuple(modes)
        t = 0.0
        transition = np.eye(N_STATES)
        starts, mode_list, states = [], [], []
        while True:
            if len(starts) >= MAX_SEGMENTS:
                raise RuntimeError(
                    f"more than {MAX_SEGMENTS} mode switches in one propagation "
                    "(chattering at a switching surface)")
            starts.append(t)
            mode_list.append(current)
            states.append(y)
            mode = self.mode(*current)
            remaining = max(self.horizon - t, 0.0)
            n_full = min(int(remaining // self.step), self.n_steps)
            rest = max(remaining - n_full * self.step, 0.0)
            to_end = _taylor_eval(mode.taylor, rest) @ mode.powers[n_full]
            y_end = to_end @ y
            found = self._first_switch(mode, y, y_end, n_full, rest)
            if found is None:
                y = y_end
                transition = to_end @ transition
                break
            k, tau, exit_, y_k = found
            partial = _taylor_eval(mode.taylor, tau)
            y = partial @ y_k
            transition = partial @ mode.powers[k] @ transition
            t = t + k * self.step + tau
            new = list(current)
            new[exit_.saturation] = exit_.target
            current = tuple(new)
        return Propagation(y, transition, np.array(starts), tuple(mode_list),
                           np.array(states))

    def sample(self, run, times):
        """Augmented states of a `Propagation` at times in ``[0, horizon]``.

        Returns
        -------
        ndarray, shape (len(times), 11)
        """
        times = np.asarray(times, dtype=float).ravel()
        index = np.clip(np.searchsorted(run.segment_starts, times, side="right") - 1,
                        0, len(run.segment_starts) - 1)
        out = np.empty((times.size, N_STATES))
        for seg in np.unique(index):
            mask = index == seg
            mode = self.mode(*run.segment_modes[seg])
            tau = np.maximum(times[mask] - run.segment_starts[seg], 0.0)
            k = np.minimum((tau // self.step).astype(int), self.n_steps)
            grid = mode.powers[k] @ run.segment_states[seg]          # (t, n)
            rest = (tau - k * self.step)[:, None] ** _EXPONENTS      # (t, K+1)
            # The flows expm(M rest) as in `_taylor_eval`, one per instant.
            flows = (rest @ mode.taylor.reshape(TAYLOR_DEGREE + 1, -1)).reshape(
                -1, N_STATES, N_STATES)
            out[mask] = (flows @ grid[:, :, None])[:, :, 0]
        return out
