"""DC balance of the bias-aware harmonic balance: every saturation's input bias.

The bias-aware balance (``describing='bias_aware'``, ``method='didf'``)
gives each saturation the input ``b_i + B_i sin(wt + phi_i)``. Its output
then has the mean ``U0_i = N0_i(b_i, B_i)`` and the first-harmonic gain
``N1_i(b_i, B_i)`` of the dual-input DF (`avsat.didf.dual_input_partials`).
The biases are not free: they are the means of signals of the loop.

The DC system
-------------
In a periodic steady state every state returns to its start after a period,
so the DC part of ``x' = A x + B s`` vanishes. The delays are identities at
DC (``e0 = r0 = C_r x0 + D_r U0``) and the leader's mean is zero, so with
``A_bar``, ``B_bar``, ``C_bar_y``, ``D_bar_yu`` the matrices with the delays
closed::

    A_bar x0 + B_bar U0 = 0                      (n equations)
    b = C_bar_y x0 + D_bar_yu U0                 (m equations)
    U0_i = N0_i(b_i, B_i)                        (m equations)

(the higher harmonics neglected, as in every DF). So the biases depend on
all the amplitudes, and the first-harmonic gains ``N1_i(b_i(B), B_i)`` are
coupled through them.

Reduction. The solutions of the first block are the null space of
``[A_bar  B_bar]``, ``(x0, U0) = P z``; then ``b = E_b z`` and ``U0 = E_u z``.
Directions of z that move neither b nor U0 are state offsets that nothing
fixes (an integrator whose output is not used at DC); they are set to 0 (the
least-norm offset). What remains has r coordinates. When ``r = m`` and
``E_b`` is invertible (every loop that `avsat.CarFollowingModel` builds), z
is fixed by b, and the system is m equations in the biases::

    g(b) = N0(b, B) - T b = 0,     T = E_u E_b^-1,   x0 = X b,   X = E_x E_b^-1.

Otherwise the DC balance leaves a bias free, or constrains the biases more
than the saturations can: the loop is refused (`CoupledBiases`).

**Where the integrators force every output mean to zero** (T = 0,
`forced_zero_means`: an integrator behind every saturation, as in the seed's
loop) g reads ``N0_i(b_i, B_i) = 0``: each bias is the zero-mean bias of its
own saturation at its own amplitude, and `avsat.didf.BIAS_AWARE` with
`avsat.phasors.bias_offsets` is that rule (used unchanged there). On the
jerk-limited loop, ``a' = sat_j((sat_a(a_cmd) - a)/tau_a)``, the means of j
and a are forced to 0 but ``mean sat_a = tau_a mean j_cmd`` is not:
``T[a, j] = tau_a`` and the rest is 0, so ``b_j`` is the zero-mean bias of
the jerk saturation and ``b_a`` the bias at which ``mean sat_a(a_cmd) =
tau_a b_j``.

Solvability and uniqueness
--------------------------
``dN0_i/db_i = d_i``, the fraction of the period that the input spends
inside the limits, lies in [0, 1]; it is positive on the open rectangle
``L_i - B_i < b_i < U_i + B_i``. There the Jacobian of g is ``D - T``,
``D = diag(d) > 0``. If ``-T`` is a P0-matrix (its principal minors are
>= 0), ``D - T`` is a P-matrix for every positive D (the coefficient of
``prod_{i in K} d_i`` in a principal minor of ``D - T`` is the
complementary principal minor of ``-T``), and by the Gale-Nikaido theorem
g is one-to-one on the rectangle: **at most one set of biases** at any
amplitudes. The check is made once per loop (`dc_structure`); a loop that
fails it is refused. The forced loops (T = 0) and the jerk loops
(T strictly triangular) pass.

A solution may not exist: on the jerk loop with asymmetric jerk limits a
large jerk amplitude asks for ``tau_a b_j`` outside the acceleration
limits, which no bias of a_cmd gives. Such amplitudes (and solutions with a
saturation clipped over the whole period, ``d_i = 0``) are flagged
``solved = False``: their gains are NaN, so no candidate is made there; if
that removes a root, the fixed-point index check of `avsat.multibalance`
flags the point ``incomplete``.

The solver (`CoupledBiases.solve`, vectorised over points): Newton's
method on g from the zero-mean biases (the solution when T = 0), with
step halving on ``max |g|``, to ``|g_i| <= 1e-13 (|L_i| + |U_i| + d_i |b_i|
+ |(T b)_i|)`` (finite limits). The harmonic balance needs the gains'
Jacobian too, now with off-diagonal terms::

    dPhi/dB = diag(dN1/dB) + diag(dN1/db) db/dB,
    db/dB   = -(D - T)^-1 diag(dN0/dB)             (implicit function theorem)

which for T = 0 is the total derivative along the zero-mean bias of
`avsat.didf.BIAS_AWARE.gain_derivative`. The incremental stability test
(`avsat.stability.incremental_matrix`) takes the same matrix: a perturbation
of one amplitude moves every bias, which the integrators carry to the
new DC balance.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from . import chainbalance as chainmod
from .didf import dual_input_partials, zero_mean_bias
from .nonlinear import _mean_and_fraction

if TYPE_CHECKING:
    import numpy.typing as npt

    from .loopview import LoopView

__all__ = ["BiasSolution", "CoupledBiases", "coupled_biases", "dc_structure",
           "forced_zero_means"]

# Newton on g: steps, halvings of a step, and the tolerance on |g_i|
# relative to the size of the limits and of the terms of g.
_NEWTON_STEPS = 60
_HALVINGS = 30
# Damped steps in a row that do not halve max |g| before a point is given up.
_SLOW_STEPS = 6
_TOLERANCE = 1e-13
# Principal minors of -T above -this (times the size of T) count as >= 0.
_MINOR_SLACK = 1e-12


def _null_basis(matrix, tol):
    """Orthonormal basis (columns) of the null space of `matrix`."""
    rows, cols = matrix.shape
    if rows == 0 or not np.any(matrix):
        return np.eye(cols)
    _, sv, vt = np.linalg.svd(matrix)
    rank = int(np.sum(sv > tol))
    return vt[rank:].T


def dc_structure(view: LoopView) -> dict[str, Any]:
    """The DC balance of a loop (module docstring), cached on the view.

    Keys: ``A``, ``Bu`` (``A_bar``, ``B_bar``), ``null_basis`` (of
    ``A_bar``), ``bias_rows`` (``C_bar_y``), ``forced`` (`forced_zero_means`),
    and for the coupled system ``T``, ``X`` (None when the DC balance does
    not fix the biases; ``reason`` says why) and ``unique`` (``-T`` is P0).
    """
    cache = chainmod._cache(view)
    if "dc" in cache:
        return cache["dc"]
    sat, dly = view.saturation_slice, view.delay_slice
    A, Bu = view.A.copy(), view.B[:, sat].copy()
    Cy, Dyu = view.C_y.copy(), view.D_y[:, sat].copy()
    if view.q:
        # e0 = r0 = C_r x0 + D_ru U0 (no static path from e to r)
        Be, Dye = view.B[:, dly], view.D_y[:, dly]
        A, Bu = A + Be @ view.C_r, Bu + Be @ view.D_r[:, sat]
        Cy, Dyu = Cy + Dye @ view.C_r, Dyu + Dye @ view.D_r[:, sat]
    n, m = view.n_states, view.m
    scale = max(1.0, np.abs(A).max(initial=0.0), np.abs(Bu).max(initial=0.0))
    tol = 1e-10 * scale
    if not np.any(A):
        basis = np.eye(n)
        rank_a = 0
    else:
        _, sv, vt = np.linalg.svd(A)
        rank_a = int(np.sum(sv > tol))
        basis = vt[rank_a:].T
    rank_ab = (np.linalg.matrix_rank(np.hstack([A, Bu]), tol=tol)
               if n else 0)
    forced = bool(rank_ab == rank_a + m)
    out = dict(A=A, Bu=Bu, null_basis=basis, bias_rows=Cy, forced=forced)
    out.update(_coupling(A, Bu, Cy, Dyu, n, m, tol))
    cache["dc"] = out
    return out


def _coupling(A, Bu, Cy, Dyu, n, m, tol):
    """T, X and the uniqueness check of the reduced DC system."""
    pairs = _null_basis(np.hstack([A, Bu]), tol)                 # (n + m, k)
    Ex, Eu = pairs[:n], pairs[n:]
    Eb = Cy @ Ex + Dyu @ Eu
    seen = np.vstack([Eb, Eu])
    if seen.size:
        _, sv, vt = np.linalg.svd(seen)
        size = max(1.0, sv.max(initial=0.0))
        rank = int(np.sum(sv > 1e-10 * size))
        keep = vt[:rank].T                          # directions that move b or U0
    else:
        rank, keep = 0, np.zeros((pairs.shape[1], 0))
    Ex, Eu, Eb = Ex @ keep, Eu @ keep, Eb @ keep
    if rank != m or (m and np.linalg.matrix_rank(Eb, tol=1e-10) < m):
        reason = (f"the DC balance leaves {rank} degrees of freedom to the means "
                  f"of the {m} saturation inputs and outputs (it fixes them through "
                  "the biases only when these are m and the biases determine them)")
        return dict(T=None, X=None, unique=False, reason=reason)
    inverse = np.linalg.inv(Eb)
    T, X = Eu @ inverse, Ex @ inverse
    T = np.where(np.abs(T) > 1e-12 * max(1.0, np.abs(T).max(initial=0.0)), T, 0.0)
    slack = _MINOR_SLACK * max(1.0, np.abs(T).max(initial=0.0)) ** m
    unique = all(np.linalg.det(-T[np.ix_(s, s)]) >= -slack
                 for size in range(1, m + 1)
                 for s in itertools.combinations(range(m), size))
    reason = None if unique else (
        "-T, the DC coupling of the saturation output means to the input biases, "
        "is not a P0-matrix, so the biases at given amplitudes need not be unique")
    return dict(T=T, X=X, unique=unique, reason=reason)


def forced_zero_means(view: LoopView) -> bool:
    """Whether the loop forces every saturation output to have zero mean.

    True when ``A_bar x0 + B_bar U0 = 0`` has no solution with ``U0 != 0``
    (the columns of ``B_bar`` are independent modulo the range of
    ``A_bar``): integrators behind every saturation, as in the seed's loop.
    Then the bias-aware rule is the zero-mean rule of `avsat.didf`; on other
    loops the biases solve the coupled DC system (`CoupledBiases`).

    Examples
    --------
    >>> from avsat import CarFollowingModel
    >>> lagged = CarFollowingModel(1, 2, 1, accel_limits=(-4, 1), actuator_lag=0.3)
    >>> jerk = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
    ...                          actuator_lag=0.5, jerk_limits=(-2, 2))
    >>> forced_zero_means(lagged.view), forced_zero_means(jerk.view)
    (True, False)
    """
    return view.m == 0 or dc_structure(view)["forced"]


@dataclass(frozen=True)
class BiasSolution:
    """The DC balance solved at given amplitudes (leading shape S).

    Attributes
    ----------
    biases : ndarray, shape S + (m,)
        Input biases b (NaN where not solved).
    output_means : ndarray, shape S + (m,)
        ``U0 = T b``, the saturation outputs' means.
    gains : ndarray, shape S + (m,)
        ``N1_i(b_i, B_i)`` (NaN where not solved; 0, the gain's infimum, for
        an infinite amplitude).
    jacobian : ndarray, shape S + (m, m)
        ``dPhi_i/dB_j`` (NaN where not solved).
    residual : ndarray, shape S
        ``max_i |g_i|`` relative to ``|L_i| + |U_i| + d_i |b_i| + |(T b)_i|``.
    solved : ndarray of bool, shape S
        Newton met the tolerance and every input spends time inside its
        limits (``d_i > 0``), where the solution is unique.
    """

    biases: np.ndarray
    output_means: np.ndarray
    gains: np.ndarray
    jacobian: np.ndarray
    residual: np.ndarray
    solved: np.ndarray


class CoupledBiases:
    """The coupled DC system ``N0(b, B) = T b`` of a loop's saturations.

    Parameters
    ----------
    view : LoopView

    Raises
    ------
    ValueError
        When the DC balance does not fix the biases through m equations in
        them, or ``-T`` is not P0 (uniqueness not proven); the message says
        which.
    """

    def __init__(self, view: LoopView) -> None:
        dc = dc_structure(view)
        if dc["T"] is None or not dc["unique"]:
            raise ValueError(
                f"describing='bias_aware' (method='didf') cannot fix the biases "
                f"of {', '.join(view.saturation_names)} in {view.loop.name!r}: "
                f"{dc['reason']}")
        self.view = view
        self.T, self.X = dc["T"], dc["X"]
        self.sats = view.saturation_objects
        self.scale = np.array([sum(abs(x) for x in (s.lower, s.upper)
                                   if math.isfinite(x)) for s in self.sats])

    def _values(self, b, B):
        parts = [dual_input_partials(sat, b[:, i], B[:, i])
                 for i, sat in enumerate(self.sats)]
        return [np.stack([np.asarray(p[k], dtype=float) for p in parts], axis=1)
                for k in range(6)]

    def _means(self, b, B):
        """N0 and dN0/db only (what Newton on g needs), shapes (P, m)."""
        mean, fraction = np.empty_like(b), np.empty_like(b)
        amp = np.where(B > 0, B, np.finfo(float).tiny)
        for i, sat in enumerate(self.sats):
            mean[:, i], fraction[:, i] = _mean_and_fraction(sat.lower, sat.upper,
                                                            b[:, i], amp[:, i])
        return mean, fraction

    def _residual(self, b, B):
        mean, fraction = self._means(b, B)
        coupled = b @ self.T.T
        g = mean - coupled
        tol = _TOLERANCE * (self.scale + fraction * np.abs(b) + np.abs(coupled))
        return g, fraction, tol

    def solve(self, amplitudes: npt.ArrayLike) -> BiasSolution:
        """Biases, output means, gains and their Jacobian at amplitudes B.

        Parameters
        ----------
        amplitudes : array_like, shape S + (m,)
            The saturations' input amplitudes B (``>= 0``; ``inf`` where the
            harmonic balance's matrix is singular).

        Returns
        -------
        BiasSolution

        Examples
        --------
        The jerk-limited loop: ``b_j`` zeroes the mean of the (asymmetric)
        jerk saturation, and ``mean sat_a(a_cmd) = tau_a b_j``:

        >>> import numpy as np
        >>> from avsat import CarFollowingModel
        >>> from avsat.didf import zero_mean_bias
        >>> loop = CarFollowingModel(0.8, 1.0, 1.2, accel_limits=(-3, 2),
        ...                          actuator_lag=0.5, jerk_limits=(-4, 1.5))
        >>> sol = CoupledBiases(loop.view).solve(np.array([3.0, 2.5]))
        >>> b_a, b_j = sol.biases
        >>> sat_a, sat_j = loop.view.saturation_objects
        >>> bool(abs(b_j - zero_mean_bias(sat_j, 2.5)) < 1e-12)
        True
        >>> mean_a = sat_a.dual_input_describing_function(b_a, 3.0).dc_output
        >>> bool(abs(mean_a - 0.5 * b_j) < 1e-12), bool(sol.solved)
        (True, True)
        """
        B = np.asarray(amplitudes, dtype=float)
        shape, m = B.shape[:-1], B.shape[-1]
        B = B.reshape(-1, m)
        P = B.shape[0]
        far = np.isinf(B).any(axis=1)
        Bf = np.where(far[:, None], 0.0, B)
        b = np.stack([zero_mean_bias(sat, Bf[:, i]) for i, sat in enumerate(self.sats)],
                     axis=1) if m else np.zeros((P, 0))
        converged = np.zeros(P, dtype=bool)
        active = np.flatnonzero(~far)
        slow = np.zeros(P, dtype=int)
        for _ in range(_NEWTON_STEPS):
            if not active.size:
                break
            ba, Ba = b[active], Bf[active]
            g, fraction, tol = self._residual(ba, Ba)
            done = np.all(np.abs(g) <= tol, axis=1)
            converged[active[done]] = True
            keep = ~done
            active, ba, Ba = active[keep], ba[keep], Ba[keep]
            g, fraction = g[keep], fraction[keep]
            # a point whose damped steps have stopped halving |g| is no
            # longer converging (no solution: the biases run off to where a
            # saturation clips for the whole period)
            running = slow[active] < _SLOW_STEPS
            active, ba, Ba = active[running], ba[running], Ba[running]
            g, fraction = g[running], fraction[running]
            if not active.size:
                break
            jac = fraction[:, :, None] * np.eye(m) - self.T
            step = _solve(jac, g)
            size = np.abs(g).max(axis=1)
            trial, t = ba.copy(), np.ones(active.size)
            reduced = size.copy()
            pending = np.ones(active.size, dtype=bool)
            for _ in range(_HALVINGS):
                idx = np.flatnonzero(pending)
                if not idx.size:
                    break
                candidate = ba[idx] - t[idx, None] * step[idx]
                with np.errstate(invalid="ignore"):
                    g_new = np.abs(self._residual(candidate, Ba[idx])[0]).max(axis=1)
                    better = g_new < size[idx]
                trial[idx[better]] = candidate[better]
                pending[idx[better]] = False
                reduced[idx[better]] = g_new[better]
                t[idx[~better]] /= 2
            b[active] = trial
            slow[active] = np.where(reduced > 0.5 * size, slow[active] + 1, 0)
            # a step that no halving improves: Newton has stalled there
            active = active[~pending]
        return self._finish(b, Bf, np.isinf(B), converged, shape, m)

    def _finish(self, b, B, infinite, converged, shape, m):
        far = infinite.any(axis=1)
        mean, gain, fraction, mean_amp, gain_bias, gain_amp = self._values(b, B)
        coupled = b @ self.T.T
        tol = self.scale + fraction * np.abs(b) + np.abs(coupled)
        with np.errstate(invalid="ignore", divide="ignore"):
            residual = (np.abs(mean - coupled) / tol).max(axis=1, initial=0.0)
        solved = converged & np.all(fraction > 0, axis=1) & ~far
        jac = fraction[:, :, None] * np.eye(m) - self.T
        jac = np.where(solved[:, None, None], jac, np.eye(m))
        drift = -_solve(jac, mean_amp[:, :, None] * np.eye(m))           # db/dB
        jacobian = (gain_amp[:, :, None] * np.eye(m)
                    + gain_bias[:, :, None] * drift)
        nan = np.nan
        bad = ~solved
        biases = np.where(bad[:, None], nan, b)
        gains = np.where(bad[:, None], nan, gain)
        # Phi's continuous extension where Y is infinite (`avsat.multibalance`)
        gains = np.where(infinite, 0.0, gains)
        jacobian = np.where(bad[:, None, None], nan, jacobian)
        residual = np.where(far, nan, residual)
        out = dict(biases=biases, output_means=biases @ self.T.T, gains=gains,
                   jacobian=jacobian, residual=residual, solved=solved)
        return BiasSolution(**{k: v.reshape(shape + v.shape[1:])
                               for k, v in out.items()})


def _solve(matrix, rhs):
    """Batched solve, with least squares where a matrix is singular."""
    if rhs.ndim == matrix.ndim - 1:
        return _solve(matrix, rhs[..., None])[..., 0]
    try:
        return np.linalg.solve(matrix, rhs)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(matrix) @ rhs


def coupled_biases(view: LoopView) -> CoupledBiases:
    """`CoupledBiases` of a view, built once (cached on the view)."""
    cache = chainmod._cache(view)
    if "coupled" not in cache:
        cache["coupled"] = CoupledBiases(view)
    return cache["coupled"]
