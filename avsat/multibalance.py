"""Harmonic balance with m saturations: every fixed point of the gains.

On any loop (`avsat.loopview.LoopView`) the first harmonics of the m bounded
saturations' inputs are ``Y(n) = (I - G_yu diag n)^{-1} G_yw W`` for gains
``n``, so the harmonic balance is the fixed-point problem

    n = Phi(n) = N(|Y(n)|)            (each N_i by the describing rule)

in m real unknowns. Each ``N_i`` lies in ``[N_inf,i, 1]`` and exceeds
``N_inf,i`` at every finite amplitude, so on the box ``prod [N_inf,i, 1 +
delta]``, extended upwards so that a root in the linear regime (``n_i = 1``)
is interior, ``F(n) = n - Phi(n)`` points outwards: ``F_i < 0`` on the lower
face ``n_i = N_inf,i`` and ``F_i > 0`` on the upper face. So F has no zero
on the boundary and is homotopic there to ``n - n_c`` (n_c interior): its
Brouwer degree on the box is 1, and the fixed-point indices
``sign det(I - DPhi)`` of all roots sum to 1.

How every root is found
-----------------------
1. A Kuhn (Freudenthal) triangulation of a rectilinear grid of the box:
   per gain K uniform cells and K/2 geometric ones towards N_inf (large
   amplitudes crowd their gains there); F at every vertex (vectorised over
   the vertices and the grid points).
2. In each simplex whose vertex values of every component of F change sign
   (or touch zero), the zero of the piecewise-linear interpolant
   (barycentric coordinates, one small linear solve).
3. Newton's method on the true equations from there, with the analytic
   Jacobian ``I - DPhi``, ``DPhi = diag(N'(B)) dB/dn``, ``dY/dn_j =
   (I - G_yu diag n)^{-1} G_yu[:, j] Y_j``, ``dB_i = Re(conj(Y_i) dY_i) /
   B_i``; roots closer than 1e-8 in n are one root.
   Newton also starts at the grid's local minima of ``max |F_i|``: a
   pair of roots closer than a cell leaves a valley without a sign change,
   and finding one of its roots makes the index sum wrong.
4. **Completeness check**: the indices of the roots found must sum to 1.
   If they do not, K is doubled (up to `max_divisions`); a point that still
   fails is flagged ``incomplete`` and keeps the roots found (never
   silently dropped). A missed *pair* of roots of opposite index (two roots
   closer than a cell, as near a fold) leaves the sum unchanged: the check
   catches every odd miss, like the sign-change count of the chain path.
5. The loop's unforced first-harmonic condition ``det(I - G_yu diag n) =
   0`` for some n in the box (0 in the convex hull of the determinant's
   values on a simplex of the grid) makes Y infinite there. Phi extends
   continuously to such n with the value N_inf when the singular direction
   excites every saturation, and the degree argument stands: the roots are
   found as elsewhere (they lie away from the singular set, where Phi is
   near N_inf). A point whose index check fails with such a singular set in
   its box is flagged ``unbounded`` (no candidate; no bound is proven),
   as the chain path does when no amplitude bound exists.

With the bias-aware rule on a loop whose integrators do not force every
saturation output's mean to zero (`avsat.dcbalance`), ``Phi_i =
N1_i(b_i(B), B_i)`` depends on all the amplitudes through the biases of the
coupled DC balance, and ``DPhi = (dPhi/dB) dB/dn`` with the full matrix
``dPhi/dB`` of `avsat.dcbalance.CoupledBiases.solve`. The gains lie in
``(0, 1]`` wherever that balance is solvable, so the box's lower face is
``n = 0``; where it is not, Phi is NaN (no candidate), and a root lost
there fails the index check (``incomplete``).

The cost per grid point is ``(K + 1)^m`` solves of an m x m complex system
plus the Newton steps of the roots (measured in the README's benchmark
section).
"""

import itertools
from dataclasses import dataclass

import numpy as np

from .dcbalance import coupled_biases, forced_zero_means
from .didf import PLAIN

__all__ = ["FixedPoints", "fixed_points"]

#: Extension of the box above 1 (gain units).
BOX_MARGIN = 0.05
# Newton: steps, tolerance on |F| (gain units), the barycentric slack that
# still counts as inside a simplex, and the distance under which two roots
# are one.
_NEWTON_STEPS = 40
_RESIDUAL_TOLERANCE = 1e-12
_INSIDE_SLACK = 1e-9
_DUPLICATE_DISTANCE = 1e-8
# Smallest geometric grid fraction of a gain's span above N_inf.
_SMALLEST_FRACTION = 1e-4
# |det(I - G_yu diag n)| relative to its scale under which it is singular.
_SINGULAR = 1e-14
# Points per batch (memory of the vertex evaluations).
_BATCH_VALUES = 2_000_000


@dataclass(frozen=True)
class FixedPoints:
    """Every fixed point of the gains at each point of a grid.

    Attributes
    ----------
    gains : ndarray, shape (n, width, m)
        The roots n (NaN-padded), sorted by increasing ``|F|``.
    amplitudes : ndarray, shape (n, width, m)
        ``B = |Y(n)|`` at the roots.
    index : ndarray of int, shape (n, width)
        ``sign det(I - DPhi)`` of each root (0 where degenerate).
    residual : ndarray, shape (n, width)
        ``max |n - Phi(n)|``.
    unbounded : ndarray of bool, shape (n,)
    incomplete : ndarray of bool, shape (n,)
        The indices do not sum to 1 at the finest grid.
    divisions : ndarray of int, shape (n,)
        K of the grid that passed (or the last one tried).
    """

    gains: np.ndarray
    amplitudes: np.ndarray
    index: np.ndarray
    residual: np.ndarray
    unbounded: np.ndarray
    incomplete: np.ndarray
    divisions: np.ndarray


def _kuhn_simplices(m, K):
    """Vertex indices (flattened (K+1)^m grid) of the Kuhn simplices, (s, m+1)."""
    corners = np.array(list(itertools.product(range(K), repeat=m)), dtype=int)
    strides = (K + 1) ** np.arange(m - 1, -1, -1)
    out = []
    for perm in itertools.permutations(range(m)):
        path = [np.zeros(m, dtype=int)]
        for axis in perm:
            step = path[-1].copy()
            step[axis] += 1
            path.append(step)
        vertices = corners[:, None, :] + np.array(path)[None, :, :]
        out.append(vertices @ strides)
    return np.concatenate(out, axis=0)


class _Problem:
    """The fixed-point map of a batch of grid points."""

    def __init__(self, view, omega, amplitude, rule):
        self.view, self.rule = view, rule
        self.sats = view.saturation_objects
        unique, inverse = np.unique(omega, return_inverse=True)
        G = view.frequency_matrices(unique)
        W = view.leader_vector(G.s)
        self.G = G.yu[inverse]                                       # (p, m, m)
        self.b = (np.einsum("kij,kj->ki", G.yw, W)[inverse]
                  * amplitude[:, None])                              # (p, m)
        self.m = view.m
        self.lower = np.array([rule.bounds(sat)[0] for sat in self.sats])
        # the biases coupled through the DC balance (`avsat.dcbalance`):
        # Phi is a function of all the amplitudes, its Jacobian full
        self.coupled = None
        if rule is not PLAIN and self.m and not forced_zero_means(view):
            self.coupled = coupled_biases(view)
            self.lower = np.zeros(self.m)

    def phasors(self, gains, rows):
        """Y (..., m) for gains (..., m) at points rows (broadcast leading).

        Where ``I - G_yu diag n`` is singular Y is infinite: Phi's continuous
        extension there is N_inf (near it, Y is merely large).
        """
        G = self.G[rows]
        matrix = np.eye(self.m) - G * gains[..., None, :]
        rhs = np.broadcast_to(self.b[rows], gains.shape)[..., None]
        try:
            Y = np.linalg.solve(matrix, rhs)[..., 0]
        except np.linalg.LinAlgError:
            det = np.linalg.det(matrix)
            singular = ~(np.abs(det) > _SINGULAR * np.abs(matrix).max(axis=(-1, -2))
                         ** self.m)
            safe = np.where(singular[..., None, None], np.eye(self.m), matrix)
            Y = np.where(singular[..., None], np.inf,
                         np.linalg.solve(safe, rhs)[..., 0])
        return Y, matrix

    def phi(self, amplitudes):
        if self.coupled is not None:
            return self.coupled.solve(amplitudes).gains
        out = np.empty_like(amplitudes)
        for i, sat in enumerate(self.sats):
            b = amplitudes[..., i]
            far = np.isinf(b)
            value = self.rule.gain(sat, np.where(far, 0.0, b))
            out[..., i] = np.where(far, self.lower[i], value)
        return out

    def slopes(self, amplitudes):
        out = np.empty_like(amplitudes)
        for i, sat in enumerate(self.sats):
            b = amplitudes[..., i]
            far = np.isinf(b)
            value = self.rule.gain_derivative(sat, np.where(far, 0.0, b))
            out[..., i] = np.where(far, 0.0, value)
        return out

    def residual_and_jacobian(self, gains, rows):
        """F = n - Phi(n), I - DPhi, and B at gains (r, m) of points rows (r,)."""
        Y, matrix = self.phasors(gains, rows)
        B = np.abs(Y)
        if self.coupled is not None:
            solution = self.coupled.solve(B)
            F = gains - solution.gains
        else:
            F = gains - self.phi(B)
        dY = np.linalg.solve(matrix, self.G[rows]) * Y[:, None, :]   # dY_i/dn_j
        with np.errstate(invalid="ignore", divide="ignore"):
            dB = np.where(B[:, :, None] > 0,
                          np.real(np.conj(Y)[:, :, None] * dY) / B[:, :, None], 0.0)
        if self.coupled is not None:
            with np.errstate(invalid="ignore"):
                jacobian = np.eye(self.m) - solution.jacobian @ dB
            return F, jacobian, B
        jacobian = np.eye(self.m) - self.slopes(B)[:, :, None] * dB
        return F, jacobian, B


def _axis(lo, hi, K):
    """Grid of one gain: K uniform cells plus K/2 geometric ones towards N_inf.

    Large amplitudes crowd their gains near N_inf (``N - N_inf ~ 1/B``), so
    two roots of amplitudes 50 and 70 sit 0.008 apart in gain: the
    geometric part (down to ``1e-4`` of the span) separates them.
    """
    span = hi - lo
    fractions = np.concatenate([np.linspace(0.0, 1.0, K + 1),
                                np.geomspace(_SMALLEST_FRACTION, 1.0, K // 2 + 1)])
    return lo + span * np.unique(fractions)


def _grid(lo, hi, K):
    """Vertices of the rectilinear grid (V, m) and its points per axis."""
    axes = [_axis(lo[i], hi[i], K) for i in range(lo.size)]
    return (np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, lo.size),
            axes[0].size - 1)


def _hull_contains_zero(values):
    """Whether 0 lies in the convex hull of complex points (last axis)."""
    angle = np.sort(np.angle(values), axis=-1)
    gaps = np.diff(angle, axis=-1)
    wrap = 2 * np.pi - (angle[..., -1] - angle[..., 0])
    widest = np.maximum(gaps.max(axis=-1, initial=0.0), wrap)
    return (widest <= np.pi) | (np.abs(values) == 0).any(axis=-1)


def _roots_on_grid(problem, rows, lo, hi, K, check_singular=False):
    """Roots of every point of `rows` on the K-grid; (rows, gains), unbounded."""
    m = problem.m
    vertices, cells = _grid(lo, hi, K)                               # (V, m)
    simplices = _kuhn_simplices(m, cells)                            # (S, m+1)
    V = vertices.shape[0]
    found_rows, found_gains = [], []
    unbounded = np.zeros(rows.size, dtype=bool)
    per_point = V * m * m * 4 + simplices.size * m
    batch = max(1, _BATCH_VALUES // per_point)
    for start in range(0, rows.size, batch):
        sub = rows[start:start + batch]
        p = sub.size
        gains = np.broadcast_to(vertices, (p, V, m))
        Y, matrix = problem.phasors(gains, sub[:, None])
        F = gains - problem.phi(np.abs(Y))                           # (p, V, m)
        with np.errstate(invalid="ignore"):
            F = np.where(np.isfinite(F), F, 0.0)
        # a component changes sign (or touches 0) on a simplex iff one vertex
        # has it <= 0 and one >= 0: OR the vertices' bit masks
        bits = 1 << np.arange(m)
        low = ((F <= 0) * bits).sum(axis=2)                          # (p, V)
        high = ((F >= 0) * bits).sum(axis=2)
        full = (1 << m) - 1
        low_s = np.bitwise_or.reduce(low[:, simplices], axis=2)
        high_s = np.bitwise_or.reduce(high[:, simplices], axis=2)
        pi, si = np.nonzero((low_s == full) & (high_s == full))
        values = F[pi[:, None], simplices[si], :]                    # (c, m+1, m)
        if check_singular:
            det = np.linalg.det(matrix)                              # (p, V)
            unbounded[start:start + p] = _hull_contains_zero(
                det[:, simplices]).any(axis=1)
        system = np.concatenate([np.swapaxes(values, 1, 2),
                                 np.ones((pi.size, 1, m + 1))], axis=1)
        rhs = np.zeros((pi.size, m + 1))
        rhs[:, -1] = 1.0
        ok = np.abs(np.linalg.det(system)) > 1e-300
        weights = np.full((pi.size, m + 1), np.nan)
        if ok.any():
            weights[ok] = np.linalg.solve(system[ok], rhs[ok][..., None])[..., 0]
        inside = ok & (weights >= -_INSIDE_SLACK).all(axis=1)
        corner = vertices[simplices[si]]                             # (c, m+1, m)
        start_gains = np.einsum("ck,ckj->cj", np.where(inside[:, None], weights, 0.0),
                                corner)
        found_rows.append(sub[pi[inside]])
        found_gains.append(start_gains[inside])
        # Newton also starts at the grid's local minima of max |F_i|: two
        # roots closer than a cell leave a valley of small |F| without a
        # sign change, and a start there finds one of them, so that the
        # index check sees the pair.
        size = np.abs(F).max(axis=2).reshape(p, *(cells + 1,) * m)
        padded = np.pad(size, [(0, 0)] + [(1, 1)] * m, constant_values=np.inf)
        minimum = np.ones(size.shape, dtype=bool)
        for axis in range(1, m + 1):
            for shift in (0, 2):
                index = [slice(None)] + [slice(1, -1)] * m
                index[axis] = slice(shift, shift + size.shape[axis])
                minimum &= size < padded[tuple(index)]
        mp, mv = np.nonzero(minimum.reshape(p, -1))
        found_rows.append(sub[mp])
        found_gains.append(vertices[mv])
    if not found_rows:
        return np.empty(0, dtype=int), np.empty((0, m)), unbounded
    return np.concatenate(found_rows), np.concatenate(found_gains), unbounded


def _newton(problem, rows, gains):
    """Polish roots on the true equations; (gains, residual, index, amplitudes)."""
    x = gains.copy()
    best = np.full(rows.size, np.inf)
    best_x = x.copy()
    # a start whose F or Jacobian is not finite never moves (below): it is
    # evaluated once and then left out (with coupled biases, the gains that
    # admit no DC balance make many of them)
    stuck = np.zeros(rows.size, dtype=bool)
    for _ in range(_NEWTON_STEPS):
        live = np.flatnonzero(~stuck)
        F, J, _ = problem.residual_and_jacobian(x[live], rows[live])
        size = np.abs(F).max(axis=1)
        better = size < best[live]
        best[live[better]], best_x[live[better]] = size[better], x[live[better]]
        if not stuck.any() and np.all(size <= _RESIDUAL_TOLERANCE):
            break
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            finite = np.isfinite(J).all(axis=(1, 2)) & np.isfinite(F).all(axis=1)
            J = np.where(finite[:, None, None], J, np.eye(problem.m))
            try:
                step = np.linalg.solve(J, F[..., None])[..., 0]
            except np.linalg.LinAlgError:
                # a singular Jacobian somewhere in the batch: least squares
                step = (np.linalg.pinv(J) @ F[..., None])[..., 0]
        x[live] = np.where(np.isfinite(step) & finite[:, None], x[live] - step,
                           x[live])
        stuck[live[~finite]] = True
        if problem.coupled is not None:
            # each evaluation solves the DC balance: stop polishing converged
            # roots (their best point is kept)
            stuck[live[size <= _RESIDUAL_TOLERANCE]] = True
    F, J, B = problem.residual_and_jacobian(best_x, rows)
    with np.errstate(invalid="ignore"):
        det = np.linalg.det(J)
    index = np.where(np.isfinite(det), np.sign(det), 0).astype(int)
    return best_x, np.abs(F).max(axis=1), index, B


def _deduplicate(rows, gains, residual, index, amplitudes):
    order = np.lexsort((gains[:, 0], rows))
    rows, gains = rows[order], gains[order]
    residual, index, amplitudes = residual[order], index[order], amplitudes[order]
    keep = np.ones(rows.size, dtype=bool)
    for i in range(rows.size):
        if not keep[i]:
            continue
        same = (rows == rows[i]) & keep
        same[: i + 1] = False
        close = same & (np.abs(gains - gains[i]).max(axis=1) < _DUPLICATE_DISTANCE)
        keep[close] = False
    return rows[keep], gains[keep], residual[keep], index[keep], amplitudes[keep]


def fixed_points(view, omega, amplitude, *, rule=PLAIN, divisions=8,
                 max_divisions=32, margin=BOX_MARGIN):
    """Every fixed point ``n = N(|Y(n)|)`` on a flat grid (module docstring).

    Parameters
    ----------
    view : LoopView
        ``loop.view`` (bounded saturations).
    omega, amplitude : ndarray, shape (n,)
        Frequencies [rad/s] and leader amplitudes R [m], aligned.
    rule : describing rule (`avsat.didf`)
    divisions, max_divisions : int
        K of the first grid, and the largest K of the refinements.
    margin : float
        Extension delta of the box above 1.

    Returns
    -------
    FixedPoints

    Examples
    --------
    The jerk-limited loop (not a chain) at 0.2 Hz, R = 5 m:

    >>> import numpy as np
    >>> from avsat import CarFollowingModel
    >>> loop = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
    ...                          velocity_limits=(-6, 4), actuator_lag=0.5,
    ...                          jerk_limits=(-3, 3))
    >>> found = fixed_points(loop.view, np.array([2 * np.pi * 0.2]), np.array([5.0]))
    >>> int(np.isfinite(found.gains[0, :, 0]).sum()), int(found.index[0].sum())
    (1, 1)
    >>> bool(found.residual[0, 0] < 1e-10), bool(found.incomplete[0])
    (True, False)
    """
    omega = np.asarray(omega, dtype=float).ravel()
    amplitude = np.asarray(amplitude, dtype=float).ravel()
    n, m = omega.size, view.m
    problem = _Problem(view, omega, amplitude, rule)
    lower = problem.lower
    # F_i = N_inf,i - Phi_i < 0 on the lower face (Phi_i > N_inf,i at any
    # finite amplitude), F_i = 1 + margin - Phi_i > 0 on the upper one
    lo, hi = lower, np.ones(m) + margin
    results = {i: [] for i in range(n)}
    unbounded = np.zeros(n, dtype=bool)
    incomplete = np.zeros(n, dtype=bool)
    used = np.full(n, divisions)
    near_singular = np.zeros(n, dtype=bool)
    zero = amplitude == 0
    for i in np.flatnonzero(zero):
        results[i] = [(np.ones(m), 0.0, 1, np.zeros(m))]
    todo = np.flatnonzero(~zero)
    K = divisions
    while todo.size:
        last = K * 2 > max_divisions
        rows, starts, singular = _roots_on_grid(problem, todo, lo, hi, K,
                                                check_singular=last)
        near_singular[todo[singular]] = True
        if rows.size:
            gains, residual, index, amps = _newton(problem, rows, starts)
            good = residual <= 1e-10
            rows, gains, residual, index, amps = _deduplicate(
                rows[good], gains[good], residual[good], index[good], amps[good])
        else:
            gains = residual = index = amps = np.empty(0)
        failed = []
        for i in todo:
            if unbounded[i]:
                continue
            mine = rows == i
            entries = list(zip(gains[mine], residual[mine], index[mine], amps[mine],
                               strict=True))
            results[i] = entries
            used[i] = K
            if sum(e[2] for e in entries) != 1:
                failed.append(i)
        todo = np.array(failed, dtype=int)
        if K * 2 > max_divisions:
            # a singular set inside the box explains a failed index check:
            # Phi need not be continuous there, so no bound is proven
            unbounded[todo] = near_singular[todo]
            incomplete[todo] = ~near_singular[todo]
            break
        K *= 2
    return _pack(problem, results, n, m, unbounded, incomplete, used)


def _pack(problem, results, n, m, unbounded, incomplete, used):
    width = max(1, max((len(v) for k, v in results.items() if not unbounded[k]),
                       default=1))
    gains = np.full((n, width, m), np.nan)
    amplitudes = np.full((n, width, m), np.nan)
    index = np.zeros((n, width), dtype=int)
    residual = np.full((n, width), np.nan)
    for i, entries in results.items():
        if unbounded[i] or not entries:
            continue
        # sort by |F|: the position's amplitude of each root
        size = [_response_size(problem, i, e[0]) for e in entries]
        for j, k in enumerate(np.argsort(size, kind="stable")):
            g, res, idx, amp = entries[k]
            gains[i, j], residual[i, j] = g, res
            index[i, j], amplitudes[i, j] = idx, amp
    return FixedPoints(gains, amplitudes, index, residual, unbounded, incomplete,
                       used)


def _response_size(problem, row, gains):
    """Sum of the saturation output amplitudes: a monotone proxy of |F| for sorting."""
    Y, _ = problem.phasors(gains[None, :], np.array([row]))
    return float(np.sum(np.abs(gains * Y[0])))
