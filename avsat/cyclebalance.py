"""Unforced first-harmonic balance of any loop: limit cycles with m saturations.

Without the leader the first harmonics ``Y`` of the m bounded saturations'
inputs at a frequency w must reproduce themselves round the loop,

    Y = G_yu(jw) diag(N(B)) Y,     B_i = |Y_i|,     Y != 0,

(N_i the saturations' describing functions): 2m real equations in 2m real
unknowns, w, the amplitudes B and m - 1 relative phases (one phase is free:
the cycle's time origin). Equivalently ``det(I - G_yu(jw) diag n) = 0`` at
``n = N(B)``, with Y in the null space and ``|Y_i| = B_i``. On a chain loop
the determinant is ``1 - c(w) prod n`` and this is `avsat.limit_cycles`'s
``1 = N c(w)``.

How the cycles are found
------------------------
1. **Frequency range.** D is multi-affine in n: ``D = 1 + sum over
   nonempty S of det(-G_yu[S, S]) prod_{i in S} n_i``, and ``0 <= n_i <=
   1``, so ``|D - 1| <= beta(w) = sum_S |det G_yu[S, S]|`` and D cannot
   vanish where ``beta < 1``. The search runs up to ``w_top``, the largest
   frequency with ``beta >= 1``; on a chain only the full cycle's minor is
   nonzero and ``beta = |c|``, the chain's bound.
2. **Grid on (w, log B).** The m + 1 real functions ``Re D``, ``Im D``
   (``D = det(I - G_yu(jw) diag N(B))``) and the m - 1 consistency
   residuals ``c_i = (|v_i| B_r - |v_r| B_i) / (|v_i| B_r + |v_r| B_i)``
   (v the largest column of ``adj(I - G_yu diag n)``, r a reference
   saturation) vanish together exactly at a cycle: D = 0 makes v the null
   vector, and ``c_i = 0`` says its amplitude pattern is B's. They are
   m + 1 equations in the m + 1 coordinates (w, log B_1, ..., log B_m), so
   cycles are isolated points. The amplitude axes hold two points in each
   saturation's linear range (N = 1 there: D does not depend on B_i, and a
   cycle that leaves saturation i linear is found with ``B_i <=`` its
   linear amplitude), its breakpoints, and `divisions` geometric cells up
   to ``amplitude_span`` times the linear amplitude. A Kuhn triangulation
   of the (m + 1)-dimensional grid (as in `avsat.multibalance`), restricted
   to the cells where every function changes sign, gives in each simplex
   where they all still do the zero of the piecewise-linear interpolant.
3. **Newton** on the 2m real equations ``Y - G_yu(jw) diag N(B) Y = 0``
   (``Y_i = B_i exp(j phi_i)``, the most saturated saturation's phase 0)
   from each start, with the analytic Jacobian; roots closer than 1e-7
   (relative) are one. A root with every saturation linear is the linear
   loop's marginal mode, not a cycle, and is not reported.

Completeness is that of the grid: two cycles in one cell can hide each
other, and a cycle beyond ``amplitude_span`` linear amplitudes or below
``1e-3 w_top`` is not searched (the frequency grid: at least 400 uniform
points, 32 per ``pi / d`` of total delay d, and 64 geometric ones from
``1e-3 w_top``); ``divisions`` refines the grid (the tests check that refining
finds the same cycles).

How good the first harmonic is
------------------------------
As everywhere in describing-function analysis, the balance assumes that
the loop filters the saturations' harmonics. On the jerk-limited loop the
jerk limit's input ``(a_sat - a) / tau`` takes the acceleration limit's
clipped output through a static gain, unfiltered: with both limits
mildly reached (N near 0.95) the cycle matches a simulation of the
unforced loop to a few percent (tested), but with the acceleration limit
deep in saturation (N near 0.6) the simulated orbit has about half the
predicted frequency and twice the amplitude (the README's limit-cycle
notes give the numbers).

Stability (Loeb's criterion, generalised)
-----------------------------------------
Let the quasi-linear oscillation grow or decay: ``s = sigma + jw`` and
``R(s, B, phi) = Y - G_yu(s) diag N(B) Y = 0``. Fixing the amplitude ``B_r``
of a reference saturation, this is 2m real equations in ``sigma, w`` and the
other ``B_k, phi_k``; by the implicit function theorem they follow ``B_r``
along a family of quasi-linear oscillations through the cycle, with
``d(sigma, w, B_k, phi_k)/dB_r = -J^{-1} dR/dB_r``. The cycle is stable when
``d sigma / dB_r < 0``: a slightly larger oscillation decays, a smaller one
grows. For one saturation this is Loeb's ``ds/dB = -N' c / (N c'(s))``. On a
chain the amplitudes below the root follow ``|G_yu(s)|`` here, where the
chain's criterion holds them at ``|G_yu(jw)|``; the two rates agree when
the links' magnitudes do not change with sigma at ``s = jw`` (so for the
seed's integrator link ``1/s``: the tests find them equal to 1e-9) and in
general share their sign near a simple crossing. ``dG_yu/ds`` is Cauchy's integral on
a circle clear of the open-loop poles. As with the chain, only the mode of
the cycle is judged: another quasi-linear mode in the right half-plane
would make the cycle unstable unseen.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import brentq

from .didf import PLAIN

if TYPE_CHECKING:
    import numpy.typing as npt

    from .loopview import LoopView

__all__ = ["UnforcedRoot", "growth_rates", "unforced_roots"]

#: Largest searched amplitude, in linear amplitudes of each saturation.
AMPLITUDE_SPAN = 1e4
#: Geometric cells per saturation between its linear amplitude and the span,
#: for m <= 2 saturations and for more.
DIVISIONS = (24, 12)
# Newton: steps, relative residual |R| / |Y| of a root, relative distance
# under which two roots are one.
_NEWTON_STEPS = 60
_RESIDUAL_TOLERANCE = 1e-11
_DUPLICATE_DISTANCE = 1e-7
# Values per batch of the grid evaluation (memory).
_BATCH_VALUES = 4_000_000
# Cauchy's integral for dG/ds: points on the circle.
_CAUCHY_POINTS = 32


@dataclass(frozen=True)
class UnforcedRoot:
    """One solution of the unforced balance ``Y = G_yu(jw) diag N(|Y|) Y``.

    Attributes
    ----------
    omega : float
        Frequency [rad/s].
    amplitudes, phases, gains : ndarray, shape (m,)
        ``B_i = |Y_i|``, ``arg Y_i`` [rad] (the most saturated one's is 0)
        and ``N_i(B_i)``, in ``view.saturation_names`` order.
    growth_rate : float
        ``d sigma / dB_r`` along the quasi-linear family (module docstring)
        [1/s per unit of ``B_r``].
    reference : int
        r, the saturation whose amplitude parametrises the family.
    residual : float
        ``|Y - G_yu diag N Y| / |Y|`` at the root.
    """

    omega: float
    amplitudes: np.ndarray
    phases: np.ndarray
    gains: np.ndarray
    growth_rate: float
    reference: int
    residual: float


def _minor_sum(view, omega):
    """``beta(w) = sum over nonempty S of |det G_yu(jw)[S, S]|`` (k,)."""
    G = view.frequency_matrices(np.atleast_1d(omega)).yu
    total = np.zeros(G.shape[0])
    for size in range(1, view.m + 1):
        for subset in itertools.combinations(range(view.m), size):
            total += np.abs(np.linalg.det(G[:, subset][:, :, subset]))
    return total


def _top_frequency(view):
    """The largest w with ``beta(w) >= 1`` (None if below 1 throughout)."""
    grid = np.geomspace(1e-4, 1e4, 801)
    above = np.flatnonzero(_minor_sum(view, grid) >= 1)
    if above.size == 0:
        return None
    last = above[-1]
    if last == grid.size - 1:
        raise ValueError("the principal minors of G_yu(jw) sum to >= 1 up to "
                         "1e4 rad/s: give omega_max")
    return brentq(lambda w: float(_minor_sum(view, w)[0]) - 1, grid[last],
                  grid[last + 1], xtol=1e-15, rtol=4 * np.finfo(float).eps)


def _frequency_grid(view, w_top):
    delay = float(np.sum(view.delays)) if view.q else 0.0
    n = int(max(400, 32 * w_top * delay / math.pi))
    return np.unique(np.concatenate([np.linspace(w_top / n, w_top, n),
                                     np.geomspace(1e-3 * w_top, w_top, 64)]))


def _amplitude_axis(sat, divisions, span):
    linear = sat.linear_amplitude
    points = [1e-3 * linear, 0.5 * linear, *PLAIN.breakpoints(sat),
              *np.geomspace(linear, span * linear, divisions + 1)]
    return np.unique(np.asarray(points, dtype=float))


def _gains(view, amplitudes):
    out = np.empty_like(amplitudes)
    for i, sat in enumerate(view.saturation_objects):
        out[..., i] = PLAIN.gain(sat, amplitudes[..., i])
    return out


def _slopes(view, amplitudes):
    out = np.empty_like(amplitudes)
    for i, sat in enumerate(view.saturation_objects):
        out[..., i] = PLAIN.gain_derivative(sat, amplitudes[..., i])
    return out


def _det(matrix):
    """det over the last two axes; closed forms for m <= 3 (np.linalg.det's
    per-matrix overhead dominates for millions of tiny matrices)."""
    m = matrix.shape[-1]
    a = matrix
    if m == 1:
        return a[..., 0, 0]
    if m == 2:
        return a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    if m == 3:
        def minor(i, j, k, n):
            return a[..., i, k] * a[..., j, n] - a[..., i, n] * a[..., j, k]

        return (a[..., 0, 0] * minor(1, 2, 1, 2) - a[..., 0, 1] * minor(1, 2, 0, 2)
                + a[..., 0, 2] * minor(1, 2, 0, 1))
    return np.linalg.det(matrix)


def _adjugate(matrix):
    """adj(M) (..., m, m) from its cofactors (a polynomial in M: no division)."""
    m = matrix.shape[-1]
    if m == 1:
        return np.ones_like(matrix)
    out = np.empty_like(matrix)
    for i in range(m):
        rows = [r for r in range(m) if r != i]
        for j in range(m):
            cols = [c for c in range(m) if c != j]
            minor = matrix[..., rows, :][..., :, cols]
            out[..., j, i] = (-1) ** (i + j) * _det(minor)
    return out


def _null_vectors(matrix):
    """The largest column of adj(M): M's null vector where M is singular.

    ``M adj(M) = det(M) I``, and where M has rank m - 1 every column of
    adj(M) is a multiple of the null vector, so switching columns changes
    only the vector's scale and phase, not ``|v_i| / |v_r|``.
    """
    adj = _adjugate(matrix)
    largest = np.argmax(np.sum(np.abs(adj) ** 2, axis=-2), axis=-1)
    return np.take_along_axis(adj, largest[..., None, None], axis=-1)[..., 0]


def _consistency(matrix, amplitudes, reference):
    """``c_i (i != r)`` (..., m - 1) from the null-vector estimate."""
    m = matrix.shape[-1]
    size = np.abs(_null_vectors(matrix))
    others = [i for i in range(m) if i != reference]
    left = size[..., others] * amplitudes[..., [reference]]
    right = size[..., [reference]] * amplitudes[..., others]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(left + right > 0, (left - right) / (left + right), 0.0)


def _kuhn_simplices_of(corners, shape):
    """Flat vertex indices (c * d!, d + 1) of the Kuhn simplices of the cubes
    whose lowest corners are `corners` (c, d) in a grid of `shape`."""
    d = corners.shape[1]
    out = []
    for perm in itertools.permutations(range(d)):
        path = np.zeros((d + 1, d), dtype=int)
        for step, axis in enumerate(perm):
            path[step + 1:, axis] += 1
        vertices = corners[:, None, :] + path[None, :, :]
        out.append(np.ravel_multi_index(tuple(np.moveaxis(vertices, -1, 0)), shape))
    return np.concatenate(out, axis=0)


def _sign_masks(values):
    """Bit masks of the components ``<= 0`` and ``>= 0`` (last axis)."""
    bits = 1 << np.arange(values.shape[-1])
    return ((values <= 0) * bits).sum(axis=-1), ((values >= 0) * bits).sum(axis=-1)


def _changing_cubes(low, high, shape, full, cubes=None):
    """Lowest corners (c, d) of the cubes on which every masked component
    changes sign (OR of the corners' masks full both ways), among `cubes`
    (flat corner indices) or all."""
    d = len(shape)
    offsets = np.ravel_multi_index(
        tuple(np.array(list(itertools.product((0, 1), repeat=d))).T), shape)
    if cubes is None:
        # every cube: OR of shifted views of the grid (no gather)
        grid_low, grid_high = low.reshape(shape), high.reshape(shape)
        cube_low = np.zeros(tuple(n - 1 for n in shape), dtype=low.dtype)
        cube_high = np.zeros_like(cube_low)
        for offset in itertools.product((0, 1), repeat=d):
            index = tuple(slice(o, o + n - 1) for o, n in zip(offset, shape,
                                                               strict=True))
            cube_low |= grid_low[index]
            cube_high |= grid_high[index]
        corners = np.argwhere((cube_low == full) & (cube_high == full))
        cubes = np.ravel_multi_index(tuple(corners.T), shape)
        return cubes, cubes[:, None] + offsets[None, :]
    vertices = cubes[:, None] + offsets[None, :]
    ok = ((np.bitwise_or.reduce(low[vertices], axis=1) == full)
          & (np.bitwise_or.reduce(high[vertices], axis=1) == full))
    return cubes[ok], vertices[ok]


def _starts(view, omega, axes):
    """Zeros of the piecewise-linear interpolant on the (w, log B) grid.

    The determinant's two components first (cheap, at every vertex); the
    consistency only at the vertices of the cells where both change sign.
    """
    m = view.m
    d = m + 1
    reference = 0
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, m)
    gains = _gains(view, mesh)
    log_mesh = np.log(mesh)
    G = view.frequency_matrices(omega).yu
    P = mesh.shape[0]
    sizes = tuple(a.size for a in axes)
    slab = max(1, min(omega.size - 1, _BATCH_VALUES // (P * m * m)))
    starts = []
    for k0 in range(0, omega.size - 1, slab):
        k1 = min(k0 + slab, omega.size - 1)
        shape = (k1 - k0 + 1, *sizes)
        matrix = np.eye(m) - G[k0:k1 + 1, None, :, :] * gains[None, :, None, :]
        matrix = matrix.reshape(-1, m, m)
        det = _det(matrix)
        values = np.zeros((det.size, d))
        values[:, 0], values[:, 1] = det.real, det.imag
        values = np.where(np.isfinite(values), values, 0.0)
        low, high = _sign_masks(values[:, :2])
        cubes, vertices = _changing_cubes(low, high, shape, 3)
        if cubes.size == 0:
            continue
        if m > 1:
            needed = np.unique(vertices)
            values[needed, 2:] = _consistency(matrix[needed], mesh[needed % P],
                                              reference)
            low, high = _sign_masks(values)
            cubes, _ = _changing_cubes(low, high, shape, (1 << d) - 1, cubes)
            if cubes.size == 0:
                continue
        full = (1 << d) - 1
        corners = np.stack(np.unravel_index(cubes, shape), axis=1)
        simplices = _kuhn_simplices_of(corners, shape)
        low_s = np.bitwise_or.reduce(low[simplices], axis=1)
        high_s = np.bitwise_or.reduce(high[simplices], axis=1)
        chosen = simplices[(low_s == full) & (high_s == full)]
        corner = values[chosen]                                      # (c, d+1, d)
        system = np.concatenate([np.swapaxes(corner, 1, 2),
                                 np.ones((corner.shape[0], 1, d + 1))], axis=1)
        rhs = np.zeros((corner.shape[0], d + 1))
        rhs[:, -1] = 1.0
        ok = np.abs(np.linalg.det(system)) > 1e-300
        if not ok.any():
            continue
        weights = np.linalg.solve(system[ok], rhs[ok][..., None])[..., 0]
        inside = (weights >= -1e-9).all(axis=1)
        vertex = chosen[ok][inside]
        weights = weights[inside]
        w_index, b_index = np.divmod(vertex, P)
        w = np.einsum("cv,cv->c", weights, omega[k0 + w_index])
        logb = np.einsum("cv,cvj->cj", weights, log_mesh[b_index])
        starts.append(np.column_stack([w, np.exp(logb)]))
    return np.concatenate(starts) if starts else np.empty((0, m + 1))


def _transfer_and_derivative(view, s):
    """G_yu(s) and dG_yu/ds (k, m, m), by Cauchy's integral for the derivative.

    The circle's radius is a quarter of the distance to the nearest
    eigenvalue of A (and to 0): 32 trapezoid points give the derivative to
    about ``4^-32`` relative (as `avsat.limitcycles` does for the chain).
    """
    s = np.asarray(s, dtype=complex).ravel()
    poles = np.linalg.eigvals(view.A) if view.n_states else np.empty(0)
    distance = np.abs(s)
    if poles.size:
        distance = np.minimum(distance, np.min(np.abs(s[:, None] - poles), axis=1))
    radius = 0.25 * distance
    turn = np.exp(2j * np.pi * np.arange(_CAUCHY_POINTS) / _CAUCHY_POINTS)
    points = s[:, None] + radius[:, None] * turn
    ring = view.frequency_matrices(s=points.ravel()).yu.reshape(
        s.size, _CAUCHY_POINTS, view.m, view.m)
    derivative = np.mean(ring / turn[None, :, None, None], axis=1) / radius[:, None,
                                                                            None]
    return view.frequency_matrices(s=s).yu, derivative


def _residual_parts(view, omega, amplitudes, phases, sigma=None):
    s = 1j * omega if sigma is None else sigma + 1j * omega
    G, dG = _transfer_and_derivative(view, s)
    Y = amplitudes * np.exp(1j * phases)
    n = _gains(view, amplitudes)
    u = n * Y
    R = Y - np.einsum("kij,kj->ki", G, u)
    return G, dG, Y, n, u, R


def _columns(view, G, dG, Y, n, amplitudes, phases):
    """dR/dsigma, dR/domega, dR/dB_k, dR/dphi_k, complex (k, m, ...)."""
    m = view.m
    u = n * Y
    ds = -np.einsum("kij,kj->ki", dG, u)
    eye = np.eye(m)
    rotation = np.exp(1j * phases)
    local = n + amplitudes * _slopes(view, amplitudes)               # d(N B)/dB
    dB = rotation[:, None, :] * (eye - G * local[:, None, :])
    dphi = 1j * Y[:, None, :] * (eye - G * n[:, None, :])
    return ds, 1j * ds, dB, dphi


def _real(columns):
    return np.concatenate([columns.real, columns.imag], axis=1)


def _newton(view, starts):
    """Polish (w, B) starts on the 2m real equations; (w, B, phi, residual)."""
    m = view.m
    omega = starts[:, 0].copy()
    amplitudes = starts[:, 1:].copy()
    linear = np.array([sat.linear_amplitude for sat in view.saturation_objects])
    fixed = np.argmax(amplitudes / linear, axis=1)
    G = view.frequency_matrices(omega).yu
    v = _null_vectors(np.eye(m) - G * _gains(view, amplitudes)[:, None, :])
    v = v * np.exp(-1j * np.angle(v[np.arange(v.shape[0]), fixed]))[:, None]
    phases = np.angle(v)
    k = omega.size
    keep = np.ones((k, 2 * m + 1), dtype=bool)
    keep[np.arange(k), 1 + m + fixed] = False
    best = np.full(k, np.inf)
    best_state = (omega.copy(), amplitudes.copy(), phases.copy())
    for _ in range(_NEWTON_STEPS):
        G, dG, Y, n, _, R = _residual_parts(view, omega, amplitudes, phases)
        size = np.linalg.norm(R, axis=1) / np.linalg.norm(Y, axis=1)
        better = size < best
        best[better] = size[better]
        for stored, now in zip(best_state, (omega, amplitudes, phases), strict=True):
            stored[better] = now[better]
        if np.all(best <= _RESIDUAL_TOLERANCE):
            break
        _, dw, dB, dphi = _columns(view, G, dG, Y, n, amplitudes, phases)
        full = np.concatenate([dw[:, :, None], dB, dphi], axis=2)    # (k, m, 2m+1)
        J = _real(full)[np.broadcast_to(keep[:, None, :], (k, 2 * m, 2 * m + 1))]
        J = J.reshape(k, 2 * m, 2 * m)
        F = _real(R[:, :, None])[..., 0]
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            good = np.isfinite(J).all(axis=(1, 2)) & (np.abs(np.linalg.det(J)) > 0)
            step = np.zeros((k, 2 * m))
            if good.any():
                step[good] = np.linalg.solve(J[good], F[good][..., None])[..., 0]
        expanded = np.zeros((k, 2 * m + 1))
        expanded[keep] = step.ravel()
        # halve the step until the frequency and the amplitudes stay positive
        scale = np.ones(k)
        for _ in range(30):
            trial_w = omega - scale * expanded[:, 0]
            trial_b = amplitudes - scale[:, None] * expanded[:, 1:m + 1]
            bad = (trial_w <= 0) | (trial_b <= 0).any(axis=1)
            if not bad.any():
                break
            scale = np.where(bad, scale / 2, scale)
        omega = omega - scale * expanded[:, 0]
        amplitudes = amplitudes - scale[:, None] * expanded[:, 1:m + 1]
        phases = phases - scale[:, None] * expanded[:, m + 1:]
    omega, amplitudes, phases = best_state
    return omega, amplitudes, np.angle(np.exp(1j * phases)), best


def growth_rates(
    view: LoopView,
    omega: npt.NDArray[np.float64],
    amplitudes: npt.NDArray[np.float64],
    phases: npt.NDArray[np.float64],
    reference: npt.NDArray[np.int_],
) -> npt.NDArray[np.float64]:
    """``d sigma / dB_r`` along the quasi-linear family (module docstring), (k,).

    Parameters
    ----------
    view : LoopView
    omega : ndarray, shape (k,)
        Frequencies of the roots [rad/s].
    amplitudes, phases : ndarray, shape (k, m)
        B [unit of each input] and arg Y [rad] of the roots.
    reference : ndarray of int, shape (k,)
        r per root.

    Returns
    -------
    ndarray, shape (k,)
        [1/s per unit of ``B_r``].
    """
    m, k = view.m, omega.size
    G, dG, Y, n, _, _ = _residual_parts(view, omega, amplitudes, phases)
    dsigma, dw, dB, dphi = _columns(view, G, dG, Y, n, amplitudes, phases)
    rows = np.arange(k)
    rhs = _real(dB[rows, :, reference][:, :, None])[..., 0]
    # unknowns: sigma, omega, the other B_k and the phases but the most
    # saturated one's (which fixes the time origin)
    fixed = np.argmax(amplitudes / np.array([s.linear_amplitude for s in
                                             view.saturation_objects]), axis=1)
    keep_b = np.ones((k, m), dtype=bool)
    keep_b[rows, reference] = False
    keep_phi = np.ones((k, m), dtype=bool)
    keep_phi[rows, fixed] = False
    full = np.concatenate([dsigma[:, :, None], dw[:, :, None], dB, dphi], axis=2)
    keep = np.concatenate([np.ones((k, 2), dtype=bool), keep_b, keep_phi], axis=1)
    J = _real(full)[np.broadcast_to(keep[:, None, :], (k, 2 * m, 2 + 2 * m))]
    J = J.reshape(k, 2 * m, 2 * m)
    return -np.linalg.solve(J, rhs[..., None])[:, 0, 0]


def checked_omega_max(omega_max: float | None) -> float | None:
    """`omega_max` as a float, or None; a ValueError unless finite and > 0."""
    if omega_max is None:
        return None
    w_top = float(omega_max)
    if not (math.isfinite(w_top) and w_top > 0):
        raise ValueError(f"omega_max must be finite and > 0 [rad/s], got "
                         f"{omega_max!r}")
    return w_top


def unforced_roots(
    view: LoopView,
    *,
    omega_max: float | None = None,
    divisions: int | None = None,
    amplitude_span: float = AMPLITUDE_SPAN,
    reference: int | None = None,
) -> list[UnforcedRoot]:
    """Every solution of the unforced first-harmonic balance (module docstring).

    Parameters
    ----------
    view : LoopView
        ``loop.view`` with m >= 1 bounded saturations.
    omega_max : float, optional
        Upper end of the frequency search [rad/s]; default ``w_top``, the
        largest frequency with ``beta(w) >= 1`` (module docstring).
    divisions : int, optional
        Geometric cells per saturation's amplitude axis; default 24 for
        m <= 2 and 12 for more saturations (the grid has ``(divisions +
        4)^m`` amplitude points per frequency).
    amplitude_span : float, optional
        Largest searched amplitude, in linear amplitudes.
    reference : int, optional
        The saturation whose amplitude parametrises the stability family;
        default the view's acceleration saturation (else the first).

    Returns
    -------
    list of UnforcedRoot
        Sorted by frequency; no root with every saturation linear.

    Examples
    --------
    The jerk-limited loop with 0.5 s of actuation delay oscillates on its
    own, both limits reached (N below 1):

    >>> from avsat import CarFollowingModel
    >>> loop = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
    ...                          actuator_lag=0.5, jerk_limits=(-2, 2),
    ...                          actuation_delay=0.5)
    >>> (root,) = unforced_roots(loop.view)
    >>> [round(float(n), 3) for n in root.gains], bool(root.residual < 1e-11)
    ([0.629, 0.641], True)
    >>> bool(root.growth_rate < 0)
    True
    """
    if view.m == 0:
        return []
    w_top = checked_omega_max(omega_max)
    if w_top is None:
        w_top = _top_frequency(view)
        if w_top is None:
            return []
    if reference is None:
        reference = view.roles.get("accel", 0)
    if divisions is None:
        divisions = DIVISIONS[0] if view.m <= 2 else DIVISIONS[1]
    omega = _frequency_grid(view, w_top)
    axes = [_amplitude_axis(sat, int(divisions), float(amplitude_span))
            for sat in view.saturation_objects]
    starts = _starts(view, omega, axes)
    if starts.shape[0] == 0:
        return []
    w, B, phi, residual = _newton(view, starts)
    linear = np.array([sat.linear_amplitude for sat in view.saturation_objects])
    good = ((residual <= _RESIDUAL_TOLERANCE) & (w > 0) & (w <= w_top * (1 + 1e-9))
            & (B > linear * (1 + 1e-9)).any(axis=1))
    w, B, phi, residual = w[good], B[good], phi[good], residual[good]
    order = np.argsort(w)
    roots = []
    for i in order:
        point = np.concatenate([[w[i]], B[i]])
        if any(np.all(np.abs(point - np.concatenate([[r.omega], r.amplitudes]))
                      <= _DUPLICATE_DISTANCE * np.abs(point)) for r in roots):
            continue
        roots.append(UnforcedRoot(float(w[i]), B[i], phi[i], _gains(view, B[i]),
                                  math.nan, int(reference), float(residual[i])))
    if not roots:
        return []
    rates = growth_rates(view, np.array([r.omega for r in roots]),
                         np.array([r.amplitudes for r in roots]),
                         np.array([r.phases for r in roots]),
                         np.full(len(roots), reference))
    return [UnforcedRoot(r.omega, r.amplitudes, r.phases, r.gains, float(rate),
                         r.reference, r.residual)
            for r, rate in zip(roots, rates, strict=True)]
