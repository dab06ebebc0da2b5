"""Exact propagation of a saturated loop, one affine mode at a time.

Any `avsat.SaturatedLoop` without delays is piecewise affine: a *mode* says,
per saturation, whether it sits at its lower limit, passes its input, or
sits at its upper limit (``'lower'``, ``'linear'``, ``'upper'``, indices 0, 1,
2 of `MODE_NAMES`), and in each mode the loop's compiled view gives an affine
flow ``x' = A x + Bw w + b`` (`avsat.loopview.LoopView.mode_system`). A
saturation with two finite limits has three modes, one with a one-sided
limit two, one without limits (an identity) one; the modes of a loop with m
saturations are built lazily, only when the flow reaches them.

The exogenous leader ``w = (p_lead, v_lead, a_lead) = (s, omega c,
-omega^2 s)`` comes from the harmonic oscillator ``s = R sin(omega t)``,
``c = R cos(omega t)``, and the affine terms (the limits) from a constant
state. With them each mode is autonomous and homogeneous, ``z' = M z`` on
``z = (x, s, c, l)`` (n + 3 entries: the loop's states in
``view.state_labels`` order, the oscillator, the constant ``l``, scaled to
the largest finite limit so that ``||M||`` does not depend on the limits),
whose flow is ``expm(M t)``.

Propagation is exact up to rounding: on a uniform grid of step ``h`` (per
mode) the state is ``E^k z0`` with ``E = expm(M h)``, precomputed (powers
stacked, so a whole segment costs one matrix product); between grid points
``expm(M tau)`` is a degree-20 Taylor polynomial, whose truncation error is
below ``(1/2)^21 / 21! ~ 1e-25`` because ``h`` is chosen with ``||M h||_inf <=
1/2``. The same polynomials give the switching functions between grid
points, so switch instants are located by safeguarded Newton iterations on a
polynomial, to rounding.

A switching function of saturation i is ``y_i - upper_i`` or ``lower_i - y_i``
for its input ``y_i = Cy x + Dyw w + dy`` (the mode's rows; the input of a
saturation may depend on the outputs of saturations before it in evaluation
order, which the mode fixes), oriented so that it is negative inside the
current mode. A crossing is detected on the grid when the function becomes
positive, and also when it has a local maximum inside a grid interval that
the tangent lines at both ends allow to be positive (a grazing-type
excursion that starts and ends inside one interval); that case is confirmed
on the polynomial.

Saltation is the identity. The vector field is continuous across every
switching surface: each saturation is a continuous function of its input,
the saturation inputs are continuous functions of the state and the leader
(the static graph is acyclic, so the outputs are compositions of continuous
maps), and the LTI part is linear in them. On the surface ``y_i = upper_i``
the saturation's output is ``upper_i`` whether it counts as linear or
clipped, so both modes give the same ``x'`` there (only the Jacobian jumps).
The saltation matrix ``I + (f+ - f-) n^T / (n^T f-)`` of a transversal
crossing is therefore I, the monodromy matrix is the product of the
mode-wise state-transition matrices, and a function touching zero
tangentially is either a switch of vanishing length or none, with the same
state either way.

Delays are not supported: a delay makes the loop a delay-differential
equation, whose state is a function on the delay interval.

The harmonic and mean integrals that an orbit record needs (first harmonic
and mean of p, of every saturation's input and of every state) do not feed
back; `PiecewiseLinearLoop.integrals` adds them to a finished
`Propagation` with the same exact scheme, on the extended (block-triangular)
mode matrices, so the shooting iterations do not carry them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Sequence

    import numpy.typing as npt

    from .loop import SaturatedLoop

    #: A mode: per saturation of `PiecewiseLinearLoop.saturation_names`, an
    #: index into `MODE_NAMES`.
    ModeKey = tuple[int, ...]

__all__ = ["MODE_NAMES", "Integrals", "PiecewiseLinearLoop", "Propagation"]

#: Names of the three modes of one saturation, by index.
MODE_NAMES = ("lower", "linear", "upper")
LOWER, LINEAR, UPPER = 0, 1, 2

#: Indices of ``v_tilde`` and ``p`` in the state of the seed's model
#: (`avsat.CarFollowingModel`, ``view.state_labels`` order).
STATE_V, STATE_P = 0, 1

TAYLOR_DEGREE = 20
#: Bound on ||M h||_inf that sets the grid step.
STEP_NORM = 0.5
#: Fewest grid steps per horizon.
MIN_STEPS = 16
#: Above this many segments in one propagation, something is chattering.
MAX_SEGMENTS = 2000
# Grid intervals in the first block of the switch search (then doubling).
_FIRST_BLOCK = 16
#: Roles that come first in `PiecewiseLinearLoop.saturation_names` (the
#: order of the seed's records: acceleration, then speed).
ROLE_ORDER = ("accel", "velocity", "jerk")


def block_roles(loop: SaturatedLoop) -> dict[str, str]:
    """``{role: block name}`` of every saturation block whose role is known.

    The rule of `avsat.loopview.LoopView.roles`, applied to all saturation
    blocks, bounded or not (an unbounded block has no place in the view,
    but the seed's records still name it).
    """
    from .loopview import _roles

    blocks = loop.saturation_blocks
    proxy = SimpleNamespace(
        loop=loop, saturation_names=tuple(b.name for b in blocks),
        saturation_inputs=tuple(b.input for b in blocks),
        saturation_outputs=tuple(b.output for b in blocks))
    return {role: blocks[i].name for role, i in _roles(proxy).items()}


@dataclass(frozen=True)
class _Exit:
    """One switching function of a mode: row on z, and where it leads."""

    row: np.ndarray         # h(z) = row @ z, negative inside the mode
    saturation: int         # position in PiecewiseLinearLoop.saturation_names
    target: int             # mode index of that saturation after the crossing


class _Flow:
    """``expm(M t)`` of one matrix on a uniform grid over the horizon."""

    def __init__(self, matrix, horizon):
        self.matrix = matrix
        norm = float(np.abs(matrix).sum(axis=1).max())
        self.n_steps = max(MIN_STEPS, math.ceil(horizon * norm / STEP_NORM))
        self.step = horizon / self.n_steps
        self.taylor = _taylor_terms(matrix)                   # (K+1, N, N)
        step = _taylor_eval(self.taylor, self.step)
        size = matrix.shape[0]
        powers = np.empty((self.n_steps + 1, size, size))
        powers[0] = np.eye(size)
        for k in range(self.n_steps):
            powers[k + 1] = step @ powers[k]
        self.powers = powers                                  # E^k

    def transition(self, tau):
        """expm(M tau) for 0 <= tau <= horizon (+ one step)."""
        k = min(int(tau // self.step), self.n_steps)
        return _taylor_eval(self.taylor, tau - k * self.step) @ self.powers[k]


class _Mode(_Flow):
    """Flow data and switching functions of one mode."""

    def __init__(self, loop, key):
        self.key = key
        self.system = loop.mode_system(key)
        super().__init__(loop.mode_matrix(key), loop.horizon)
        self.exits = loop.exits(key)
        if self.exits:
            rows = np.array([e.row for e in self.exits])      # (m, N)
            # Values and slopes of the exit functions, stacked: (2m, N).
            self.exit_rows = np.concatenate([rows, rows @ self.matrix])
            self.exit_grid = np.einsum("mi,kij->kmj", self.exit_rows, self.powers)
            # Flat rows: one matrix-vector product per segment (gemv).
            self.exit_grid_rows = self.exit_grid.reshape(-1, self.matrix.shape[0])
            self.exit_taylor = np.einsum("mi,kij->kmj", rows, self.taylor)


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
    final_state : ndarray, shape (n + 3,)
        Augmented state ``(x, s, c, l)`` at the end of the horizon; its first
        n entries are the loop's states (``view.state_labels`` order).
    transition : ndarray, shape (n + 3, n + 3)
        State-transition matrix of the augmented state over the horizon (the
        product of the mode-wise ``expm(M_i tau_i)``; saltation is the
        identity). Its leading n x n block is ``dx(T) / dx(0)``.
    segment_starts : ndarray
        Start time [s] of each segment; the first is 0.
    segment_modes : tuple of tuple of int
        Mode of each segment: per saturation, in the order of
        `PiecewiseLinearLoop.saturation_names`, an index into `MODE_NAMES`
        (for the seed's model ``(accel_mode, velocity_mode)``).
    segment_states : ndarray, shape (n_segments, n + 3)
        Augmented state at the start of each segment.
    """

    final_state: npt.NDArray[np.float64]
    transition: npt.NDArray[np.float64]
    segment_starts: npt.NDArray[np.float64]
    segment_modes: tuple[ModeKey, ...]
    segment_states: npt.NDArray[np.float64]


@dataclass(frozen=True)
class Integrals:
    """First harmonics and means over the horizon of a `Propagation`.

    Phasors follow ``x(t) = Im(X e^{j omega t})`` (first harmonic over the
    horizon's ``periods`` forcing periods, i.e. at the forcing frequency).

    Attributes
    ----------
    position, position_mean : complex, float
        Of the follower's position p [m].
    input_phasors, input_means : tuple
        Of every saturation's input, in the order of
        `PiecewiseLinearLoop.saturation_names`. The phasor of an input ``y =
        c x + d_w w + d_u u`` whose dependence on the saturation outputs u
        passes through the states' derivatives (``d_u = L B_u`` for the
        view's ``x' = A x + B_w w + B_u u``) comes from the states' phasors
        X and the identity ``harmonic(x') = j omega X`` of a periodic run:
        ``(c - L A) X + (d_w - L B_w) W + j omega L X``; that is the seed's
        closed form ``a_cmd = k1 (p_lead - p) + k2 v_lead + k3 v`` with ``v =
        p'``. Other inputs (e.g. a jerk limit's, which sees the saturated
        acceleration) are integrated directly, as in `direct_input_phasors`.
        On an orbit the two agree to its periodicity residual (tested).
    direct_input_phasors : tuple
        The inputs' phasors, all integrated directly.
    state_phasors, state_means : tuple
        Of every state, in ``view.state_labels`` order.
    """

    position: complex
    position_mean: float
    input_phasors: tuple[complex, ...]
    input_means: tuple[float, ...]
    state_phasors: tuple[complex, ...]
    state_means: tuple[float, ...]
    direct_input_phasors: tuple[complex, ...] = ()


class PiecewiseLinearLoop:
    """A saturated loop under ``p_lead = R sin(wt)``, propagated exactly.

    Parameters
    ----------
    model : SaturatedLoop
        Any loop without delays (e.g. a `CarFollowingModel` without
        actuation delay); read through its compiled view ``model.view``.
    omega : float
        Leader frequency [rad/s], > 0.
    periods : int, optional
        Horizon of `propagate` in forcing periods ``2 pi / omega``.

    Attributes
    ----------
    saturation_names : tuple of str
        Every saturation block of the loop, in the order of the mode tuples:
        the blocks with a role (`avsat.loopview.LoopView.roles`) first, in
        the order acceleration, speed, jerk, then the others in block
        order. For the seed's model ``('accel_saturation',
        'velocity_saturation')``, bounded or not, as in its legacy records.
    n_states : int
        States of the loop (``view.state_labels``); the augmented state has
        ``n_states + 3`` entries.

    Raises
    ------
    NotImplementedError
        For a loop with a positive delay.
    ValueError
        For a bad omega.

    Examples
    --------
    >>> from avsat.scenarios import default_model
    >>> loop = PiecewiseLinearLoop(default_model(), 1.0)
    >>> run = loop.propagate([0.0, 0.0], 1.0)
    >>> run.segment_modes
    ((1, 1),)

    A 3-state loop (actuator lag), driven into its acceleration limits:

    >>> from avsat import CarFollowingModel
    >>> model = CarFollowingModel(1, 2, 1, accel_limits=(-1, 1), actuator_lag=0.3)
    >>> loop = PiecewiseLinearLoop(model, 1.0)
    >>> loop.saturation_names
    ('accel_saturation', 'velocity_saturation', 'jerk_saturation')
    >>> run = loop.propagate([0.0, 0.0, 0.0], 5.0)
    >>> sorted({MODE_NAMES[mode[0]] for mode in run.segment_modes})
    ['linear', 'lower', 'upper']
    """

    def __init__(self, model: SaturatedLoop, omega: float, *, periods: int = 1) -> None:
        view = model.view
        if view.q:
            delays = dict(zip(view.delay_names, view.delays.tolist(), strict=True))
            raise NotImplementedError(
                "exact piecewise-linear propagation needs a loop without delays "
                f"(actuation_delay == 0; got the delays {delays!r} [s]): a delay "
                "makes the loop a delay-differential equation; use a simulation "
                "instead")
        omega = float(omega)
        if not (math.isfinite(omega) and omega > 0):
            raise ValueError(f"omega must be finite and > 0 [rad/s], got {omega!r}")
        self.model, self.view = model, view
        self.omega = omega
        self.periods = int(periods)
        self.horizon = self.periods * 2 * math.pi / omega
        n = self.n_states = view.n_states
        self.state_labels = view.state_labels
        self.index_s, self.index_c, self.index_const = n, n + 1, n + 2
        self.size = n + 3
        blocks = {block.name: block for block in model.saturation_blocks}
        roles = block_roles(model)
        first = [roles[role] for role in ROLE_ORDER if role in roles]
        order = first + [name for name in blocks if name not in first]
        self.saturation_names = tuple(order)
        self.saturations = tuple(blocks[name].saturation for name in order)
        self.roles = {role: order.index(name) for role, name in roles.items()}
        position = {name: i for i, name in enumerate(view.saturation_names)}
        self._view_index = tuple(position.get(name) for name in order)
        # Record position of each bounded saturation, in view order.
        self._record_index = tuple(order.index(name) for name in view.saturation_names)
        finite = [abs(x) for sat in self.saturations for x in (sat.lower, sat.upper)
                  if math.isfinite(x)]
        # The constant state carries the limits; scaling it to their size
        # keeps ||M|| (hence the number of grid steps) independent of them.
        self.scale = max(finite, default=1.0)
        self._modes, self._systems, self._extended = {}, {}, {}
        self._signal_rows: dict[
            tuple[ModeKey, tuple[str, ...]], npt.NDArray[np.float64]] = {}

    # -- modes -------------------------------------------------------------
    def _view_mode(self, key):
        """The mode as `LoopView.mode_system` takes it (-1/0/+1, view order)."""
        return tuple(key[i] - 1 for i in self._record_index)

    def reachable_modes(self) -> list[ModeKey]:
        """Every mode allowed by the finite limits (all, not only those reached)."""
        import itertools

        def allowed(sat):
            return [mode for mode, limit in ((LOWER, sat.lower), (LINEAR, 0.0),
                                             (UPPER, sat.upper))
                    if math.isfinite(limit)]
        return list(itertools.product(*(allowed(sat) for sat in self.saturations)))

    def mode_system(self, key: ModeKey) -> dict[str, Any]:
        """`LoopView.mode_system` of a mode (cached)."""
        system = self._systems.get(key)
        if system is None:
            system = self._systems[key] = self.view.mode_system(self._view_mode(key))
        return system

    def _leader_columns(self, D, const):
        """Columns on ``(s, c, l)`` of rows ``D w + const`` (D on the leader)."""
        w = self.omega
        return np.column_stack([D[:, 0] - w * w * D[:, 2], w * D[:, 1],
                                np.asarray(const, dtype=float) / self.scale])

    def signal_rows(
        self, key: ModeKey, names: Sequence[str]
    ) -> npt.NDArray[np.float64]:
        """Rows on z of named signals in a mode, shape (len(names), n + 3)."""
        names = tuple(names)
        cached = self._signal_rows.get((key, names))
        if cached is None:
            C, D, const = self.view.mode_rows(self.mode_system(key), names)
            cached = np.hstack([C, self._leader_columns(D, const)])
            self._signal_rows[(key, names)] = cached
        return cached

    def _input_rows(self, key):
        """Rows on z of the bounded saturations' inputs (view order)."""
        system = self.mode_system(key)
        return np.hstack([system["Cy"],
                          self._leader_columns(system["Dyw"], system["dy"])])

    def mode_matrix(self, key: ModeKey) -> npt.NDArray[np.float64]:
        """The (n + 3) x (n + 3) matrix M of ``z' = M z`` in one mode."""
        system = self.mode_system(key)
        n, w = self.n_states, self.omega
        m = np.zeros((self.size, self.size))
        m[:n, :n] = system["A"]
        m[:n, n:] = self._leader_columns(system["Bw"], system["b"])
        m[self.index_s, self.index_c], m[self.index_c, self.index_s] = w, -w
        return m

    def exits(self, key: ModeKey) -> tuple[_Exit, ...]:
        """Switching functions of a mode (finite limits only)."""
        out = []
        inputs = self._input_rows(key) if self.view.m else None
        for position, view_index in enumerate(self._view_index):
            if view_index is None:
                continue
            sat, mode = self.saturations[position], key[position]
            for limit_mode, sign in ((UPPER, 1.0), (LOWER, -1.0)):
                limit = sat.upper if limit_mode == UPPER else sat.lower
                if not math.isfinite(limit):
                    continue
                row = inputs[view_index].copy()
                row[self.index_const] -= limit / self.scale
                if mode == LINEAR:       # leave through the limit
                    out.append(_Exit(sign * row, position, limit_mode))
                elif mode == limit_mode:  # come back inside
                    out.append(_Exit(-sign * row, position, LINEAR))
        return tuple(out)

    def mode(self, *key: int | ModeKey) -> _Mode:
        """Precomputed flow data of a mode (built on first use).

        ``mode(key)`` or, for the seed's model, ``mode(accel_mode,
        velocity_mode)``.
        """
        if len(key) == 1 and isinstance(key[0], tuple):
            key = key[0]
        found = self._modes.get(key)
        if found is None:
            found = self._modes[key] = _Mode(self, key)
        return found

    def linear_phasors(self) -> tuple[npt.NDArray[np.complex128], complex]:
        """Phasors of the states and of p on the linear loop, per unit R.

        ``(X, P)``: ``x(t) = Im(X R e^{j omega t})`` and ``p(t) = Im(P R
        e^{j omega t})`` with every saturation a unit gain (``P = T(j
        omega)``). Cached.
        """
        cached = self.__dict__.get("_linear")
        if cached is None:
            view = self.view
            G = view.frequency_matrices([self.omega])
            lead = view.leader_vector(G.s)[0]                         # (3,)
            if view.m:
                through = np.linalg.solve(np.eye(view.m) - G.yu[0], G.yw[0] @ lead)
            else:
                through = np.zeros(0)
            X = G.xw[0] @ lead + G.xu[0] @ through
            P = complex((G.zw[0] @ lead + G.zu[0] @ through)[0])
            cached = self._linear = (X, P)
        return cached

    # -- legacy rows of the seed's model -------------------------------------
    def accel_command_row(self, velocity_mode: int) -> npt.NDArray[np.float64]:
        """Row on z of the acceleration saturation's input (``a_cmd``) with the
        speed saturation in `velocity_mode` (the seed's model)."""
        key = [LINEAR] * len(self.saturation_names)
        key[self.roles["velocity"]] = velocity_mode
        accel = self.roles["accel"]
        name = self.model.saturation_blocks[
            [b.name for b in self.model.saturation_blocks].index(
                self.saturation_names[accel])].input
        return self.signal_rows(tuple(key), (name,))[0]

    # -- states ----------------------------------------------------------------
    def augment(self, x0: npt.ArrayLike, amplitude: float) -> npt.NDArray[np.float64]:
        """Augmented state at t = 0 for loop state `x0` (``view.state_labels``)."""
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (self.n_states,):
            raise ValueError(f"the state must have {self.n_states} entries "
                             f"{self.state_labels}, got shape {x0.shape}")
        z = np.zeros(self.size)
        z[:self.n_states] = x0
        z[self.index_c] = amplitude
        z[self.index_const] = self.scale
        return z

    def select_mode(self, z: npt.NDArray[np.float64]) -> ModeKey:
        """Mode at state z; a saturation input at a limit counts as clipped if
        it is moving outwards.

        The inputs are evaluated in evaluation order with the true clipped
        outputs; the vector field is continuous, so ``x'`` does not depend on
        how ties are resolved, and the rate of input i follows from ``x'``,
        the leader's rate and the rates of the outputs before it (zero for a
        clipped one).
        """
        key = [LINEAR] * len(self.saturation_names)
        if not self.view.m:
            return tuple(key)
        inputs, field, rates, links, B_u, C_y, limits = self._selection_tables()
        y = (inputs @ z).tolist()
        u: list[float] = []
        for i, (lower, upper) in enumerate(limits):
            value = y[i] + sum(gain * u[j] for j, gain in links[i])
            y[i] = value
            u.append(min(max(value, lower), upper))
        dx = field @ z + B_u @ np.array(u)
        slopes = (C_y @ dx + rates @ z).tolist()
        du = [0.0] * len(limits)
        for i, (lower, upper) in enumerate(limits):
            value = y[i]
            slope = slopes[i] + sum(gain * du[j] for j, gain in links[i])
            tol = 1e-12 * (1.0 + abs(value))
            if value > upper + tol or (abs(value - upper) <= tol and slope > 0):
                mode = UPPER
            elif value < lower - tol or (abs(value - lower) <= tol and slope < 0):
                mode = LOWER
            else:
                mode = LINEAR
                du[i] = slope
            key[self._record_index[i]] = mode
        return tuple(key)

    def _selection_tables(self):
        """Rows on z for `select_mode`, cached: the inputs' leader and state
        parts, ``x'`` without the saturation outputs, the leader's rate in
        the inputs, the links between saturations, ``B_u``, ``C_y``, limits."""
        cached = self.__dict__.get("_selection")
        if cached is not None:
            return cached
        view, n, w = self.view, self.n_states, self.omega
        zero = np.zeros(view.m)
        inputs = np.hstack([view.C_y, self._leader_columns(view.D_y[:, :3], zero)])
        field = np.hstack([view.A, self._leader_columns(view.B[:, :3],
                                                        np.zeros(n))])
        # (p_lead, v_lead, a_lead)' = (w c, -w^2 s, -w^3 c) on z
        D = view.D_y[:, :3]
        rates = np.zeros((view.m, self.size))
        rates[:, self.index_c] = w * D[:, 0] - w ** 3 * D[:, 2]
        rates[:, self.index_s] = -w * w * D[:, 1]
        D_yu = view.D_y[:, view.saturation_slice]
        links = [[(j, float(D_yu[i, j])) for j in range(i) if D_yu[i, j]]
                 for i in range(view.m)]
        limits = [(sat.lower, sat.upper) for sat in view.saturation_objects]
        cached = self._selection = (inputs, field, rates, links,
                                    view.B[:, view.saturation_slice], view.C_y,
                                    limits)
        return cached

    # -- propagation -------------------------------------------------------------
    @staticmethod
    def _first_switch(mode, y0, y_end, n_full, rest):
        """First exit (interval index, tau, exit, y_k) of a segment, or None.

        The grid is scanned in growing blocks of intervals, so a segment
        that ends early costs little more than its own length; each
        interval's test depends only on its two ends, so the result is that
        of one scan over the whole horizon.
        """
        if not mode.exits:
            return None
        m = len(mode.exits)
        rows = 2 * m
        start, block = 0, _FIRST_BLOCK
        while start <= n_full:
            stop = min(start + block, n_full + 1)      # intervals start .. stop-1
            last = min(stop, n_full)                   # grid points start .. last
            grid = np.empty((stop - start + 1, rows))
            grid[:last - start + 1] = (
                mode.exit_grid_rows[start * rows:(last + 1) * rows] @ y0).reshape(
                last - start + 1, rows)
            if stop > n_full:
                grid[-1] = mode.exit_rows @ y_end
            found = PiecewiseLinearLoop._scan(mode, grid, m, start, n_full, rest, y0)
            if found is not None:
                return found
            start, block = stop, 2 * block
        return None

    @staticmethod
    def _scan(mode, grid, m, start, n_full, rest, y0):
        """First confirmed exit in the intervals of one block of the grid."""
        values, slopes = grid[:, :m], grid[:, m:]
        if start == 0:
            values[0] = np.minimum(values[0], 0.0)
        rise = values[1:] > 0
        # Slope turning from + to - inside an interval: a possible peak,
        # which the tangent lines at both ends allow to be positive.
        turn = (slopes[:-1] > 0) & (slopes[1:] < 0)
        count = rise.shape[0]
        ends_horizon = start + count > n_full
        if turn.any():
            width = np.full((count, 1), mode.step)
            if ends_horizon:
                width[-1] = rest
            turn &= np.minimum(values[:-1] + slopes[:-1] * width,
                               values[1:] - slopes[1:] * width) > 0
            rise |= turn
        if ends_horizon and rest <= 0:
            rise[-1] = False
        for i in rise.any(axis=1).nonzero()[0]:
            k = start + int(i)
            width = mode.step if k < n_full else rest
            flagged = rise[i].nonzero()[0]
            y_k = mode.powers[k] @ y0
            coefs = mode.exit_taylor @ y_k                     # (K+1, m)
            best = None
            for j in flagged:
                tau = PiecewiseLinearLoop._exit_time(_trim(coefs[:, j], width),
                                                     width, k == 0)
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

    def propagate(
        self, x0: npt.ArrayLike, amplitude: float, *, modes: Sequence[int] | None = None
    ) -> Propagation:
        """Exact flow over the horizon from state `x0` at t = 0.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            The loop's states at t = 0, in ``view.state_labels`` order (for
            the seed's model ``(v_tilde [m/s], p [m])``).
        amplitude : float
            Leader amplitude R [m].
        modes : tuple of int, optional
            Initial mode (`saturation_names` order, indices into
            `MODE_NAMES`); by default `select_mode`.

        Returns
        -------
        Propagation
        """
        y = self.augment(x0, amplitude)
        current = self.select_mode(y) if modes is None else tuple(modes)
        t = 0.0
        transition = np.eye(self.size)
        starts, mode_list, states = [], [], []
        while True:
            if len(starts) >= MAX_SEGMENTS:
                raise RuntimeError(
                    f"more than {MAX_SEGMENTS} mode switches in one propagation "
                    "(chattering at a switching surface)")
            starts.append(t)
            mode_list.append(current)
            states.append(y)
            mode = self._modes.get(current) or self.mode(current)
            remaining = max(self.horizon - t, 0.0)
            n_full = min(int(remaining // mode.step), mode.n_steps)
            rest = max(remaining - n_full * mode.step, 0.0)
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
            t = t + k * mode.step + tau
            new = list(current)
            new[exit_.saturation] = exit_.target
            current = tuple(new)
        return Propagation(y, transition, np.array(starts), tuple(mode_list),
                           np.array(states))

    def sample(
        self, run: Propagation, times: npt.ArrayLike
    ) -> npt.NDArray[np.float64]:
        """Augmented states of a `Propagation` at times in ``[0, horizon]``.

        Returns
        -------
        ndarray, shape (len(times), n + 3)
        """
        times = np.asarray(times, dtype=float).ravel()
        index = np.clip(np.searchsorted(run.segment_starts, times, side="right") - 1,
                        0, len(run.segment_starts) - 1)
        out = np.empty((times.size, self.size))
        for seg in np.unique(index):
            mask = index == seg
            mode = self.mode(run.segment_modes[seg])
            tau = np.maximum(times[mask] - run.segment_starts[seg], 0.0)
            k = np.minimum((tau // mode.step).astype(int), mode.n_steps)
            grid = mode.powers[k] @ run.segment_states[seg]          # (t, N)
            rest = (tau - k * mode.step)[:, None] ** _EXPONENTS       # (t, K+1)
            # The flows expm(M rest) as in `_taylor_eval`, one per instant.
            flows = (rest @ mode.taylor.reshape(TAYLOR_DEGREE + 1, -1)).reshape(
                -1, self.size, self.size)
            out[mask] = (flows @ grid[:, :, None])[:, :, 0]
        return out

    def sample_signals(
        self, run: Propagation, times: npt.ArrayLike, names: Sequence[str]
    ) -> npt.NDArray[np.float64]:
        """Named signals of a `Propagation` at times in ``[0, horizon]``.

        Returns
        -------
        ndarray, shape (len(names), len(times))
            Each signal from its rows in the segment's mode.
        """
        times = np.asarray(times, dtype=float).ravel()
        states = self.sample(run, times)
        index = np.clip(np.searchsorted(run.segment_starts, times, side="right") - 1,
                        0, len(run.segment_starts) - 1)
        out = np.empty((len(names), times.size))
        for seg in np.unique(index):
            mask = index == seg
            rows = self.signal_rows(run.segment_modes[seg], names)
            out[:, mask] = rows @ states[mask].T
        return out

    # -- harmonic and mean integrals ----------------------------------------
    def _input_signals(self):
        blocks = {b.name: b for b in self.model.saturation_blocks}
        return tuple(blocks[name].input for name in self.saturation_names)

    def _extended_flow(self, key):
        """The mode's flow with the running integrals appended.

        Integrand rows r (on z; for named signals they depend on the mode):
        p, every saturation input, every state. Per integrand a harmonic
        pair ``xi' = -j omega xi + r z`` (exact over whole periods, where
        ``e^{-j omega T} = 1``) and a mean ``eta' = r z``.
        """
        flow = self._extended.get(key)
        if flow is not None:
            return flow
        rows = np.vstack([self.signal_rows(key, ("p", *self._input_signals())),
                          np.eye(self.n_states, self.size)])
        count, size, w = rows.shape[0], self.size, self.omega
        big = np.zeros((size + 3 * count, size + 3 * count))
        big[:size, :size] = self.mode_matrix(key)
        for i in range(count):
            re, im, mean = size + 2 * i, size + 2 * i + 1, size + 2 * count + i
            big[re, im], big[im, re] = w, -w
            big[re, :size] = rows[i]
            big[mean, :size] = rows[i]
        flow = self._extended[key] = _Flow(big, self.horizon)
        return flow

    def integrals(self, run: Propagation) -> Integrals:
        """First harmonics and means of a `Propagation` (see `Integrals`).

        Exact as the propagation: per segment the extended mode's flow from
        the segment's start state, over the segment's length. Meaningful
        for a periodic run (the harmonics are over the whole horizon).
        """
        size = self.size
        count = 1 + len(self.saturation_names) + self.n_states
        acc = np.zeros(3 * count)
        ends = [*run.segment_starts[1:], self.horizon]
        for start, end, key, state in zip(run.segment_starts, ends, run.segment_modes,
                                          run.segment_states, strict=True):
            flow = self._extended_flow(key)
            acc = flow.transition(max(end - start, 0.0))[size:] @ np.concatenate(
                [state, acc])
        T = self.horizon
        phasors = [2 / T * complex(acc[2 * i + 1], acc[2 * i]) for i in range(count)]
        means = (acc[2 * count:] / T).tolist()
        k = 1 + len(self.saturation_names)
        states = np.array(phasors[k:])
        amplitude = float(run.segment_states[0][self.index_c])
        leader = amplitude * self.view.leader_vector([1j * self.omega])[0]
        inputs = []
        for direct, rows in zip(phasors[1:k], self._periodic_input_rows(),
                                strict=True):
            if rows is None:
                inputs.append(direct)
            else:
                c, d, L = rows
                inputs.append(complex(c @ states + d @ leader
                                      + 1j * self.omega * (L @ states)))
        return Integrals(position=phasors[0], position_mean=means[0],
                         input_phasors=tuple(inputs),
                         input_means=tuple(means[1:k]),
                         state_phasors=tuple(phasors[k:]),
                         state_means=tuple(means[k:]),
                         direct_input_phasors=tuple(phasors[1:k]))

    def _periodic_input_rows(self):
        """Per saturation input, ``(c - L A, d_w - L B_w, L)`` or None (see
        `Integrals.input_phasors`); cached."""
        cached = self.__dict__.get("_periodic_rows")
        if cached is not None:
            return cached
        view = self.view
        B_u = view.B[:, view.saturation_slice]
        out = []
        for name in self._input_signals():
            c, d = view.signal_rows[name]
            d_u = d[view.saturation_slice]
            if view.m and np.any(d_u):
                L = np.linalg.lstsq(B_u.T, d_u, rcond=None)[0]
                if np.max(np.abs(L @ B_u - d_u)) > 1e-12 * np.max(np.abs(d_u)):
                    out.append(None)
                    continue
            else:
                L = np.zeros(self.n_states)
            out.append((c - L @ view.A, d[:3] - L @ view.B[:, :3], L))
        self._periodic_rows = tuple(out)
        return self._periodic_rows
